"""The shipped default's speed as a fraction of the machine's fp32 GEMM rate, per task, on a real frame.

    git archive e9f808a depthcli | tar -x -C /tmp/before      # an older tree to compare with
    python benchmarks/gemm_fraction.py --frame-dir DRIVE --against /tmp/before --rounds 3

``DRIVE`` is a KITTI raw drive folder (``image_02/data/*.png``, ``velodyne_points/data/*.bin``,
its date's calibration one level up), e.g. one of ``python /work/shared/realval/build.py OUT``'s
``OUT/estimation/kitti_raw/DATE/DRIVE``. ``estimate`` runs on the 375 x 1242 RGB frame,
``complete`` on its scan projected into the same image. FLOPs: ``FlopCounterMode`` over one call
of the network (multiply + add = 2); time: the best (``--stat median``: the median) of ``--repeats`` calls of the
``DepthPredictor`` (fp32, all cores), against the best of ten 2048^3 fp32 ``torch.mm`` timed right
before and after, in the same process. Each code tree runs in its own child process (``PYTHONPATH``), the
trees alternating ``--rounds`` times, so that a drifting load on shared cores hits them alike.

``--malloc default,reuse`` runs each tree with glibc as it comes and with freed memory kept for the
next tensors, as ``depthmt estimate / complete`` run (``depthcli.inference.reuse_freed_memory``;
here through glibc's ``MALLOC_MMAP_THRESHOLD_`` / ``MALLOC_TRIM_THRESHOLD_``, which any tree obeys).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

GEMM_N = 2048


def measure(frame_dir: Path, repeats: int, stat: str = "best", batch_size: int = 1) -> dict:
    """In the child: ``{task: {gflop, ms, gemm_gflops, fraction}}`` for the code on ``sys.path``."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from depthcli import io
    from depthcli.inference import load_model, use_all_cores
    from depthcli.projection import read_scan_depth
    from depthcli.transforms import pad_to_stride

    use_all_cores()
    image = sorted((frame_dir / "image_02" / "data").glob("*.png"))[0]
    rgb = io.read_rgb(image)
    sparse = read_scan_depth(frame_dir / "velodyne_points" / "data" / f"{image.stem}.bin", frame_dir.parent, 2,
                             shape=rgb.shape[:2])
    predictor = load_model(None, device="cpu", precision="fp32")
    a, b = torch.randn(GEMM_N, GEMM_N), torch.randn(GEMM_N, GEMM_N)
    out = {"size": list(rgb.shape[:2]), "threads": torch.get_num_threads()}
    for task, item, channels in (("estimate", rgb, 3), ("complete", sparse, 1)):
        x, _ = pad_to_stride(torch.zeros(batch_size, channels, *item.shape[:2]), predictor.config.stride, "zeros")
        counter = FlopCounterMode(display=False)
        with torch.inference_mode(), counter:
            getattr(predictor.model, task)(x.contiguous(memory_format=torch.channels_last))
        run = getattr(predictor, task)
        mm_before = best_of(lambda: torch.mm(a, b), 5)
        seconds = best_of(lambda: run([item] * batch_size, batch_size), repeats, stat)
        gemm = 2 * GEMM_N**3 / min(mm_before, best_of(lambda: torch.mm(a, b), 5))
        flops = counter.get_total_flops()
        out[task] = {"gflop": flops / batch_size / 1e9, "ms": 1000 * seconds / batch_size, "gemm_gflops": gemm / 1e9,
                     "fraction": flops / seconds / gemm}
    return out


def best_of(fn, repeats: int, stat: str = "best") -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times) if stat == "best" else statistics.median(times)


#: glibc's environment names for the values ``reuse_freed_memory`` sets with mallopt
REUSE_ENV = {"MALLOC_MMAP_THRESHOLD_": str(32 * 1024 * 1024), "MALLOC_TRIM_THRESHOLD_": str(1 << 30)}


def child(code: Path, frame_dir: Path, repeats: int, malloc: str = "default", stat: str = "best",
          batch_size: int = 1) -> dict:
    env = {**os.environ, "PYTHONPATH": str(code), "OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY", "PASSIVE")}
    env.update(REUSE_ENV if malloc == "reuse" else {})
    done = subprocess.run([sys.executable, __file__, "--child", "--frame-dir", str(frame_dir),
                           "--repeats", str(repeats), "--stat", stat, "--batch-size", str(batch_size)], env=env, capture_output=True, text=True, cwd=code)
    if done.returncode != 0:
        raise RuntimeError(f"{code}: {done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frame-dir", type=Path, required=True, help="a KITTI raw drive folder")
    parser.add_argument("--against", type=Path, help="another code tree (a folder holding depthcli/) to compare with")
    parser.add_argument("--rounds", type=int, default=2, help="alternations of the trees [2]")
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per task [5]")
    parser.add_argument("--stat", choices=("best", "median"), default="best",
                        help="of the timed calls: the best (the machine at its quietest) or the median (a typical call)")
    parser.add_argument("--malloc", default="reuse", help="comma-separated: default (glibc as it comes) and / or "
                        "reuse (freed memory kept, as the CLI runs) [reuse]")
    parser.add_argument("--batch-size", type=int, default=1, help="copies of the frame per call, as `depthmt -b N` "
                        "runs a folder of one size; ms and GFLOP are per image [1]")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.batch_size < 1:
        parser.error("--batch-size: expected >= 1")
    if args.child:
        print(json.dumps(measure(args.frame_dir.resolve(), args.repeats, args.stat, args.batch_size)))
        return
    here = Path(__file__).resolve().parents[1]
    trees = {"this tree": here} | ({"--against": args.against.resolve()} if args.against else {})
    modes = [m.strip() for m in args.malloc.split(",") if m.strip()]
    if not modes or set(modes) - {"default", "reuse"}:
        parser.error(f"--malloc: expected default and / or reuse, got {args.malloc!r}")
    runs_of = {(name, mode): (code, mode) for name, code in trees.items() for mode in modes}
    results: dict[str, list[dict]] = {}
    for _ in range(args.rounds):
        for (name, mode), (code, _) in runs_of.items():
            label = name if len(modes) == 1 else f"{name}, malloc {mode}"
            results.setdefault(label, []).append(child(code, args.frame_dir.resolve(), args.repeats, mode, args.stat,
                                                       args.batch_size))
    first = next(iter(results.values()))[0]
    size = first["size"]
    print(f"fp32, {size[0]} x {size[1]}, batch {args.batch_size}, {first['threads']} threads, malloc {args.malloc}, {args.stat} of {args.repeats} calls, "
          f"load average {os.getloadavg()[0]:.1f}")
    print("| code | task | GFLOP | ms (median of rounds) | fp32 GEMM GFLOP/s | fraction of GEMM rate, per round |")
    print("|---|---|---:|---:|---:|---|")
    for name, runs in results.items():
        for task in ("estimate", "complete"):
            fractions = [r[task]["fraction"] for r in runs]
            print(f"| {name} | {task} | {runs[0][task]['gflop']:.1f} | {statistics.median(r[task]['ms'] for r in runs):.0f} | "
                  f"{statistics.median(r[task]['gemm_gflops'] for r in runs):.0f} | "
                  + ", ".join(f"{f:.2f}" for f in fractions) + " |")


if __name__ == "__main__":
    main()
