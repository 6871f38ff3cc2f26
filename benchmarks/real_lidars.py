"""Completion of real scans thinned to coarser LiDARs' patterns: real geometry, another sensor's rings.

    python benchmarks/real_lidars.py --sets SETS                       # default weights, every classical fill
    python benchmarks/real_lidars.py --sets SETS --weights a.pt --frames test_000000,train_000003
    python benchmarks/real_lidars.py --sets SETS --work /tmp/lidars   # keep the thinned trees

SETS is ``../shared/realval/build.py SETS`` (its ``estimation/kitti_raw`` drives hold each frame's raw
HDL-64E scan and calibration). Each scan keeps every k-th laser ring and, along each ring, every a-th
return in firing order (the azimuth step times a; the HDL-64E's ~0.09 degrees), projected to image_02
(``depthcli.projection.project_points``) and cropped as KITTI's val_selection (1216 x 352, bottom
centre); the ground truth is every other return of the scan, where the input has none. Patterns
(:data:`PATTERNS`): a VLP-32C's 32 rings (every 2nd) and a VLP-16's 16 (every 4th), both with every
2nd return (0.18 degrees; a VLP at 10 Hz steps 0.2). Unlike ``depthmt synth --lidar`` scans these keep
a real scan's dropouts and its rings' drift across image rows. Scored with the code of ``depthmt eval
complete --val-dir`` (devkit protocol, RMSE / MAE mm on the held-out returns); the last columns are
each model over the best classical fill (RMSE and MAE each against its own best).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import cv2
import numpy as np

from depthcli.baselines import BASELINES
from depthcli.data import index_val_selection
from depthcli.errors import main_reporting_errors
from depthcli.evaluate import completion_rows, completion_table
from depthcli.io import read_calib_file, read_velodyne_points, write_kitti_depth
from depthcli.projection import project_points, projection_matrix
from depthcli.train.scans import scan_rings

#: name -> (every k-th laser ring, every a-th return along each ring)
PATTERNS = {"vlp-32c-like": (2, 2), "vlp-16-like": (4, 2)}
CROP_H, CROP_W = 352, 1216


def frames(sets: Path) -> list[tuple[str, Path]]:
    """``(realval name, raw drive folder)`` of each frame: ``build.py`` writes drive i for its i-th frame."""
    for needed in (sets / "manifest.json", sets / "estimation" / "split.txt"):
        if not needed.is_file():
            raise SystemExit(f"--sets {sets}: no {needed.relative_to(sets)}; build the sets first with "
                             "python ../shared/realval/build.py SETS")
    names = list(dict.fromkeys(entry["frame"] for entry in json.loads((sets / "manifest.json").read_text())))
    drives = [line.split()[0] for line in (sets / "estimation" / "split.txt").read_text().splitlines() if line.strip()]
    if len(names) != len(drives):
        raise SystemExit(f"{sets}: {len(names)} frames in manifest.json but {len(drives)} in estimation/split.txt; "
                         "rebuild it with ../shared/realval/build.py")
    return [(name, sets / "estimation" / "kitti_raw" / drive) for name, drive in zip(names, drives)]


def thin(drive: Path, ring_step: int, along: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(input, ground truth, image)`` of the drive's one frame: the kept returns, the others (0 where
    the input has a return), both as val_selection crops in metres, and the image's crop."""
    points = read_velodyne_points(drive / "velodyne_points" / "data" / "0000000000.bin")
    cam_to_cam = read_calib_file(drive.parent / "calib_cam_to_cam.txt", {"R_rect_00": 9, "P_rect_02": 12, "S_rect_02": 2})
    velo_to_cam = read_calib_file(drive.parent / "calib_velo_to_cam.txt", {"R": 9, "T": 3})
    projection, (height, width) = projection_matrix(cam_to_cam, velo_to_cam, 2)
    ring = scan_rings(points)
    along_ring = np.arange(len(points)) - np.searchsorted(ring, ring)  # firing index within its ring
    keep = (ring % ring_step == 0) & (along_ring % along == 0)
    top, left = height - CROP_H, (width - CROP_W) // 2

    def depth_map(selected: np.ndarray) -> np.ndarray:
        pixel, depth, _ = project_points(points[selected], projection, (height, width))
        full = np.zeros(height * width, np.float32)
        full[pixel] = depth
        return full.reshape(height, width)[top:, left:left + CROP_W]

    sparse, rest = depth_map(keep), depth_map(~keep)
    image = cv2.imread(str(drive / "image_02" / "data" / "0000000000.png"))[top:, left:left + CROP_W]
    return sparse, np.where(sparse > 0, 0.0, rest).astype(np.float32), image


def make_tree(out: Path, chosen: list[tuple[str, Path]], ring_step: int, along: int) -> None:
    """The thinned frames as a val_selection_cropped folder (what ``depthmt eval complete --val-dir`` reads)."""
    for sub in ("velodyne_raw", "groundtruth_depth", "image"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    for name, drive in chosen:
        sparse, truth, image = thin(drive, ring_step, along)
        write_kitti_depth(out / "velodyne_raw" / f"{name}_velodyne_raw_image_02.png", sparse)
        write_kitti_depth(out / "groundtruth_depth" / f"{name}_groundtruth_depth_image_02.png", truth)
        cv2.imwrite(str(out / "image" / f"{name}_image_image_02.png"), image)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sets", type=Path, required=True, help="sets built by ../shared/realval/build.py")
    parser.add_argument("--frames", default=None, metavar="NAME,...", help="only these frames [all]")
    parser.add_argument("--weights", action="append", default=None, help="model(s) to score [default weights]")
    parser.add_argument("--work", type=Path, default=None, help="write the thinned trees here [a temporary folder]")
    args = parser.parse_args()
    every = frames(args.sets)
    wanted = set(args.frames.split(",")) if args.frames else {name for name, _ in every}
    if wanted - {name for name, _ in every}:
        parser.error(f"--frames: no such frame(s) {sorted(wanted - {n for n, _ in every})}; "
                     f"the frames are {[n for n, _ in every]}")
    chosen = [(name, drive) for name, drive in every if name in wanted]
    methods = {name: (lambda sparses, fill=fill: [fill(s) for s in sparses]) for name, fill in BASELINES.items()}
    from depthcli.inference import load_model

    models = [str(name or "default") for name in (args.weights or [None])]
    for name, label in zip(args.weights or [None], models):
        methods[label] = load_model(name, "cpu", "fp32").complete  # as `depthmt complete` runs it
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        for pattern, (ring_step, along) in PATTERNS.items():
            make_tree(work / pattern, chosen, ring_step, along)
            samples, _ = index_val_selection(work / pattern, layout="folder")
            rows.append([f"`{pattern}` (every {ring_step} rings, every {along} returns)"]
                        + completion_rows(methods, samples, list(BASELINES), models))
    print(f"Completion of real scans thinned to other LiDARs' patterns, RMSE / MAE mm on the held-out returns "
          f"({len(chosen)} realval frames)\n")
    print(completion_table("pattern", list(methods), models, rows))


if __name__ == "__main__":
    main_reporting_errors(main)
