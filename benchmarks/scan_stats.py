"""Simulated LiDAR scans next to real ones: returns in the image, depth, rings, points per scan, mixed returns.

    python benchmarks/scan_stats.py --synthetic SYNTH_OUT --real-sets REALVAL_SETS [--every 8]

SYNTH_OUT is a `depthmt synth` folder (its kitti/ and kitti_raw/ trees); REALVAL_SETS is what
``../shared/realval/build.py`` wrote (its completion/full64 crops) and the shared folder's raw
scans (``--real-scans``, default ``../shared/realval/kitti_object/velodyne``).

Mixed returns: of the depth edges along a laser's turn (two returns two steps apart whose
ranges differ by more than max(1 m, 10 %), within 45 degrees of straight ahead), the share
whose return in between lies clearly between the two (0.3 m / 5 % from both).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from depthcli.errors import main_reporting_errors
from depthcli.io import read_kitti_depth, read_velodyne_points
from depthcli.train.scans import load_scan, scan_rings

CROP_H, CROP_W = 352, 1216


def crop_stats(pngs: list[Path]) -> tuple[np.ndarray, float]:
    counts, depths = [], []
    for png in pngs:
        depth = read_kitti_depth(png)
        height, width = depth.shape
        left = (width - CROP_W) // 2
        depth = depth[height - CROP_H:, left:left + CROP_W]
        counts.append(int((depth > 0).sum()))
        depths.append(np.median(depth[depth > 0]))
    return np.array(counts), float(np.median(depths))


def edge_returns(points: np.ndarray) -> tuple[int, int]:
    """``(depth edges, mixed returns)`` along the rings of one scan (see the module docstring)."""
    ring = scan_rings(points)
    r = np.linalg.norm(points[:, :3], axis=1)
    azimuth = np.arctan2(points[:, 1], points[:, 0])
    ahead = (points[:, 0] > 0) & (np.abs(azimuth) < np.deg2rad(45))
    step = np.abs(np.diff(azimuth)) < 0.006  # neighbouring firings (~0.003 rad apart), no return missing
    ok = (ring[:-2] == ring[2:]) & ahead[:-2] & ahead[1:-1] & ahead[2:] & step[:-1] & step[1:]
    near, far, middle = np.minimum(r[:-2], r[2:]), np.maximum(r[:-2], r[2:]), r[1:-1]
    edge = ok & (far - near > np.maximum(1.0, 0.1 * near))
    margin = np.maximum(0.3, 0.05 * near)
    return int(edge.sum()), int((edge & (middle > near + margin) & (middle < far - margin)).sum())


def mixed_share(scans: list[Path]) -> float:
    """Mixed returns per depth edge over ``scans``, in %."""
    found = np.array([edge_returns(read_velodyne_points(path)) for path in scans]).sum(axis=0)
    return 100.0 * found[1] / max(found[0], 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--synthetic", type=Path, required=True)
    parser.add_argument("--real-sets", type=Path, required=True)
    parser.add_argument("--real-scans", type=Path,
                        default=Path(__file__).resolve().parents[1].parent / "shared" / "realval" / "kitti_object" / "velodyne")
    parser.add_argument("--every", type=int, default=8)
    args = parser.parse_args()
    pixels = CROP_H * CROP_W
    rows = []
    syn_png = sorted(args.synthetic.glob("kitti/data_depth_velodyne/*/*/proj_depth/velodyne_raw/image_02/*.png"))
    syn_bin = sorted(args.synthetic.glob("kitti_raw/*/*_sync/velodyne_points/data/*.bin"))[::args.every]
    counts, median = crop_stats(syn_png[::args.every])
    rings = [len(np.unique(load_scan(b, b.parents[3]).ring)) for b in syn_bin]
    points = [len(read_velodyne_points(b)) for b in syn_bin]
    all_rings = [scan_rings(read_velodyne_points(b)).max() + 1 for b in syn_bin]
    rows.append(("synthetic", len(counts), counts, median, all_rings, rings, points, mixed_share(syn_bin)))
    counts, median = crop_stats(sorted((args.real_sets / "completion" / "full64" / "velodyne_raw").glob("*.png")))
    real_bin = sorted(args.real_scans.glob("*.bin"))
    all_rings = [scan_rings(read_velodyne_points(b)).max() + 1 for b in real_bin]
    points = [len(read_velodyne_points(b)) for b in real_bin]
    rows.append(("real", len(counts), counts, median, all_rings, None, points, mixed_share(real_bin)))
    print(f"| scans | returns in the {CROP_W} x {CROP_H} crop | median depth | ring segments | rings in the image | "
          "points per scan | mixed returns at edges |")
    print("|---|---|---|---|---|---|---|")
    for name, n, c, med, ring_all, ring_img, pts, mixed in rows:
        in_image = f"{min(ring_img)}-{max(ring_img)}" if ring_img else "-"
        print(f"| {name} ({n}) | {c.min():,}-{c.max():,} ({100 * c.min() / pixels:.2f}-{100 * c.max() / pixels:.2f} %) | "
              f"{med:.1f} m | {min(ring_all)}-{max(ring_all)} | {in_image} | {min(pts):,}-{max(pts):,} | {mixed:.1f} % |")


if __name__ == "__main__":
    main_reporting_errors(main)
