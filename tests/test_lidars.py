"""``depthmt synth --lidar / --lidar-height``: the sensor registry, each sensor's rings, density, mounting height."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from depthcli import io, sensors
from depthcli.cli import main
from depthcli.synth import generate, rig

SMALL = (248, 75)  # 1/5 of KITTI's 1242 x 375
SEED = 5
DRIVE = "kitti_raw/2000_01_01/2000_01_01_drive_0001_sync"
SAME_LASER_DEG = 1e-3  #: the returns of one laser share its elevation to float32 rounding
LASER_GAP_DEG = 0.05  #: lasers are >= 1/3 deg apart nominally: a gap above this starts another laser
#: a beam whose far-field row is this close to the image's top or bottom edge may or may not reach
#: the image (parallax between LiDAR and camera, pitch and roll of the car, the scene's contents)
EDGE_MARGIN_DEG = 1.5


def _tree(root: Path, lidar: str, height_m: float = sensors.LIDAR_HEIGHT_M) -> Path:
    out = root / f"{lidar}_{height_m:g}"
    generate(out, scenes=1, frames=2, seed=SEED, layout="kitti", size=SMALL, workers=1, preview=False, lidar=lidar,
             lidar_height_m=height_m)
    return out


@pytest.fixture(scope="module")
def trees(tmp_path_factory) -> dict:
    """One tiny KITTI-layout tree per registered sensor, at KITTI's mounting height."""
    root = tmp_path_factory.mktemp("lidars")
    return {name: _tree(root, name) for name in sensors.LIDARS}


def _scan(out: Path, frame: int = 0) -> np.ndarray:
    return np.fromfile(out / DRIVE / f"velodyne_points/data/{frame:010d}.bin", dtype=np.float32).reshape(-1, 4)[:, :3]


def _elevation_deg(points: np.ndarray) -> np.ndarray:
    return np.degrees(np.arctan2(points[:, 2], np.hypot(points[:, 0], points[:, 1])))


def _lasers(elevation_deg: np.ndarray) -> np.ndarray:
    """Laser index (0 = top) of each return, from the gaps between the sorted elevations."""
    order = np.argsort(-elevation_deg)
    starts = np.concatenate([[0], np.diff(-elevation_deg[order]) > LASER_GAP_DEG]).cumsum()
    laser = np.empty(len(order), dtype=np.int64)
    laser[order] = starts
    return laser


def _pixels(points: np.ndarray, camera: rig.Camera) -> tuple:
    """``(inside (N,) bool, row (N,))`` of the points projected into image_02."""
    a, b = camera.velo_to_cam
    p = points.astype(np.float64) @ a.T + b
    z = np.where(p[:, 2] > 0.1, p[:, 2], np.nan)
    with np.errstate(invalid="ignore"):
        u = np.rint(camera.K[0, 0] * p[:, 0] / z + camera.K[0, 2])
        v = np.rint(camera.K[1, 1] * p[:, 1] / z + camera.K[1, 2])
        inside = (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
    return inside, v


def test_the_registry_holds_the_four_patterns():
    assert {name: spec.n_beams for name, spec in sensors.LIDARS.items()} == {
        "hdl-64e": 64, "vlp-16": 16, "vlp-32c": 32, "os1-128": 128}
    for spec in sensors.LIDARS.values():
        assert (np.diff(spec.elevations()) < 0).all(), spec.name  # top to bottom, no two lasers alike
    np.testing.assert_array_equal(sensors.HDL_64E.elevations(), sensors.beam_elevations_deg())
    np.testing.assert_allclose(sensors.VLP_16.elevations(), np.arange(15, -16, -2))
    vlp32 = sensors.VLP_32C.elevations()
    assert (vlp32[0], vlp32[-1]) == (15.0, -25.0)
    steps = -np.diff(vlp32)
    near_horizon = (vlp32[:-1] <= 1.7) & (vlp32[1:] >= -4.01)  # the block from +1.667 to -4 deg
    assert steps[near_horizon].max() < 0.34 < 3 < steps.max()  # 1/3 deg around the horizon, sparse far from it
    os1 = sensors.OS1_128.elevations()
    np.testing.assert_allclose(np.diff(os1), -45 / 127)
    assert sensors.DEFAULT_LIDAR == "hdl-64e"


def test_default_writes_the_files_of_an_explicit_hdl_64e_at_kitti_height(tmp_path):
    default, explicit = tmp_path / "default", tmp_path / "explicit"
    generate(default, scenes=1, frames=2, seed=SEED, layout="kitti", size=SMALL, workers=1)
    generate(explicit, scenes=1, frames=2, seed=SEED, layout="kitti", size=SMALL, workers=1, lidar="hdl-64e",
             lidar_height_m=1.73)

    def files(root):
        return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*"))
                if p.is_file() and p.name != "stats.json"}  # stats.json holds timings

    first, second = files(default), files(explicit)
    assert sorted(first) == sorted(second) and [k for k in first if first[k] != second[k]] == []
    stats = json.loads((default / "stats.json").read_text())
    assert (stats["lidar"], stats["lidar_height_m"]) == ("hdl-64e", 1.73)


@pytest.mark.parametrize("name", list(sensors.LIDARS))
def test_each_scan_has_returns_only_on_its_own_lasers(trees, name):
    spec = sensors.LIDARS[name]
    elevation = _elevation_deg(_scan(trees[name]))
    laser = _lasers(elevation)
    spread = [np.ptp(elevation[laser == k]) for k in range(laser.max() + 1)]
    assert max(spread) < SAME_LASER_DEG  # one elevation per laser (range noise moves a return along its ray)
    assert laser.max() + 1 == spec.n_beams  # every laser hits something in these scenes
    centres = np.array([np.median(elevation[laser == k]) for k in range(spec.n_beams)])
    # each laser sits on its own nominal elevation, within the per-laser calibration spread
    assert np.abs(centres - spec.elevations()).max() < 5 * spec.beam_offset_deg


@pytest.mark.parametrize("name", list(sensors.LIDARS))
def test_rings_in_the_image_are_the_lasers_that_can_reach_it(trees, name):
    spec = sensors.LIDARS[name]
    camera = rig.Camera(*SMALL)
    points = _scan(trees[name])
    inside, _ = _pixels(points, camera)
    seen = np.unique(_lasers(_elevation_deg(points))[inside])
    # far-field row of each nominal laser straight ahead (azimuth 0): parallax gone, the rotation kept
    el = np.radians(spec.elevations())
    dirs = np.stack([np.cos(el), np.zeros_like(el), np.sin(el)], axis=1) @ camera.velo_to_cam[0].T
    row_deg = np.degrees(np.arctan(dirs[:, 1] / dirs[:, 2]))  # + = below the optical axis
    top_deg = np.degrees(np.arctan(-camera.K[1, 2] / camera.K[1, 1]))
    bottom_deg = np.degrees(np.arctan((camera.height - 1 - camera.K[1, 2]) / camera.K[1, 1]))
    sure = np.nonzero((row_deg > top_deg + EDGE_MARGIN_DEG) & (row_deg < bottom_deg - EDGE_MARGIN_DEG))[0]
    maybe = np.nonzero((row_deg > top_deg - EDGE_MARGIN_DEG) & (row_deg < bottom_deg + EDGE_MARGIN_DEG))[0]
    assert set(sure) <= set(seen) <= set(maybe) and len(sure) > 0.3 * spec.n_beams


def test_density_grows_with_the_beams(trees):
    coverage = {name: json.loads((out / "stats.json").read_text())["velodyne_coverage_pct"]
                for name, out in trees.items()}
    assert coverage["vlp-16"] < coverage["vlp-32c"] < coverage["hdl-64e"] < coverage["os1-128"]
    points = {name: len(_scan(out)) for name, out in trees.items()}
    assert points["vlp-16"] < points["vlp-32c"] < points["hdl-64e"] < points["os1-128"]


def test_mounting_height_moves_the_road_returns_and_nothing_of_the_camera(tmp_path):
    low, high = _tree(tmp_path, "vlp-16", 1.2), _tree(tmp_path, "vlp-16", 2.4)
    ranges = {}
    for out, height_m in ((low, 1.2), (high, 2.4)):
        points = _scan(out)
        laser = _lasers(_elevation_deg(points))
        lowest = laser == laser.max()  # the -15 deg laser: road returns a few metres ahead
        assert abs(np.median(points[lowest, 2]) + height_m) < 0.15  # the road is height_m below the LiDAR
        ranges[height_m] = np.median(np.hypot(points[lowest, 0], points[lowest, 1]))
    assert ranges[2.4] / ranges[1.2] == pytest.approx(2.0, rel=0.1)  # tan(15 deg) x distance = height

    def bottom_rows(out):  # per image column, the lowest row of velodyne_raw with a return
        sparse = io.read_kitti_depth(next((out / "kitti/data_depth_velodyne").rglob("0000000000.png")))
        filled = sparse > 0
        rows = np.where(filled.any(axis=0), sparse.shape[0] - 1 - np.argmax(filled[::-1], axis=0), -1)
        return np.median(rows[rows >= 0])

    assert bottom_rows(high) < bottom_rows(low) - 3  # a higher LiDAR reaches the road farther ahead
    for name in ("image_02/data/0000000000.png", "image_02/data/0000000001.png"):
        assert (low / DRIVE / name).read_bytes() == (high / DRIVE / name).read_bytes()
    # the calibration file carries the new mounting: projecting the .bin through it gives velodyne_raw
    calib = dict(line.split(":", 1) for line in (high / "kitti_raw/2000_01_01/calib_velo_to_cam.txt")
                 .read_text().splitlines())
    t_m = np.array(calib["T"].split(), dtype=float)
    np.testing.assert_allclose(t_m, rig.Camera(*SMALL, lidar_height_m=2.4).velo_to_cam_t_m, atol=1e-6)
    assert t_m[1] == pytest.approx(rig.VELO_TO_CAM_T[1] - (2.4 - 1.73), abs=0.01)  # camera y points down


@pytest.mark.parametrize("args, message", [
    (["--lidar", "hdl-32e"], "--lidar: unknown sensor 'hdl-32e'; choose one of hdl-64e, vlp-16, vlp-32c, os1-128"),
    (["--lidar-height", "-1"], "--lidar-height must be the LiDAR's height above the road in metres"),
    (["--lidar-height", "nan"], "--lidar-height must be"),
])
def test_cli_refuses_a_bad_lidar_in_one_line_and_writes_nothing(tmp_path, args, message):
    out = tmp_path / "s"
    result = CliRunner().invoke(main, ["synth", str(out), "--layout", "kitti", "--size", "64x32", *args])
    assert result.exit_code == 2
    assert message in result.output and len(result.output.strip().splitlines()) == 1, result.output
    assert not out.exists()


def test_cli_runs_another_sensor_at_another_height(tmp_path):
    out = tmp_path / "s"
    result = CliRunner().invoke(main, ["synth", str(out), "--layout", "kitti", "--scenes", "1", "--frames", "1",
                                       "--size", "124x38", "--lidar", "vlp-32c", "--lidar-height", "2", "--no-preview"])
    assert result.exit_code == 0, result.output
    stats = json.loads((out / "stats.json").read_text())
    assert (stats["lidar"], stats["lidar_height_m"]) == ("vlp-32c", 2.0)
    assert "vlp-32c at 2 m" in result.output
    help_text = CliRunner().invoke(main, ["synth", "--help"]).output
    assert all(name in help_text for name in sensors.LIDARS)
