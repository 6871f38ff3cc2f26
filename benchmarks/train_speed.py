"""Training speed (it/s) of the full recipe for the small and paper-size models.

Runs the real loop (:func:`depthcli.train.train`: data loading, D step, G step, all four loss
terms) on a generated throw-away KITTI + Virtual KITTI tree whose frames are the crop size,
and reports the median it/s over the steps after the first (warm-up) one.

    python benchmarks/train_speed.py --crop 128x256 --batch-size 2 --steps 5 --json speed.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from depthcli.config import PRESETS
from depthcli.data import DataRoots
from depthcli.atomic import atomic_write
from depthcli.errors import main_reporting_errors
from depthcli.io import encode_vkitti_depth, write_kitti_depth, write_rgb
from depthcli.train import TrainConfig, train

DRIVE = "2011_09_26_drive_0001_sync"
FRAMES = 4


def make_tree(root: Path, height: int, width: int) -> DataRoots:
    """A minimal KITTI (completion + raw RGB) and Virtual KITTI 2 tree of random frames."""
    rng = np.random.default_rng(0)
    for frame in range(FRAMES):
        name = f"{frame + 5:010d}.png"
        depth_m = rng.uniform(2.0, 80.0, (height, width)).astype(np.float32)
        rgb = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
        for sub, kind, keep in (("data_depth_annotated", "groundtruth", 0.2), ("data_depth_velodyne", "velodyne_raw", 0.05)):
            folder = root / "kitti" / sub / "train" / DRIVE / "proj_depth" / kind / "image_02"
            folder.mkdir(parents=True, exist_ok=True)
            write_kitti_depth(folder / name, np.where(rng.random((height, width)) < keep, depth_m, 0.0))
        rgb_dir = root / "raw" / DRIVE[:10] / DRIVE / "image_02" / "data"
        rgb_dir.mkdir(parents=True, exist_ok=True)
        write_rgb(rgb_dir / name, rgb)
        vk = root / "vkitti" / "Scene01" / "clone" / "frames"
        (vk / "rgb" / "Camera_0").mkdir(parents=True, exist_ok=True)
        (vk / "depth" / "Camera_0").mkdir(parents=True, exist_ok=True)
        write_rgb(vk / "rgb" / "Camera_0" / f"rgb_{frame:05d}.jpg", rgb)
        atomic_write(vk / "depth" / "Camera_0" / f"depth_{frame:05d}.png", encode_vkitti_depth(depth_m), overwrite=True)
    return DataRoots(root / "kitti", root / "raw", root / "vkitti")


def measure(preset: str, crop: tuple[int, int], batch_size: int, steps: int, workers: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        roots = make_tree(Path(tmp), *crop)
        cfg = TrainConfig(out=str(Path(tmp) / "run"), steps=steps, batch_size=batch_size, crop_hw=crop,
                          workers=workers, device="cpu", log_every=1, val_every=10**9, val_frames=0,
                          ckpt_every=10**9)
        start = time.perf_counter()
        train(cfg, PRESETS[preset], roots)
        wall_s = time.perf_counter() - start
        records = [json.loads(line) for line in (Path(tmp) / "run" / "log.jsonl").read_text().splitlines()]
    rates = [r["it_per_s"] for r in records[1:]] or [records[0]["it_per_s"]]
    it_per_s = statistics.median(rates)
    return {"preset": preset, "crop": f"{crop[0]}x{crop[1]}", "batch_size": batch_size, "steps": steps,
            "it_per_s": round(it_per_s, 4), "images_per_s": round(it_per_s * batch_size, 4),
            "s_per_it": round(1.0 / it_per_s, 3), "wall_s": round(wall_s, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", default="small,paper")
    parser.add_argument("--crop", default="128x256", help="HxW")
    parser.add_argument("--batch-size", type=int, default=2)
    parser.add_argument("--steps", type=int, default=5, help="including one warm-up step")
    parser.add_argument("--workers", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    crop = tuple(int(v) for v in args.crop.split("x"))
    rows = [measure(p, crop, args.batch_size, args.steps, args.workers) for p in args.presets.split(",")]
    print(f"CPU training speed, full recipe (all losses, kitti + vkitti), torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads")
    print(f"{'preset':<8} {'crop':>9} {'batch':>5} {'it/s':>8} {'img/s':>8} {'s/it':>8}")
    for r in rows:
        print(f"{r['preset']:<8} {r['crop']:>9} {r['batch_size']:>5} {r['it_per_s']:>8.3f} {r['images_per_s']:>8.3f} "
              f"{r['s_per_it']:>8.3f}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main_reporting_errors(main)
