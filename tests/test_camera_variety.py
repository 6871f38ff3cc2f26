"""Cameras of other cars: ``depthmt synth --camera-variety``, the road-fitted camera height, and training leveled to KITTI's."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from depthcli import data, io
from depthcli.cli import main
from depthcli.road import ground_height
from depthcli.sensors import CAMERA_HEIGHT_M
from depthcli.synth import generate, rig

SIZE = (310, 94)  # 1/4 of KITTI's 1242 x 375


@pytest.fixture(scope="module")
def varied(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("variety") / "syn"
    generate(out, scenes=3, frames=2, seed=5, layout="vkitti", size=SIZE, workers=1, preview=False,
             variations=("clone",), camera_variety=True)
    return out


def _scene(root: Path, index: int) -> Path:
    return root / "vkitti" / f"Scene{index + 1:02d}" / "clone"


def test_each_scene_has_its_own_camera_and_its_files_say_so(varied):
    cameras = json.loads((varied / "stats.json").read_text())["vkitti_cameras"]
    assert len(cameras) == 3 and len({c["camera_height_m"] for c in cameras}) == 3
    for index, camera in enumerate(cameras):
        assert rig.VARIETY_HEIGHT_M[0] <= camera["camera_height_m"] <= rig.VARIETY_HEIGHT_M[1]
        assert abs(camera["pitch_deg"]) <= rig.VARIETY_PITCH_DEG and abs(camera["roll_deg"]) <= rig.VARIETY_ROLL_DEG
        fx = float((_scene(varied, index) / "intrinsic.txt").read_text().splitlines()[1].split()[2])
        assert fx == pytest.approx(camera["fx"], abs=1e-3)
        # the camera sits at its height: the road fitted to its own depth map says so
        depth = io.read_vkitti_depth(_scene(varied, index) / "frames/depth/Camera_0/depth_00000.png")
        assert ground_height(depth, fx, SIZE[0] / 2, rig.KITTI_CY * SIZE[1] / 375) == pytest.approx(
            camera["camera_height_m"], rel=0.03)


def test_the_same_seed_gives_the_same_cameras_and_a_tree_without_the_flag_has_none(varied, tmp_path):
    again = tmp_path / "again"
    generate(again, scenes=3, frames=1, seed=5, layout="vkitti", size=SIZE, workers=1, preview=False,
             variations=("clone",), camera_variety=True)
    assert json.loads((again / "stats.json").read_text())["vkitti_cameras"] == \
        json.loads((varied / "stats.json").read_text())["vkitti_cameras"]
    plain = tmp_path / "plain"
    generate(plain, scenes=1, frames=1, seed=5, layout="vkitti", size=SIZE, workers=1, preview=False, variations=("clone",))
    assert json.loads((plain / "stats.json").read_text())["vkitti_cameras"] is None


@pytest.mark.parametrize("extra", [["--layout", "kitti"], ["--fx", "300"], ["--camera-height", "2"]])
def test_camera_variety_with_a_fixed_camera_is_refused_before_any_work(tmp_path, extra):
    result = CliRunner().invoke(main, ["synth", str(tmp_path / "o"), "--camera-variety", "--size", "64x32", *extra])
    assert result.exit_code == 2 and "--camera-variety" in result.output
    assert len(result.output.strip().splitlines()) == 1 and not (tmp_path / "o").exists()


def test_ground_height_finds_the_road_under_a_truck_and_gives_up_without_one():
    h, w, f, cy = 120, 400, 200.0, 40.0
    rows = np.arange(h, dtype=np.float64)[:, None] - cy
    pitch = np.deg2rad(1.0)  # the road seen 1 degree tilted
    with np.errstate(divide="ignore"):
        depth = np.where(rows > 0, 1.9 * f / (rows * np.cos(pitch) + f * np.sin(pitch)), 0.0) * np.ones((1, w))
    assert ground_height(depth, f, w / 2, cy) == pytest.approx(1.9 * np.cos(pitch), rel=0.01)
    truck = depth.copy()
    truck[85:, 120:260] = 6.0  # the back of a truck 6 m ahead covers much of the bottom centre
    assert ground_height(truck, f, w / 2, cy) == pytest.approx(1.9 * np.cos(pitch), rel=0.02)
    assert ground_height(np.where(np.random.default_rng(0).random((h, w)) < 0.001, depth, 0), f, w / 2, cy) is None
    assert ground_height(np.full((h, w), 12.0), f, w / 2, cy) is None  # a wall: no road below the camera


def test_leveled_frames_answer_for_kittis_camera_height(varied):
    cameras = json.loads((varied / "stats.json").read_text())["vkitti_cameras"]
    samples, _ = data.index_vkitti(varied / "vkitti")
    for sample in samples:
        index = int(sample.sequence.split("/")[0][-2:]) - 1
        plain = data.read_frame(sample, 80.0)
        level = data.read_frame(data.DepthSample(**{**sample.__dict__, "level": True}), 80.0)
        seen = plain.dense_valid & ~plain.sky & (plain.dense_m > 0) & (plain.dense_m < 40)
        ratio = np.median(level.dense_m[seen] / plain.dense_m[seen])
        assert ratio == pytest.approx(CAMERA_HEIGHT_M / cameras[index]["camera_height_m"], rel=0.03)
        assert (level.dense_m[plain.sky] == 80.0).all() and np.array_equal(level.rgb, plain.rgb)


def test_training_levels_the_virtual_kitti_frames_when_asked(varied, tmp_path):
    from depthcli.errors import DataError
    from depthcli.train.config import TrainConfig
    from depthcli.train.data import build_splits

    roots = data.DataRoots(vkitti_root=varied / "vkitti")
    for level in (False, True):
        splits = build_splits(TrainConfig(out=str(tmp_path), data=("vkitti",), level_vkitti_cameras=level), roots)
        assert {s.level for s in splits.sources.synthetic} == {level}
        assert {s.level for s in splits.val["vkitti"]} == {level}
    with pytest.raises(DataError, match="level_vkitti_cameras"):
        TrainConfig(out=str(tmp_path), level_vkitti_cameras="yes")
