"""Both tasks on a CUDA GPU, per precision, against the paper's GTX 1080 Ti figures and the GPU's GEMM rate.

    python benchmarks/cuda_timings.py                         # the default weights, 352 x 1216
    python benchmarks/cuda_timings.py --weights small-snap --size 375x1242 --repeats 100 --json cuda.json

The networks alone, as the predictor prepares them (BatchNorm folded, channels_last), on inputs
already on the device: ``estimate`` is SG + DG (the paper: 33.4 ms), ``complete`` DG alone (18.1 ms).
Times are medians of ``--repeats`` calls measured with CUDA events after 10 warm-up calls, batch 1;
FLOPs from ``FlopCounterMode`` over one call; the GEMM rate is a 4096^3 ``torch.mm`` in the same
precision. bf16 is timed where the GPU has it (``torch.cuda.is_bf16_supported()``). Without a CUDA
device it says so in one line and exits 2.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

#: the paper's inference times on a GTX 1080 Ti (section 4), milliseconds
PAPER_MS = {"estimate": 33.4, "complete": 18.1}
GEMM_N = 4096


def cuda_ms(fn, repeats: int) -> float:
    """Median milliseconds of ``fn()`` by CUDA events, after 10 warm-up calls."""
    import torch

    for _ in range(10):
        fn()
    times = []
    for _ in range(repeats):
        start, stop = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
        start.record()
        fn()
        stop.record()
        torch.cuda.synchronize()
        times.append(start.elapsed_time(stop))
    return statistics.median(times)


def measure(weights: str | None, height: int, width: int, repeats: int) -> dict:
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from depthcli.inference import load_model
    from depthcli.transforms import pad_to_stride

    precisions = ["fp32"] + (["bf16"] if torch.cuda.is_bf16_supported() else []) + ["fp16"]
    dtypes = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}
    result = {"device": torch.cuda.get_device_name(), "torch": torch.__version__, "size": [height, width],
              "repeats": repeats, "rows": []}
    for precision in precisions:
        a = torch.randn(GEMM_N, GEMM_N, device="cuda", dtype=dtypes[precision])
        gemm = 2 * GEMM_N**3 / (cuda_ms(lambda: torch.mm(a, a), repeats) / 1000)
        predictor = load_model(weights, device="cuda", precision=precision)
        for task, channels in (("estimate", 3), ("complete", 1)):
            x, _ = pad_to_stride(torch.rand(1, channels, height, width), predictor.config.stride, "zeros")
            if task == "complete":  # a scan-like input: 5 % of the pixels with a return
                x = x * 80.0 * (torch.rand_like(x) < 0.05)
            x = x.to("cuda", predictor.dtype)
            x = x.contiguous(memory_format=torch.channels_last)
            run = getattr(predictor.model, task)
            counter = FlopCounterMode(display=False)
            with torch.inference_mode():
                with counter:
                    run(x)
                ms = cuda_ms(lambda: run(x), repeats)
            flops = counter.get_total_flops()
            result["rows"].append({"task": task, "precision": precision, "ms": ms, "gflop": flops / 1e9,
                                   "tflops": flops / ms / 1e9, "gemm_tflops": gemm / 1e12,
                                   "fraction_of_gemm": flops / (ms / 1000) / gemm,
                                   "x_faster_than_paper": PAPER_MS[task] / ms})
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--weights", default=None, help="manifest name or checkpoint [the default]")
    parser.add_argument("--size", default="352x1216", help="HEIGHTxWIDTH of the input [352x1216, the paper's]")
    parser.add_argument("--repeats", type=int, default=50, help="timed calls per figure (median) [50]")
    parser.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    args = parser.parse_args()
    try:
        height, width = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        height = width = 0
    if height <= 0 or width <= 0 or args.repeats <= 0:
        parser.error(f"--size {args.size!r} / --repeats {args.repeats}: expected HEIGHTxWIDTH of positive integers "
                     "and a positive count")
    import torch

    if not torch.cuda.is_available():
        print(f"no CUDA device here (torch {torch.__version__}): nothing timed; run this on a machine with a GPU",
              file=sys.stderr)
        sys.exit(2)
    result = measure(args.weights, height, width, args.repeats)
    print(f"{result['device']}, torch {result['torch']}, {height} x {width}, batch 1, median of {args.repeats} calls")
    print("| task | precision | ms | GFLOP | TFLOP/s | GEMM TFLOP/s | fraction of GEMM | x the paper's 1080 Ti |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for r in result["rows"]:
        print(f"| {r['task']} | {r['precision']} | {r['ms']:.2f} | {r['gflop']:.1f} | {r['tflops']:.1f} | "
              f"{r['gemm_tflops']:.1f} | {r['fraction_of_gemm']:.2f} | {r['x_faster_than_paper']:.1f} |")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
