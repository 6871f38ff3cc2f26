"""depthmt benchmark: matrix-multiply peak, model-only speed, decode / encode, CLI end to end, RSS.

    python benchmarks/bench.py --json bench.json            # full run (a few minutes on 2 cores)
    python benchmarks/bench.py --quick                      # the default's design, 375 x 1242, < 5 min
    python benchmarks/bench.py --quick --profile --images 0 # and the share of time per kind of op

Every figure is a median over ``--repeats`` runs in this process, so compare rows of the same
run only. Model FLOPs are counted with ``torch.utils.flop_counter.FlopCounterMode`` (multiply
+ add = 2 FLOPs; element-wise ops not counted) over one call; "fraction of fp32 GEMM" is that
count over the model's time, divided by the rate of a 2048^3 fp32 ``torch.mm`` timed in the
same run. Weights are random (speed does not depend on them); BatchNorm statistics are
randomised so that folding is exercised. Reduced precisions are timed only where the hardware
has them natively (bf16: AVX512-BF16 / AMX on a CPU; otherwise torch emulates it, hundreds of
times slower, and the run says why it skipped it).

End to end runs the real CLI (``python -m depthcli estimate``) in a child process over a
generated folder, with the ``small`` config saved by ``depthcli.weights.save_checkpoint``.
Its steady-state ms/image (between the 10th and the last finished image, so start-up and the
first batch are excluded) is compared with model-only + decode + encode of one image, measured
right before and after that CLI run (mean of the two).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# as the CLI does (depthcli/cli/predict.py): OpenMP workers sleep instead of spinning, so CPU
# time measures work; must be set before torch is imported
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

SIZES = [(352, 1216), (375, 1242)]  # KITTI crop used in training, full KITTI frame
PRECISIONS = ["fp32", "bf16"]
#: --profile: aten op -> kind of work (the rest is element-wise)
OP_KINDS = {
    "convolution": ("conv", "mkldnn_convolution", "_slow_conv2d", "addmm", "mm"),
    "copy / layout": ("copy_", "cat", "clone", "contiguous", "to_dense", "stack"),
    "upsampling": ("upsample",),
    "pooling": ("avg_pool2d", "max_pool2d"),
    "fills' indexing (cumsum, gather, scatter, min / max)": ("cumsum", "gather", "scatter", "amax", "amin"),
}


def native_precisions() -> tuple[list[str], list[str]]:
    """``(precisions to time on this CPU, one line per skipped precision saying why)``."""
    from depthcli.inference import cpu_has_native_bf16

    skipped = ["fp16: not timed on a CPU (refused by --precision there)"]
    if cpu_has_native_bf16():
        return ["fp32", "bf16"], skipped
    skipped.insert(0, "bf16: not timed, this CPU has no native bf16 (no avx512_bf16 / amx_bf16 in /proc/cpuinfo); "
                      "torch would emulate it, hundreds of times slower, and --precision auto picks fp32 here")
    return ["fp32"], skipped
KITTI = (375, 1242)


def timed_ms(fn, repeats: int, warmup: int = 1) -> tuple[float, float]:
    """Median wall ms and median process CPU ms (all threads) of ``fn``.

    CPU time barely changes when other processes share the cores, so ``cpu / threads`` is a
    steadier estimate of the wall time on an idle machine (with OMP_WAIT_POLICY=PASSIVE,
    waiting threads do not burn CPU time).
    """
    for _ in range(warmup):
        fn()
    walls, cpus = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - start)
        cpus.append(time.process_time() - start_cpu)
    return 1000 * statistics.median(walls), 1000 * statistics.median(cpus)


def median_ms(fn, repeats: int, warmup: int = 1) -> float:
    return timed_ms(fn, repeats, warmup)[0]


def rss_mb() -> float:
    """Current resident set size (VmRSS) in MB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def peak_rss_mb() -> float:
    """Peak resident set size of this process in MB (VmHWM: unlike ``getrusage``'s ru_maxrss it
    does not inherit the parent's peak across fork + exec)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KB on Linux


# ----------------------------------------------------------------------------- inputs


def kitti_like_rgb(height: int, width: int, seed: int = 0) -> np.ndarray:
    """A smooth road-scene-like image with texture noise (random noise alone compresses badly)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:height, 0:width].astype(np.float32)
    base = np.stack([120 + 60 * np.sin(x / 97 + seed), 110 + 50 * np.cos(y / 41), 100 + 0.05 * x], axis=-1)
    base[y > height * 0.55] *= 0.6  # "road"
    return np.clip(base + rng.normal(0, 12, base.shape), 0, 255).astype(np.uint8)


def kitti_like_depth(height: int, width: int, seed: int = 0) -> np.ndarray:
    """Ground-plane depth (metres) rising to 80 m at the horizon, with small noise."""
    rng = np.random.default_rng(seed)
    y = np.arange(height, dtype=np.float32)[:, None] - 0.4 * height
    depth = np.where(y > 1, 1.65 * 720 / np.maximum(y, 1), 80.0)
    depth = np.clip(depth + rng.normal(0, 0.05, (height, width)), 1, 80).astype(np.float32)
    return depth


def sparse_like(height: int, width: int, seed: int = 0, density: float = 0.05) -> np.ndarray:
    depth = kitti_like_depth(height, width, seed)
    depth[np.random.default_rng(seed + 1).uniform(size=depth.shape) > density] = 0
    return depth


def random_model(config):
    import torch

    from depthcli.models import DepthModel

    torch.manual_seed(0)
    model = DepthModel(config)
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, torch.nn.BatchNorm2d):
                module.running_mean.uniform_(-0.2, 0.2)
                module.running_var.uniform_(0.5, 2.0)
    return model.eval()


# ----------------------------------------------------------------------------- sections


def bench_matmul(repeats: int, precisions: list[str], n: int = 2048) -> dict:
    import torch

    out = {}
    for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        if name not in precisions:
            continue
        a = torch.randn(n, n).to(dtype)
        b = torch.randn(n, n).to(dtype)
        ms, cpu_ms = timed_ms(lambda: torch.mm(a, b), max(repeats, 5), warmup=2)
        out[name] = 2 * n**3 / (ms / 1000) / 1e9
        out[name + "_from_cpu_time"] = 2 * n**3 / (cpu_ms / torch.get_num_threads() / 1000) / 1e9
    return out


def count_flops(predictor, task: str, height: int, width: int) -> int:
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from depthcli.transforms import pad_to_stride

    channels = 3 if task == "estimate" else 1
    x, _ = pad_to_stride(torch.rand(1, channels, height, width), predictor.config.stride, "zeros")
    fn = predictor.model.estimate if task == "estimate" else predictor.model.complete
    counter = FlopCounterMode(display=False)
    with torch.inference_mode(), counter:
        fn(x.to(predictor.dtype).contiguous(memory_format=torch.channels_last))
    return counter.get_total_flops()


def bench_models(configs: list[str], sizes, repeats: int, peak: dict, precisions: list[str],
                 compile: bool = False) -> tuple[list, dict]:
    from depthcli.config import PRESETS
    from depthcli.inference import DepthPredictor

    import torch

    rows, accuracy, threads = [], {}, torch.get_num_threads()
    for name in configs:
        # "NAME-fill": that preset with the fill-input DG (ModelConfig.dg_input = "fill")
        base, _, variant = name.partition("-")
        config = PRESETS[base] if not variant else dataclasses.replace(PRESETS[base], dg_input=variant)
        model = random_model(config)
        predictors = {p: DepthPredictor(model, device="cpu", precision=p) for p in precisions}
        if compile:  # the warm-up run of each size compiles (tens of seconds), then timed runs
            predictors.update({f"{p}+compile": DepthPredictor(model, device="cpu", precision=p, compile=True)
                               for p in precisions})
        for task in ("estimate", "complete"):
            for height, width in sizes:
                item = kitti_like_rgb(height, width) if task == "estimate" else sparse_like(height, width)
                flops = count_flops(predictors["fp32"], task, height, width)
                outs = {}
                for precision, predictor in predictors.items():
                    run = getattr(predictor, task)
                    reps = repeats if base != "paper" or precision == "bf16" else max(2, repeats - 1)
                    ms, cpu_ms = timed_ms(lambda: outs.__setitem__(precision, run([item], 1)[0]), reps)
                    gflops = flops / (ms / 1000) / 1e9
                    cpu_wall_ms = cpu_ms / threads
                    rows.append({"config": name, "task": task, "size": f"{height}x{width}", "precision": precision,
                                 "ms_per_image": ms, "gflop_per_image": flops / 1e9, "gflops": gflops,
                                 "pct_of_matmul_peak": 100 * gflops / peak[precision.split("+")[0]],
                                 "fraction_of_fp32_gemm": gflops / peak["fp32"],
                                 "cpu_ms_per_image_per_thread": cpu_wall_ms,
                                 "pct_of_matmul_peak_from_cpu_time":
                                     100 * flops / (cpu_wall_ms / 1000) / 1e9 / peak[precision.split("+")[0] + "_from_cpu_time"]})
                    print(f"  {name:6s} {task:8s} {height}x{width} {precision}: {ms:8.1f} ms  "
                          f"{gflops:6.1f} GFLOP/s = {gflops / peak['fp32']:.2f} of fp32 GEMM  "
                          f"(cpu/thread {cpu_wall_ms:.1f} ms)", file=sys.stderr, flush=True)
                if "bf16" in outs:
                    rel = np.abs(outs["bf16"] - outs["fp32"]) / outs["fp32"]
                    accuracy[f"{name}/{task}/{height}x{width}"] = float(np.median(rel))
    return rows, accuracy


def profile_tasks(config_name: str, height: int, width: int) -> dict:
    """Share of the model's time per kind of op (:data:`OP_KINDS`), per task: two fp32 calls under torch.profiler.

    Self CPU time of the aten ops, so nested ops are not counted twice.
    """
    from torch.profiler import ProfilerActivity, profile

    from depthcli.config import PRESETS
    from depthcli.inference import DepthPredictor

    base, _, variant = config_name.partition("-")
    config = PRESETS[base] if not variant else dataclasses.replace(PRESETS[base], dg_input=variant)
    predictor = DepthPredictor(random_model(config), device="cpu", precision="fp32")
    shares = {}
    for task in ("estimate", "complete"):
        item = kitti_like_rgb(height, width) if task == "estimate" else sparse_like(height, width)
        run = getattr(predictor, task)
        run([item], 1)
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            run([item], 1)
            run([item], 1)
        times: dict[str, float] = {}
        for event in prof.key_averages():
            if not event.key.startswith("aten::"):
                continue
            op = event.key[len("aten::"):]
            kind = next((k for k, names in OP_KINDS.items() if any(op.startswith(n) for n in names)), "element-wise")
            times[kind] = times.get(kind, 0.0) + event.self_cpu_time_total
        total = sum(times.values()) or 1.0
        shares[task] = {kind: t / total for kind, t in sorted(times.items(), key=lambda kv: -kv[1])}
        print(f"  profile {task}: " + ", ".join(f"{k} {100 * v:.0f} %" for k, v in shares[task].items()),
              file=sys.stderr, flush=True)
    return shares


def e2e_parts(repeats: int, batch_size: int, folder: Path, precisions: list[str]):
    """Returns ``parts(precision) -> {model_ms, decode_ms, encode_ms}``: the pieces of one CLI
    image (``small`` estimate on KITTI frames in CLI-sized batches, PNG decode, level-1 encode).
    Measured right before and after each CLI run, since the load on shared cores drifts."""
    from depthcli import io
    from depthcli.config import PRESETS
    from depthcli.inference import DepthPredictor

    model = random_model(PRESETS["small"])
    batch = [kitti_like_rgb(*KITTI, s) for s in range(batch_size)]
    predictors = {p: DepthPredictor(model, device="cpu", precision=p) for p in precisions}
    png = sorted(folder.iterdir())[0]
    depth = kitti_like_depth(*KITTI)

    def parts(precision: str) -> dict:
        run = predictors[precision].estimate
        return {"model_ms": median_ms(lambda: run(batch, batch_size), repeats) / batch_size,
                "decode_ms": median_ms(lambda: io.read_rgb(png), 3 * repeats),
                "encode_ms": median_ms(lambda: io.encode_kitti_depth(depth, 1), 3 * repeats)}

    return parts


def bench_io(repeats: int, workdir: Path) -> dict:
    import cv2

    from depthcli import io

    height, width = KITTI
    rgb = kitti_like_rgb(height, width)
    png, jpg = workdir / "frame.png", workdir / "frame.jpg"
    cv2.imwrite(str(png), rgb[:, :, ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 3])  # as KITTI's PNGs
    cv2.imwrite(str(jpg), rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
    reps = max(15, 5 * repeats)
    out = {"decode_png_rgb_ms": median_ms(lambda: io.read_rgb(png), reps, 3),
           "decode_jpeg_rgb_ms": median_ms(lambda: io.read_rgb(jpg), reps, 3)}
    depth = kitti_like_depth(height, width)
    for level in (0, 1, 3):
        out[f"encode_png16_level{level}_ms"] = median_ms(lambda: io.encode_kitti_depth(depth, level), reps, 3)
        out[f"encode_png16_level{level}_kb"] = len(io.encode_kitti_depth(depth, level)) / 1024
    return out


def _write_folder(folder: Path, count: int, height: int, width: int, distinct: int = 10) -> None:
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    encoded = [cv2.imencode(".png", kitti_like_rgb(height, width, s)[:, :, ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 3])[1]
               for s in range(distinct)]
    for i in range(count):
        (folder / f"{i:06d}.png").write_bytes(encoded[i % distinct].tobytes())


def run_cli_child(args: list[str]) -> dict:
    """Run the real CLI in a fresh process, with a hook that records progress, time and RSS."""
    code = (
        "import json, sys, time; sys.path.insert(0, %r); import bench; print(json.dumps(bench.child(%r)))"
        % (str(Path(__file__).resolve().parent), args)
    )
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"CLI child failed ({done.returncode}): {done.stderr[-2000:]}")
    result = json.loads(done.stdout.strip().splitlines()[-1])
    result["wall_s"] = wall
    return result


def child(args: list[str]) -> dict:
    """In the child: ``depthmt <args>`` through ``depthcli.cli.main``, timing each finished image."""
    from depthcli import batch
    from depthcli.cli import main

    marks: dict = {"times": [], "rss_100": None, "peak_100": None}
    original = batch.run

    def run(the_plan, read, predict, encoders, batch_size, overwrite=False, on_done=None, workers=None):
        def hook(src, status):
            marks["times"].append(time.perf_counter())
            if len(marks["times"]) == 100:
                marks["rss_100"], marks["peak_100"] = rss_mb(), peak_rss_mb()
            if on_done:
                on_done(src, status)
        return original(the_plan, read, predict, encoders, batch_size, overwrite, hook, workers)

    batch.run = run
    try:
        main(args, standalone_mode=False)
    except SystemExit as exc:
        if exc.code:
            raise
    times = marks.pop("times")
    first = min(10, len(times) - 2)
    marks.update(images=len(times), steady_ms_per_image=1000 * (times[-1] - times[first]) / (len(times) - 1 - first),
                 rss_end=rss_mb(), peak_end=peak_rss_mb())
    return marks


def bench_e2e(workdir: Path, images: int, long_images: int, precisions: list[str], repeats: int) -> dict:
    from depthcli.config import PRESETS
    from depthcli.weights import save_checkpoint

    weights = workdir / "small.pt"
    save_checkpoint(weights, PRESETS["small"], random_model(PRESETS["small"]).state_dict())
    folder = workdir / "kitti"
    _write_folder(folder, images, *KITTI)
    out = {}
    parts = e2e_parts(repeats, 4, folder, precisions)  # 4 = the CLI's default --batch-size
    for precision in precisions:
        before = parts(precision)
        res = run_cli_child(["estimate", str(folder), "-o", str(workdir / f"out_{precision}"), "--weights", str(weights),
                             "--precision", precision, "-q"])
        after = parts(precision)
        res["wall_ms_per_image"] = 1000 * res["wall_s"] / res["images"]
        res.update({key: (before[key] + after[key]) / 2 for key in before})
        res["sum_ms"] = res["model_ms"] + res["decode_ms"] + res["encode_ms"]
        res["ratio"] = res["steady_ms_per_image"] / res["sum_ms"]
        out[precision] = res
        print(f"  e2e {precision}: {res['steady_ms_per_image']:.1f} ms/image steady", file=sys.stderr, flush=True)
    if long_images:
        folder = workdir / "long"
        _write_folder(folder, long_images, 188, 621)  # half KITTI, so 1000 images take seconds
        res = run_cli_child(["estimate", str(folder), "-o", str(workdir / "out_long"), "--weights", str(weights), "-q"])
        out["long"] = res
    return out


# ----------------------------------------------------------------------------- report


def print_report(result: dict) -> None:
    peak = result["matmul_gflops"]
    print(f"\n## machine: {result['machine']}")
    print(f"matmul 2048^3, {result['threads']} threads: " + ", ".join(
        f"{p} {peak[p]:.0f} GFLOP/s (from CPU time {peak[p + '_from_cpu_time']:.0f})" for p in result["precisions"]))
    for line in result["skipped"]:
        print(f"- {line}")
    print("\n| config | task | size | precision | ms/image | GFLOP/image | GFLOP/s | fraction of fp32 GEMM "
          "| % of its matmul peak | CPU ms / threads | % of peak, CPU time |")
    print("|---|---|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in result["model"]:
        print(f"| {r['config']} | {r['task']} | {r['size']} | {r['precision']} | {r['ms_per_image']:.1f} | "
              f"{r['gflop_per_image']:.1f} | {r['gflops']:.1f} | {r['fraction_of_fp32_gemm']:.2f} | "
              f"{r['pct_of_matmul_peak']:.0f} % | "
              f"{r['cpu_ms_per_image_per_thread']:.1f} | {r['pct_of_matmul_peak_from_cpu_time']:.0f} % |")
    if result["bf16_vs_fp32_median_rel"]:
        print("\nbf16 vs fp32 depth, median relative difference: "
              + ", ".join(f"{k} {100 * v:.3f} %" for k, v in result["bf16_vs_fp32_median_rel"].items()))
    for task, shares in result.get("profile", {}).items():
        print(f"\nprofile, {task} ({result['profile_config']}, fp32, share of op time): "
              + ", ".join(f"{k} {100 * v:.0f} %" for k, v in shares.items()))
    io_ = result["io"]
    print(f"\ndecode 1242x375 RGB: PNG {io_['decode_png_rgb_ms']:.1f} ms, JPEG {io_['decode_jpeg_rgb_ms']:.1f} ms; "
          "encode 16-bit depth PNG: " + ", ".join(
              f"level {lv} {io_[f'encode_png16_level{lv}_ms']:.1f} ms ({io_[f'encode_png16_level{lv}_kb']:.0f} KB)"
              for lv in (0, 1, 3)))
    e2e = result.get("e2e")
    if e2e:
        print("\n| end to end (small, 1242x375 PNG -> png16 level 1, batch 4) | CLI ms/image | model + decode + encode | ratio | peak RSS |")
        print("|---|---:|---:|---:|---:|")
        for precision in result["precisions"]:
            if precision in e2e:
                r = e2e[precision]
                print(f"| --precision {precision} ({r['images']} images) | {r['steady_ms_per_image']:.1f} "
                      f"(wall incl. start-up {r['wall_ms_per_image']:.1f}) | {r['sum_ms']:.1f} | {r['ratio']:.2f} x | "
                      f"{r['peak_end']:.0f} MB |")
        if "long" in e2e:
            r = e2e["long"]
            print(f"\nlong folder ({r['images']} images 621x188, default precision): RSS after 100 images "
                  f"{r['rss_100']:.0f} MB, at the end {r['rss_end']:.0f} MB; peak RSS after 100 {r['peak_100']:.0f} MB, "
                  f"at the end {r['peak_end']:.0f} MB (growth {r['peak_end'] - r['peak_100']:+.0f} MB); "
                  f"{r['steady_ms_per_image']:.1f} ms/image")
    print(f"\nbenchmark process peak RSS {result['bench_peak_rss_mb']:.0f} MB; took {result['seconds']:.0f} s; "
          f"1-min load average {result['load_average_at_start']:.1f} at start, {result['load_average_at_end']:.1f} "
          f"at end (above {os.cpu_count()} = other processes shared the cores)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    parser.add_argument("--configs", default=None,
                        help="comma-separated PRESETS names, NAME-fill / NAME-snap for those DG designs "
                             "[small-snap,paper; --quick: small-snap, the shipped default's design]")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per figure (median) [5]")
    parser.add_argument("--images", type=int, default=60, help="images in the end-to-end folder [60]; 0 = skip")
    parser.add_argument("--long-images", type=int, default=1000, help="images in the RSS-growth folder [1000]; 0 = skip")
    parser.add_argument("--compile", action="store_true", help="also time torch.compile'd predictors (slow to compile)")
    parser.add_argument("--quick", action="store_true", help="3 repeats, 375x1242 only, small-snap, 30 + 100 images")
    parser.add_argument("--profile", action="store_true", help="also the share of time per kind of op, per task")
    args = parser.parse_args()
    if args.quick:
        args.repeats, args.images, args.long_images = 3, min(args.images, 30), min(args.long_images, 100)
    sizes = [KITTI] if args.quick else SIZES
    if args.configs is None:
        args.configs = "small-snap" if args.quick else "small-snap,paper"

    import platform

    import torch

    from depthcli.inference import cpu_has_native_bf16, use_all_cores

    precisions, skipped = native_precisions()
    for line in skipped:
        print(line, file=sys.stderr, flush=True)

    start = time.perf_counter()
    threads = use_all_cores()
    result: dict = {"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch "
                               f"{torch.__version__}, native bf16: {cpu_has_native_bf16()}",
                    "threads": threads, "load_average_at_start": os.getloadavg()[0],
                    "precisions": precisions, "skipped": skipped}
    print("matmul peak ...", file=sys.stderr, flush=True)
    result["matmul_gflops"] = bench_matmul(args.repeats, precisions)
    print("models ...", file=sys.stderr, flush=True)
    configs = [c.strip() for c in args.configs.split(",") if c.strip()]
    result["model"], result["bf16_vs_fp32_median_rel"] = bench_models(configs, sizes, args.repeats, result["matmul_gflops"],
                                                                      precisions, args.compile)
    if args.profile:
        print("profile ...", file=sys.stderr, flush=True)
        result["profile_config"] = configs[0]
        result["profile"] = profile_tasks(configs[0], *sizes[-1])
    with tempfile.TemporaryDirectory(prefix="depthmt-bench-") as tmp:
        print("decode / encode ...", file=sys.stderr, flush=True)
        result["io"] = bench_io(args.repeats, Path(tmp))
        if args.images:
            print("end to end ...", file=sys.stderr, flush=True)
            result["e2e"] = bench_e2e(Path(tmp), args.images, args.long_images, precisions, max(2, args.repeats // 2))
    result["bench_peak_rss_mb"] = peak_rss_mb()
    result["seconds"] = time.perf_counter() - start
    result["load_average_at_end"] = os.getloadavg()[0]
    print_report(result)
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
