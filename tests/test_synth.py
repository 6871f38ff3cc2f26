"""``depthmt synth``: layouts, encodings, determinism, LiDAR / dense-depth agreement, the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from depthcli import io
from depthcli.cli import main
from depthcli.synth import generate, lidar, pipeline, rig, writer

SMALL = (248, 75)  # 1/5 of KITTI's 1242 x 375
VARIATIONS = ("clone", "fog")
DRIVE_1, DRIVE_2 = "2000_01_01_drive_0001_sync", "2000_01_01_drive_0002_sync"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth_a")
    stats = generate(out, scenes=2, frames=3, seed=7, layout="both", size=SMALL, workers=1, variations=VARIATIONS)
    return out, stats


def _files(root: Path) -> dict:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != "stats.json"}


def test_same_seed_gives_identical_files_whatever_the_worker_count(run, tmp_path):
    out, _ = run
    generate(tmp_path, scenes=2, frames=3, seed=7, layout="both", size=SMALL, workers=2, variations=VARIATIONS)
    first, second = _files(out), _files(tmp_path)
    assert sorted(first) == sorted(second)
    assert [k for k in first if first[k] != second[k]] == []
    assert json.loads((tmp_path / "stats.json").read_text())["tree_sha256"] == run[1]["tree_sha256"]


def test_other_seed_gives_other_images(run, tmp_path):
    out, _ = run
    generate(tmp_path, scenes=1, frames=1, seed=8, layout="vkitti", size=SMALL, workers=1, variations=("clone",),
             preview=False)
    name = "vkitti/Scene01/clone/frames/rgb/Camera_0/rgb_00000.jpg"
    assert (out / name).read_bytes() != (tmp_path / name).read_bytes()


def test_exact_layout(run):
    out, _ = run
    files = set(_files(out))
    expected = {"preview.png", "kitti_raw/2000_01_01/calib_cam_to_cam.txt", "kitti_raw/2000_01_01/calib_velo_to_cam.txt"}
    for drive, split in ((DRIVE_1, "train"), (DRIVE_2, "val")):
        for f in range(3):
            name = f"{f:010d}"
            expected |= {
                f"kitti_raw/2000_01_01/{drive}/image_02/data/{name}.png",
                f"kitti_raw/2000_01_01/{drive}/velodyne_points/data/{name}.bin",
                f"kitti/data_depth_velodyne/{split}/{drive}/proj_depth/velodyne_raw/image_02/{name}.png",
                # drives shorter than 11 frames: every frame gets ground truth from the neighbours that exist
                f"kitti/data_depth_annotated/{split}/{drive}/proj_depth/groundtruth/image_02/{name}.png",
            }
            if split == "val":
                sel = "kitti/depth_selection/val_selection_cropped"
                expected |= {
                    f"{sel}/image/{drive}_image_{name}_image_02.png",
                    f"{sel}/velodyne_raw/{drive}_velodyne_raw_{name}_image_02.png",
                    f"{sel}/groundtruth_depth/{drive}_groundtruth_depth_{name}_image_02.png",
                    f"{sel}/intrinsics/{drive}_image_{name}_image_02.txt",
                }
    for scene in ("Scene01", "Scene02"):
        for variation in VARIATIONS:
            expected |= {f"vkitti/{scene}/{variation}/intrinsic.txt", f"vkitti/{scene}/{variation}/extrinsic.txt"}
            for f in range(3):
                expected |= {f"vkitti/{scene}/{variation}/frames/rgb/Camera_0/rgb_{f:05d}.jpg",
                             f"vkitti/{scene}/{variation}/frames/depth/Camera_0/depth_{f:05d}.png"}
    assert files == expected


def test_gt_frames_follow_kitti_when_the_drive_is_long_enough():
    settings = pipeline.Settings("x", 1, 20, 0, *SMALL, "kitti", ())
    assert list(settings.gt_frames()) == list(range(5, 15))
    assert list(pipeline.Settings("x", 1, 6, 0, *SMALL, "kitti", ()).gt_frames()) == list(range(6))


def test_every_file_reads_back_with_the_io_module_and_encodings_follow_the_spec(run):
    out, _ = run
    w, h = SMALL
    top, left, crop_h, crop_w = rig.Camera(w, h).crop
    for path in out.rglob("*.png"):
        if "groundtruth" in path.parts[-3:][0] or "proj_depth" in path.parts or "velodyne_raw" in path.parts \
                or "groundtruth_depth" in path.parts:
            raw = io.read_image_file(path)
            assert raw.dtype == np.uint16 and raw.ndim == 2, path
            depth = io.read_kitti_depth(path)
            assert np.allclose(depth * 256, raw)
            assert raw.max() < 65535  # sky is invalid (0) in KITTI encoding, never 655 m
            assert (raw > 0).any()
            assert depth.shape == ((crop_h, crop_w) if "depth_selection" in path.parts else (h, w))
        elif path.name.startswith("depth_"):
            raw = io.read_image_file(path)
            assert raw.dtype == np.uint16 and raw.ndim == 2
            assert (raw == io.VKITTI_SKY).any() and (raw < io.VKITTI_SKY).any()
            depth = io.read_vkitti_depth(path)
            assert np.allclose(depth[raw != io.VKITTI_SKY], raw[raw != io.VKITTI_SKY] / 100.0)
        elif path.name != "preview.png":
            rgb = io.read_rgb(path)
            assert rgb.shape == ((crop_h, crop_w, 3) if "depth_selection" in path.parts else (h, w, 3))
    for path in out.rglob("*.jpg"):
        assert io.read_rgb(path).shape == (h, w, 3)
    lines = (out / "vkitti/Scene01/clone/intrinsic.txt").read_text().splitlines()
    assert lines[0] == "frame cameraID K[0,0] K[1,1] K[0,2] K[1,2]"
    fx, fy, cx, cy = (float(v) for v in lines[1].split()[2:])
    assert [len(lines), lines[1].split()[:2]] == [4, ["0", "0"]]
    assert np.allclose([fx, fy, cx, cy], [721.5377 * w / 1242, 721.5377 * h / 375, 609.5593 * w / 1242, 172.854 * h / 375])
    k = np.array((out / f"kitti/depth_selection/val_selection_cropped/intrinsics/{DRIVE_2}_image_0000000000_image_02.txt")
                 .read_text().split(), dtype=float)
    assert k.shape == (9,) and np.allclose(k[[0, 2, 4, 5]], [fx, cx - left, fy, cy - top])


def _calib(path: Path) -> dict:
    values = {}
    for line in path.read_text().splitlines():
        key, _, rest = line.partition(":")
        try:
            values[key] = np.array(rest.split(), dtype=float)
        except ValueError:
            pass
    return values


def test_velodyne_raw_is_the_projection_of_the_bin_through_the_calib_files(run):
    out, _ = run
    cam = _calib(out / "kitti_raw/2000_01_01/calib_cam_to_cam.txt")
    velo = _calib(out / "kitti_raw/2000_01_01/calib_velo_to_cam.txt")
    rt = np.eye(4)
    rt[:3, :3], rt[:3, 3] = velo["R"].reshape(3, 3), velo["T"]
    r_rect = np.eye(4)
    r_rect[:3, :3] = cam["R_rect_00"].reshape(3, 3)
    p = cam["P_rect_02"].reshape(3, 4) @ r_rect @ rt
    w, h = cam["S_rect_02"].astype(int)
    points = np.fromfile(out / f"kitti_raw/2000_01_01/{DRIVE_1}/velodyne_points/data/0000000001.bin",
                         dtype=np.float32).reshape(-1, 4)
    assert (points[:, 3] >= 0).all() and (points[:, 3] <= 1).all()
    xyz1 = np.concatenate([points[:, :3], np.ones((len(points), 1))], axis=1)
    proj = xyz1 @ p.T
    front = proj[:, 2] > 0.1
    u = np.rint(proj[front, 0] / proj[front, 2]).astype(int)
    v = np.rint(proj[front, 1] / proj[front, 2]).astype(int)
    z = proj[front, 2]
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    expected = np.zeros((h, w))
    for uu, vv, zz in sorted(zip(u[inside], v[inside], z[inside]), key=lambda t: -t[2]):
        expected[vv, uu] = zz  # nearest written last
    written = io.read_kitti_depth(out / f"kitti/data_depth_velodyne/train/{DRIVE_1}/proj_depth/velodyne_raw/image_02/0000000001.png")
    # the calib files carry 7 significant digits, so a point on a pixel border may change pixel
    assert np.mean((written > 0) == (expected > 0)) > 0.999
    both = (written > 0) & (expected > 0)
    assert np.mean(np.abs(written[both] - expected[both]) <= 0.5 / 256 + 1e-4) > 0.99


def test_lidar_agrees_with_dense_depth_where_it_sees_the_same_surface():
    settings = pipeline.Settings("unused", 1, 1, 3, 621, 188, "kitti", ())
    frame = pipeline._Frame(settings, pipeline.KITTI, 0, 0)
    sensor = lidar.make_lidar(np.random.default_rng(0))
    sweep = lidar.scan(sensor, frame.pose, frame.geometry, lambda prim: np.full(len(prim), 0.5),
                       lambda prim: np.zeros(len(prim)), np.random.default_rng(1))
    sparse, index = lidar.project(sweep.points_velo, frame.camera)
    hit = index >= 0
    same = hit & (sweep.prim[np.where(hit, index, 0)] == frame.hits.prim)
    assert same.sum() > 0.5 * hit.sum()  # most points are unoccluded
    error = np.abs(sparse[same] - frame.depth_m[same])
    # range noise is 2.5 cm; the rest is where the point falls inside its (half-resolution) pixel
    assert np.median(error) < 0.05
    assert np.mean(error < 3 * lidar.RANGE_NOISE_M + 0.01 * frame.depth_m[same]) > 0.9
    occluded = hit & ~same
    assert occluded.any()  # see-through / parallax artefacts exist, as in real velodyne_raw


def test_tree_sha256_follows_the_layouts_contents_only(run, tmp_path):
    out, stats = run
    assert writer.tree_sha256(out) == stats["tree_sha256"]
    for name, data in _files(out).items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(data)
    (tmp_path / "stats.json").write_text("{}")
    (tmp_path / "notes.txt").write_text("outside the layouts")
    assert writer.tree_sha256(tmp_path) == stats["tree_sha256"]
    bin_file = next((tmp_path / "kitti_raw").rglob("*.bin"))
    data = bytearray(bin_file.read_bytes())
    data[0] ^= 1
    bin_file.write_bytes(bytes(data))
    assert writer.tree_sha256(tmp_path) != stats["tree_sha256"]


def test_stats_are_measured_and_written(run):
    out, stats = run
    assert json.loads((out / "stats.json").read_text())["velodyne_coverage_pct"] == stats["velodyne_coverage_pct"]
    assert stats["kitti_frames"] == 6 and stats["vkitti_frames"] == 6 and stats["gt_frames"] == 6
    assert 0 < stats["velodyne_coverage_pct"] < stats["gt_coverage_pct"] < 100
    assert 0 < stats["empty_top_fraction"] < 1
    assert stats["frames_per_s"] > 0


def test_cli_small_run(tmp_path):
    result = CliRunner().invoke(main, ["synth", str(tmp_path / "s"), "--scenes", "2", "--frames", "3", "--seed", "1",
                                       "--size", "248x75", "--variations", "clone", "--layout", "both"])
    assert result.exit_code == 0, result.output
    stats = json.loads((tmp_path / "s" / "stats.json").read_text())
    assert stats["size"] == [248, 75] and stats["kitti_frames"] == 6
    assert (tmp_path / "s" / "preview.png").is_file()
    assert "coverage" in result.output


def test_cli_refuses_bad_size_and_variation(tmp_path):
    runner = CliRunner()
    result = runner.invoke(main, ["synth", str(tmp_path / "s"), "--size", "big"])
    assert result.exit_code == 2 and "WIDTHxHEIGHT" in result.output
    result = runner.invoke(main, ["synth", str(tmp_path / "s"), "--variations", "snow", "--size", "64x32"])
    assert result.exit_code == 2 and "unknown variation" in result.output


def test_mixed_pixels_warn_about_nothing_where_no_beam_hits():
    import warnings

    ranges = np.array([[np.inf, np.inf, 10.0, 30.0, np.inf, np.inf]] * 50, np.float32)  # sky on both sides of an edge
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's "invalid value" RuntimeWarning would fail here
        mixed = lidar.mixed_pixels(ranges, np.random.default_rng(0), probability=1.0)
    assert np.isinf(mixed[:, [0, 1, 4, 5]]).all() and ((mixed[:, 2:4] != ranges[:, 2:4]).sum(axis=1) == 1).all()


def test_synth_modules_import_one_way_only():
    """No import circle in depthcli/synth, counting the imports made only for type checking."""
    import ast

    folder = Path(__file__).resolve().parents[1] / "depthcli" / "synth"
    graph = {}
    for path in folder.glob("*.py"):
        names = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 1:
                names |= {node.module} if node.module else {alias.name for alias in node.names}
        graph[path.stem] = {name.split(".")[0] for name in names if (folder / f"{name.split('.')[0]}.py").is_file()}
    done, path_of = set(), []

    def visit(module):
        assert module not in path_of, f"import circle: {' -> '.join(path_of[path_of.index(module):] + [module])}"
        if module not in done:
            path_of.append(module)
            for imported in graph[module]:
                visit(imported)
            path_of.pop()
            done.add(module)

    for module in graph:
        visit(module)


def test_mixed_pixels_put_one_return_between_the_surfaces_of_a_depth_edge():
    ranges = np.array([[10.0, 10.0, 10.0, 30.0, 30.0, np.inf, 30.0]] * 200, np.float32)
    mixed = lidar.mixed_pixels(ranges, np.random.default_rng(0), probability=1.0)
    changed = mixed != ranges
    assert changed[:, [0, 1, 4, 5, 6]].sum() == 0  # only the two beams at the 10 -> 30 m edge; none next to the sky
    assert (changed.sum(axis=1) == 1).all() and changed[:, 2].any() and changed[:, 3].any()  # one of the two, either
    assert ((mixed[changed] > 10.0 + 1.9) & (mixed[changed] < 30.0 - 1.9)).all()  # between, never on a surface
    np.testing.assert_array_equal(lidar.mixed_pixels(ranges, np.random.default_rng(0), probability=0.0), ranges)
    share = (lidar.mixed_pixels(ranges, np.random.default_rng(1)) != ranges).any(axis=1).mean()
    assert abs(share - lidar.MIXED_PIXEL_P) < 0.06  # the default probability, per edge
