"""The camera's height: ``estimate`` scales the networks' answer to it and caps it at 1.1 x a flat road."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from depthcli.road import ROAD_MARGIN, check_camera_height, road_ceiling, road_depth


def test_road_depth_is_the_flat_road_seen_by_a_level_pinhole_camera():
    depth = road_depth(300, fy=700.0, cy=149.5, camera_height_m=1.5)
    assert np.isinf(depth[:150]).all()  # at and above the horizon (row 149.5): no road
    rows = np.arange(150, 300)
    np.testing.assert_allclose(depth[150:], 700.0 * 1.5 / (rows - 149.5))
    assert (np.diff(depth[150:]) < 0).all()  # nearer towards the bottom


def test_ceiling_caps_below_the_horizon_only():
    far = np.full((100, 7), 80.0, dtype=np.float32)
    capped = road_ceiling(far, fy=500.0, cy=40.0, camera_height_m=2.0)
    assert capped.dtype == np.float32 and capped.shape == far.shape
    assert (capped[:41] == 80.0).all()  # the horizon row and the sky keep the answer
    np.testing.assert_allclose(capped[60], ROAD_MARGIN * 500.0 * 2.0 / 20.0)
    near = np.full((100, 7), 1.0, dtype=np.float32)  # nearer than the road everywhere: untouched
    np.testing.assert_array_equal(road_ceiling(near, 500.0, 40.0, 2.0), near)


@pytest.mark.parametrize("bad", [0.0, -1.65, 0.1, 5.5, 50.0, float("nan"), float("inf"), "1.65", True])
def test_camera_heights_no_car_has_are_refused(bad):
    from depthcli.errors import InputError

    with pytest.raises(InputError, match="camera's height above the road"):
        check_camera_height(bad)


def test_camera_heights_of_any_real_number_type_are_taken():
    assert check_camera_height(2) == 2.0 and check_camera_height(np.float32(1.8)) == pytest.approx(1.8)


def test_estimate_is_the_networks_answer_at_the_cameras_height_capped_by_the_road(tiny_weights):
    """Same networks, same input: the answer is min(raw x h / 1.65, 1.1 x road) on the camera's rows."""
    from depthcli.inference import load_model
    from depthcli.sensors import KITTI_CY, KITTI_FY

    predictor = load_model(str(tiny_weights), "cpu", "fp32")
    rgb = np.random.default_rng(0).integers(0, 256, (375, 160, 3), dtype=np.uint8)
    raw = predictor.estimate([rgb], road_ceiling=False)[0]
    capped = predictor.estimate([rgb])[0]  # default: KITTI's camera, 1.65 m
    expected = np.minimum(raw, ROAD_MARGIN * road_depth(375, KITTI_FY, KITTI_CY, 1.65)[:, None]).astype(np.float32)
    np.testing.assert_array_equal(capped, expected)
    assert (capped[300:] < raw[300:]).any(), "the tiny model answers beyond the road near the bottom"
    # another camera: its focal length and principal point place the horizon; its height scales the answer
    fx, cy = 500.0, 100.0
    raw = predictor.estimate([rgb], fx=fx, cy=cy, road_ceiling=False)[0]
    scaled = predictor.estimate([rgb], fx=fx, cy=cy, camera_height=3.0, road_ceiling=False)[0]
    np.testing.assert_allclose(scaled, np.minimum(raw * 3.0 / 1.65, predictor.config.max_depth_m), rtol=1e-6)
    high = predictor.estimate([rgb], fx=fx, cy=cy, camera_height=3.0)[0]
    np.testing.assert_array_equal(high, np.minimum(scaled, ROAD_MARGIN * road_depth(375, fx, cy, 3.0)[:, None])
                                  .astype(np.float32))
    np.testing.assert_array_equal(high[:101], scaled[:101])  # at and above the horizon: no cap
    assert high.max() <= predictor.config.max_depth_m
    # without fx, an image of another height has no known horizon: no cap
    tall = np.random.default_rng(2).integers(0, 256, (500, 160, 3), dtype=np.uint8)
    np.testing.assert_array_equal(predictor.estimate([tall])[0], predictor.estimate([tall], road_ceiling=False)[0])


def test_api_and_cli_take_the_camera_height(tiny_weights, tmp_path):
    import depthcli
    from depthcli.cli import main
    from depthcli.errors import InputError
    from depthcli.io import write_rgb

    rgb = np.random.default_rng(1).integers(0, 256, (375, 96, 3), dtype=np.uint8)
    write_rgb(tmp_path / "a.png", rgb)
    runner = CliRunner()
    cases = (([], {}), (["--camera-height", "2.2"], {"camera_height": 2.2}),
             (["--no-road-ceiling"], {"road_ceiling": False}),
             (["--camera-height", "1.3", "--no-road-ceiling"], {"camera_height": 1.3, "road_ceiling": False}))
    outputs = []
    for i, (flags, kwargs) in enumerate(cases):
        out = tmp_path / f"out{i}"
        result = runner.invoke(main, ["estimate", str(tmp_path / "a.png"), "-o", str(out), "--weights",
                                      str(tiny_weights), "--format", "npy", "-q"] + flags)
        assert result.exit_code == 0, result.output
        outputs.append(np.load(out / "a.npy"))
        np.testing.assert_array_equal(outputs[-1], depthcli.estimate(rgb, weights=str(tiny_weights), **kwargs))
    assert all(not np.array_equal(outputs[0], other) for other in outputs[1:])  # each option changes the answer
    with pytest.raises(InputError, match="camera_height"):
        depthcli.estimate(rgb, weights=str(tiny_weights), camera_height=-2)
    # a bad height is refused in one line before any work: no output folder appears
    result = runner.invoke(main, ["estimate", str(tmp_path / "a.png"), "-o", str(tmp_path / "never"),
                                  "--weights", str(tiny_weights), "--camera-height", "0"])
    assert result.exit_code == 2 and "--camera-height 0.0: expected the camera's height" in result.output
    assert "Traceback" not in result.output and not (tmp_path / "never").exists()


def test_eval_refuses_a_bad_camera_height_before_any_work(tmp_path):
    from depthcli.cli import main

    result = CliRunner().invoke(main, ["eval", "estimate", "--camera-height", "-1", "--split-file",
                                       str(tmp_path / "none.txt"), "--kitti-raw-root", str(tmp_path)])
    assert result.exit_code == 2 and "--camera-height -1.0: expected the camera's height" in result.output


def test_the_flat_road_baseline_takes_the_camera_height():
    from depthcli.evaluate import ground_plane_depth

    kitti = ground_plane_depth(375, 40, 1e9)
    high = ground_plane_depth(375, 40, 1e9, camera_height_m=2.2)
    below = kitti[200:, 0]
    np.testing.assert_allclose(high[200:, 0] / below, 2.2 / 1.65, rtol=1e-6)
    np.testing.assert_array_equal(np.minimum(high, 30.0), ground_plane_depth(375, 40, 30.0, camera_height_m=2.2))
