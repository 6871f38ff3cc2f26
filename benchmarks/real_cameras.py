"""Monocular depth on real photos as other cameras would take them: realval's frames re-imaged, scored.

    python ../shared/realval/build.py SETS
    python benchmarks/real_cameras.py SETS [--split-file LIST] [--weights NAME|PATH] [--work DIR]

Real photos of other cameras with LiDAR ground truth cannot be had here; realval's KITTI frames can be
re-imaged as other cameras would see the same scene. Each camera is a zoom ``z`` about the principal
point: ``z > 1`` crops the central ``1 / z`` of the image (the principal point keeps its place in it)
and enlarges it by ``z`` (a longer lens at KITTI's image size: fx ``z`` x 721.5 px), ``z < 1`` shrinks
the whole image by ``z`` (a lower-resolution camera of KITTI's field of view). The calibration's
``P_rect_02`` and ``S_rect_02`` follow the image, so the scan projects onto it as onto a real camera's
image (the same KITTI raw layout, one date folder per frame), and the ground truth is that projection.
Scored with the Eigen protocol (velodyne ground truth, Garg crop, no median scaling) by the code of
``depthmt eval estimate``: with the camera's focal length given (``--calib-fx``, as ``depthmt estimate
--intrinsics`` is used) and without it (KITTI's assumed). The camera's height and pitch stay KITTI's.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np

from depthcli.eigen import index_eigen, read_eigen_list
from depthcli.errors import main_reporting_errors
from depthcli.evaluate import evaluate_estimation
from depthcli.io import read_calib_file
from depthcli.projection import read_calib_camera

ZOOMS = (1.0, 1.5, 0.5)
CALIB = "calib_cam_to_cam.txt"


def zoom_matrix(zoom: float, left: int, top: int) -> np.ndarray:
    """The ``3 x 3`` map of image coordinates (as ``P_rect`` gives them: 1-based, ``depthcli.projection``)
    from the full image to one cropped at ``(left, top)`` and resized by ``zoom`` (cv2's pixel centres)."""
    return np.array([[zoom, 0.0, 0.5 - zoom * (0.5 + left)],
                     [0.0, zoom, 0.5 - zoom * (0.5 + top)],
                     [0.0, 0.0, 1.0]])


def reimage(image: np.ndarray, cx: float, cy: float, zoom: float) -> tuple[np.ndarray, np.ndarray]:
    """``(image as the zoomed camera sees it, its 3 x 3 coordinate map)``."""
    height, width = image.shape[:2]
    if zoom >= 1.0:  # a longer lens: the central 1 / zoom, principal point in place, enlarged
        left, top = int(round((cx - 1) * (1 - 1 / zoom))), int(round((cy - 1) * (1 - 1 / zoom)))
        crop = image[top:top + int(round(height / zoom)), left:left + int(round(width / zoom))]
        return cv2.resize(crop, None, fx=zoom, fy=zoom, interpolation=cv2.INTER_LINEAR), zoom_matrix(zoom, left, top)
    return cv2.resize(image, None, fx=zoom, fy=zoom, interpolation=cv2.INTER_AREA), zoom_matrix(zoom, 0, 0)


def write_camera(raw: Path, out: Path, items, zoom: float) -> None:
    """``out``: the frames of ``items`` (an index over the KITTI raw tree ``raw``) re-imaged at ``zoom``."""
    for item in items:
        date = out / item.frame.date
        drive = item.rgb.parents[2].name
        (date / drive / "image_02" / "data").mkdir(parents=True, exist_ok=True)
        (date / drive / "velodyne_points" / "data").mkdir(parents=True, exist_ok=True)
        shutil.copy(raw / item.frame.date / "calib_velo_to_cam.txt", date / "calib_velo_to_cam.txt")
        shutil.copy(item.velodyne, date / drive / "velodyne_points" / "data" / item.velodyne.name)
        calib = read_calib_file(raw / item.frame.date / CALIB, required={"P_rect_02": 12})
        projection = calib["P_rect_02"].reshape(3, 4)
        image, warp = reimage(cv2.imread(str(item.rgb)), projection[0, 2], projection[1, 2], zoom)
        cv2.imwrite(str(date / drive / "image_02" / "data" / item.rgb.name), image)
        moved = warp @ projection
        lines = []
        for line in (raw / item.frame.date / CALIB).read_text().splitlines():
            key = line.split(":", 1)[0]
            if key == "P_rect_02":
                line = "P_rect_02: " + " ".join(f"{v:.12e}" for v in moved.ravel())
            elif key == "S_rect_02":
                line = f"S_rect_02: {image.shape[1]:.6e} {image.shape[0]:.6e}"
            lines.append(line)
        (date / CALIB).write_text("\n".join(lines) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sets", type=Path, help="the folder ../shared/realval/build.py wrote")
    parser.add_argument("--split-file", type=Path, default=None,
                        help="an Eigen-style list of some of the frames [SETS/estimation/split.txt]")
    parser.add_argument("--weights", default=None, help="model to score [default weights]")
    parser.add_argument("--zooms", default=",".join(f"{z:g}" for z in ZOOMS), help="cameras, as zooms of KITTI's")
    parser.add_argument("--work", type=Path, default=None, help="write the re-imaged trees here [a temporary folder]")
    args = parser.parse_args()
    raw = args.sets / "estimation" / "kitti_raw"
    if not raw.is_dir():
        parser.error(f"{args.sets}: no estimation/kitti_raw/ in it; give the folder ../shared/realval/build.py wrote")
    try:
        zooms = [float(z) for z in args.zooms.split(",") if z.strip()]
    except ValueError:
        zooms = []
    if not zooms or not all(0.2 <= z <= 4.0 for z in zooms):
        parser.error(f"--zooms {args.zooms}: expected comma-separated zooms between 0.2 and 4")
    frames = read_eigen_list(args.split_file or args.sets / "estimation" / "split.txt")
    items, _ = index_eigen(frames, raw)
    from depthcli.inference import load_model

    predictor = load_model(args.weights, device="cpu", precision="fp32")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        for zoom in zooms:
            out = work / f"zoom_{zoom:g}"
            made = out / "frames.txt"  # what the tree holds: reused only for the same frames of the same sets
            wanted = f"{args.sets.resolve()}\n" + "".join(f"{item.rgb}\n" for item in items)
            if made.is_file() and made.read_text() != wanted:
                raise SystemExit(f"{out}: holds another set of frames; give another --work")
            if not made.is_file():
                write_camera(raw, out, items, zoom)
                made.write_text(wanted)
            cam_items, _ = index_eigen(frames, out)
            shape = cv2.imread(str(cam_items[0].rgb)).shape
            fx, _ = read_calib_camera(out / cam_items[0].frame.date, cam_items[0].frame.camera)
            for given in (True, False):
                metrics = evaluate_estimation(predictor.estimate, cam_items, out, calib_fx=given).metrics
                rows.append(f"| x{zoom:g}: fx {fx:.0f} px, {shape[1]} x {shape[0]} | "
                            f"{'given' if given else 'not given (KITTI assumed)'} | {metrics['abs_rel']:.3f} | "
                            f"{metrics['rmse']:.2f} | {metrics['delta1']:.3f} |")
    print(f"{args.weights or 'default weights'} on {len(items)} real frames re-imaged as other cameras "
          "(Eigen protocol, velodyne ground truth, Garg crop, no median scaling)\n")
    print("| camera | focal length | Abs Rel | RMSE m | d1 |")
    print("|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main_reporting_errors(main)
