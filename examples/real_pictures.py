"""The README's real-frame pictures: a real KITTI scan, its completion and the estimate.

    python ../shared/realval/build.py SETS
    python examples/real_pictures.py SETS examples/real [--frame test_000000] [--weights NAME|PATH]

Writes ``<frame>_rgb.jpg``, ``<frame>_lidar_color.png`` (the scan's returns, dilated 3x3 so they
show at page size), ``<frame>_complete_color.png`` and ``<frame>_estimate_color.png``, all with
``depthmt``'s colour map (0-80 m). The frames are KITTI's (CC BY-NC-SA 3.0): not for the wheel.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from depthcli import complete, estimate
from depthcli.imgproc import dilate
from depthcli.io import read_kitti_depth, read_rgb, write_color, write_rgb


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sets", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--frame", default="test_000000")
    parser.add_argument("--weights", default=None)
    args = parser.parse_args()
    base = args.sets / "completion" / "full64"
    sparse = read_kitti_depth(base / "velodyne_raw" / f"{args.frame}_velodyne_raw_image_02.png")
    rgb = read_rgb(base / "image" / f"{args.frame}_image_image_02.png")
    args.out.mkdir(parents=True, exist_ok=True)
    # the nearest return wins the dilation: dilate the inverse depth
    shown = np.where(sparse > 0, 1.0 / np.maximum(sparse, 1e-3), 0.0)
    shown = dilate(shown, "full", 3)
    write_rgb(args.out / f"{args.frame}_rgb.jpg", rgb, overwrite=True)
    write_color(args.out / f"{args.frame}_lidar_color.png", np.where(shown > 0, 1.0 / np.maximum(shown, 1e-6), 0.0),
                overwrite=True)
    write_color(args.out / f"{args.frame}_complete_color.png", complete(sparse, weights=args.weights, device="cpu"),
                overwrite=True)
    write_color(args.out / f"{args.frame}_estimate_color.png", estimate(rgb, weights=args.weights, device="cpu"),
                overwrite=True)
    print(f"wrote 4 pictures of {args.frame} to {args.out}")


if __name__ == "__main__":
    main()
