"""Completion scored on real accumulated depth: a raw drive's scans registered to each other and accumulated.

    python benchmarks/real_accumulated.py                              # ../shared/realdrive, default weights
    python benchmarks/real_accumulated.py --drive RAW/2011_09_26/2011_09_26_drive_0001_sync --weights a.pt
    python benchmarks/real_accumulated.py --neighbours 2 --every 1 --work /tmp/acc   # keep the trees

KITTI's annotated depth was made by accumulating 11 registered scans around each frame (and removing what
stereo did not confirm); realval cannot give such depth, a raw drive can. Each scan is registered to the one
before it (point-to-plane ICP on 0.3 m voxels within 40 m, correspondences beyond 1 m dropped: the static
scene outweighs the traffic), then for every ``--every``-th frame with ``--neighbours`` frames on each side
the scans of those frames are moved into its velodyne frame and projected with its own (nearest per
pixel, val_selection crop), keeping a return only if it lies within 10 % of the nearest one in its 7 x 7
window (what another viewpoint sees through a foreground is dropped; moving objects are not removed).
Protocols: ``scan``: the frame's own scan in, the accumulated returns where it has none the ground truth
(KITTI's completion test); ``denser S``: a seeded share S of the frame's scan and accumulated depth in, the
rest the ground truth (``benchmarks/dense_input.py``'s protocol). RMSE / MAE mm, devkit protocol, with the
code of ``depthmt eval complete``; the last columns are each model over the best classical fill. Needs scipy
(``.[baselines]``).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from depthcli.baselines import BASELINES
from depthcli.data import index_val_selection
from depthcli.errors import main_reporting_errors
from depthcli.evaluate import completion_rows, completion_table
from depthcli.io import read_calib_file, read_velodyne_points, write_kitti_depth
from depthcli.projection import project_points, projection_matrix

REALDRIVE = Path(__file__).resolve().parents[1].parent / "shared" / "realdrive" / "2011_09_26" / "2011_09_26_drive_0000_sync"
CROP_H, CROP_W = 352, 1216
VOXEL_M, RANGE_M, TRIM_M, ICP_STEPS = 0.3, 40.0, 1.0, 30
OCCLUSION_WINDOW, OCCLUSION_MARGIN = 7, 0.1
VIEW_WINDOW, VIEW_MARGIN, VIEW_MARGIN_M = 5, 0.05, 0.3  #: a scan sees a return: within 5 % (>= 0.3 m) in a 5 x 5 window


def _voxels(points: np.ndarray) -> np.ndarray:
    """One point per ``VOXEL_M`` voxel, within ``RANGE_M``."""
    points = points[np.linalg.norm(points, axis=1) < RANGE_M]
    _, first = np.unique(np.floor(points / VOXEL_M).astype(np.int64), axis=0, return_index=True)
    return points[np.sort(first)]


def register(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The ``4 x 4`` rigid transform taking ``source``'s points (``N x 3``, metres) onto ``target``'s:
    point-to-plane ICP from the identity, small-angle steps re-orthonormalised, trimmed at ``TRIM_M``."""
    from scipy.spatial import cKDTree

    target, source = _voxels(target), _voxels(source)
    tree = cKDTree(target)
    _, near = tree.query(target, 12)
    spread = target[near] - target[near].mean(axis=1, keepdims=True)
    normals = np.linalg.eigh(np.einsum("nki,nkj->nij", spread, spread))[1][:, :, 0]
    transform = np.eye(4)
    for step in range(ICP_STEPS):
        moved = source @ transform[:3, :3].T + transform[:3, 3]
        distance, match = tree.query(moved)
        close = distance < (TRIM_M if step >= 5 else 3 * TRIM_M)
        p, q, n = moved[close], target[match[close]], normals[match[close]]
        solution = np.linalg.lstsq(np.concatenate([np.cross(p, n), n], axis=1), ((q - p) * n).sum(axis=1), rcond=None)[0]
        a, b, c = solution[:3]
        u, _, vt = np.linalg.svd(np.array([[1, -c, b], [c, 1, -a], [-b, a, 1]]))
        update = np.eye(4)
        update[:3, :3], update[:3, 3] = u @ vt, solution[3:]
        transform = update @ transform
    return transform


def views(accumulated: torch.Tensor, maps: list[torch.Tensor]) -> torch.Tensor:
    """Per pixel of ``accumulated`` (``1 x 1 x H x W`` metres), how many of the scans' depth maps ``maps``
    (each as ``accumulated``) have a return within ``VIEW_MARGIN`` of its depth (at least ``VIEW_MARGIN_M``)
    in the ``VIEW_WINDOW`` window around it."""
    reach = VIEW_WINDOW // 2
    margin = torch.clamp(accumulated * VIEW_MARGIN, min=VIEW_MARGIN_M)
    count = torch.zeros_like(accumulated)
    for depth in maps:
        padded = F.pad(depth, [reach] * 4)
        seen = torch.zeros_like(accumulated, dtype=torch.bool)
        for dy in range(VIEW_WINDOW):
            for dx in range(VIEW_WINDOW):
                shifted = padded[..., dy:dy + depth.shape[-2], dx:dx + depth.shape[-1]]
                seen |= (shifted > 0) & ((shifted - accumulated).abs() <= margin)
        count += seen.to(count.dtype)
    return count


def accumulate(scans: list[np.ndarray], poses: list[np.ndarray], frame: int, neighbours: int, projection: np.ndarray,
               shape: tuple[int, int], min_views: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """``(the frame's own scan, its accumulated depth)`` as val_selection crops in metres (0 = none).

    ``min_views`` > 1 keeps an accumulated return only where that many of the scans see it (:func:`views`):
    a moving object's returns from other frames, which lie where it no longer is, and returns registered
    wrong are seen by few scans (KITTI removed such returns by their disagreement with stereo)."""
    height, width = shape
    top, left = height - CROP_H, (width - CROP_W) // 2

    def depth_map(points: np.ndarray) -> np.ndarray:
        pixel, depth, _ = project_points(points, projection, shape)
        full = np.zeros(height * width, np.float32)
        full[pixel] = depth
        return full.reshape(height, width)[top:, left:left + CROP_W]

    inverse = np.linalg.inv(poses[frame])
    moved = []
    for other in range(frame - neighbours, frame + neighbours + 1):
        relative = inverse @ poses[other]
        points = scans[other].copy()
        points[:, :3] = points[:, :3] @ relative[:3, :3].T + relative[:3, 3]
        moved.append(points)
    accumulated = torch.from_numpy(depth_map(np.concatenate(moved)))[None, None]
    nearest = -F.max_pool2d(-torch.where(accumulated > 0, accumulated, torch.full_like(accumulated, 1e4)),
                            OCCLUSION_WINDOW, 1, OCCLUSION_WINDOW // 2)
    kept = torch.where(accumulated <= nearest * (1 + OCCLUSION_MARGIN), accumulated, torch.zeros_like(accumulated))
    if min_views > 1:
        seen = views(kept, [torch.from_numpy(depth_map(points))[None, None] for points in moved])
        kept = torch.where(seen >= min_views, kept, torch.zeros_like(kept))
    return depth_map(scans[frame]), kept[0, 0].numpy()


def write_pair(folder: Path, name: str, sparse: np.ndarray, truth: np.ndarray, image: np.ndarray) -> None:
    """One frame of a val_selection_cropped folder (the image is only what the layout asks for: DG reads no RGB)."""
    for sub, depth in (("velodyne_raw", sparse), ("groundtruth_depth", truth)):
        (folder / sub).mkdir(parents=True, exist_ok=True)
        write_kitti_depth(folder / sub / f"{name}_{sub}_image_02.png", depth.astype(np.float32))
    (folder / "image").mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(folder / "image" / f"{name}_image_image_02.png"), image)


def crop_image(drive: Path, file: Path, shape: tuple[int, int]) -> np.ndarray:
    """The frame's image_02 crop (BGR), or a grey one where the drive has no images."""
    height, width = shape
    path = drive / "image_02" / "data" / f"{file.stem}.png"
    image = cv2.imread(str(path)) if path.is_file() else None
    if image is None or image.shape[:2] != (height, width):
        return np.full((CROP_H, CROP_W, 3), 128, np.uint8)
    top, left = height - CROP_H, (width - CROP_W) // 2
    return image[top:, left:left + CROP_W]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--drive", type=Path, default=REALDRIVE, help="a KITTI raw drive folder (its calib one up)")
    parser.add_argument("--neighbours", type=int, default=4, help="frames accumulated on each side [4]")
    parser.add_argument("--every", type=int, default=3, help="score every N-th frame [3]")
    parser.add_argument("--shares", default="0.05,0.25,0.5", help="denser protocols' shares in")
    parser.add_argument("--weights", action="append", default=None, help="model(s) to score [default weights]")
    parser.add_argument("--min-views", type=int, default=1,
                        help="keep an accumulated return only where this many scans see it [1: all kept]")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--work", type=Path, default=None, help="write the trees here [a temporary folder]")
    args = parser.parse_args()
    if not (args.drive / "velodyne_points" / "data").is_dir():
        parser.error(f"--drive {args.drive}: no velodyne_points/data/ in it; give a KITTI raw drive folder "
                     "(<date>/<date>_drive_<n>_sync, its calib_*.txt one folder up)")
    files = sorted((args.drive / "velodyne_points" / "data").glob("*.bin"))
    if args.neighbours < 1 or args.every < 1:
        parser.error("--neighbours and --every must be at least 1")
    if not 1 <= args.min_views <= 2 * args.neighbours + 1:
        parser.error(f"--min-views {args.min_views}: expected 1 to {2 * args.neighbours + 1} (the scans accumulated)")
    if len(files) < 2 * args.neighbours + 1:
        parser.error(f"--drive {args.drive}: {len(files)} scans, fewer than the {2 * args.neighbours + 1} "
                     "one frame with its --neighbours needs")
    shares = [float(s) for s in args.shares.split(",") if s.strip()]
    if not shares or not all(0 < s < 1 for s in shares):
        parser.error(f"--shares {args.shares}: expected fractions between 0 and 1, comma-separated")
    cam_to_cam = read_calib_file(args.drive.parent / "calib_cam_to_cam.txt", {"R_rect_00": 9, "P_rect_02": 12, "S_rect_02": 2})
    velo_to_cam = read_calib_file(args.drive.parent / "calib_velo_to_cam.txt", {"R": 9, "T": 3})
    projection, shape = projection_matrix(cam_to_cam, velo_to_cam, 2)
    scans = [read_velodyne_points(f) for f in files]
    poses = [np.eye(4)]
    for before, scan in zip(scans, scans[1:]):  # each scan onto the one before it
        poses.append(poses[-1] @ register(scan[:, :3].astype(np.float64), before[:, :3].astype(np.float64)))
    methods = {name: (lambda sparses, fill=fill: [fill(s) for s in sparses]) for name, fill in BASELINES.items()}
    from depthcli.inference import load_model

    models = [str(name or "default") for name in (args.weights or [None])]
    for name, label in zip(args.weights or [None], models):
        methods[label] = load_model(name, "cpu", "fp32").complete
    protocols = ["scan"] + [f"denser {share:g}" for share in shares]
    rng = np.random.default_rng(args.seed)
    frames = list(range(args.neighbours, len(files) - args.neighbours, args.every))
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        for frame in frames:
            own, accumulated = accumulate(scans, poses, frame, args.neighbours, projection, shape, args.min_views)
            name = f"frame_{frame:04d}"
            image = crop_image(args.drive, files[frame], shape)
            write_pair(work / "scan", name, own, np.where(own > 0, 0, accumulated), image)
            everything = np.where(own > 0, own, accumulated)
            for share, protocol in zip(shares, protocols[1:]):
                keep = (everything > 0) & (rng.random(everything.shape) < share)
                write_pair(work / protocol.replace(" ", "_"), name, np.where(keep, everything, 0),
                           np.where(keep, 0, everything), image)
        rows = []
        for protocol in protocols:
            samples, _ = index_val_selection(work / protocol.replace(" ", "_"), layout="folder")
            rows.append([protocol] + completion_rows(methods, samples, list(BASELINES), models))
    print(f"Completion on accumulated real depth, RMSE / MAE mm ({args.drive.name}: {len(frames)} frames, "
          f"+-{args.neighbours} scans accumulated, each return seen by >= {args.min_views})\n")
    print(completion_table("protocol", list(methods), models, rows))


if __name__ == "__main__":
    main_reporting_errors(main)
