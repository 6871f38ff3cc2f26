"""``depthmt estimate`` and ``depthmt complete``: folders of files in, depth maps out."""

from __future__ import annotations

import os
import time
from pathlib import Path

import click
from rich.text import Text
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from .common import EXIT_OK, EXIT_SOME_FAILED, console, error_line, handle_errors, warnings_as_lines

DEFAULT_OUTPUT = "depthmt-out"
#: 50 MP: far beyond driving cameras (KITTI is 0.47 MP) yet safe for the small model's memory
DEFAULT_MAX_PIXELS = 50_000_000


def _options(fn):
    options = [
        click.argument("inputs", nargs=-1, required=True, metavar="INPUT..."),
        click.option("-o", "--output", type=click.Path(path_type=Path), default=DEFAULT_OUTPUT, show_default=True,
                     help="Output folder; each input folder's structure is mirrored inside it."),
        click.option("--format", "formats", type=click.Choice(["png16", "npy", "color"]), multiple=True,
                     help="Output format, repeatable: png16 (KITTI 16-bit PNG, default), npy (float32 metres), "
                          "color (visualisation PNG)."),
        click.option("-r", "--recursive", is_flag=True, help="Descend into sub-folders (and let ** globs recurse)."),
        click.option("--weights", default=None, metavar="NAME|PATH", help="Manifest name or checkpoint path [default: the manifest's default]."),
        click.option("--device", default="auto", show_default=True, metavar="auto|cpu|cuda|mps", help="Where the model runs."),
        click.option("--precision", type=click.Choice(["auto", "fp32", "bf16", "fp16"]), default="auto", show_default=True,
                     help="Compute precision; auto = bf16 where the hardware has it natively."),
        click.option("-b", "--batch-size", type=click.IntRange(min=1), default=4, show_default=True,
                     help="Images of equal size run through the model together."),
        click.option("--compile", "compile_model", is_flag=True,
                     help="torch.compile the networks (slow first batch; falls back with a warning if it fails)."),
        click.option("--shard", default=None, metavar="K/N",
                     help="Process only shard K of N (1-based) of the sorted inputs, for N parallel jobs."),
        click.option("--overwrite", is_flag=True, help="Replace existing outputs (default: skip them, so reruns resume)."),
        click.option("--png-compression", type=click.IntRange(0, 9), default=1, show_default=True,
                     help="zlib level of written PNGs (0 = fastest, 9 = smallest)."),
        click.option("--max-pixels", type=click.IntRange(min=1), default=DEFAULT_MAX_PIXELS, show_default=True,
                     help="Refuse (as failed, with a message) images larger than this many pixels."),
        click.option("-q", "--quiet", is_flag=True, help="No progress bar or summary; errors are still printed."),
    ]
    for option in reversed(options):
        fn = option(fn)
    return fn


def _run(task: str, inputs, output: Path, formats, recursive, weights, device, precision, batch_size,
         overwrite, png_compression, max_pixels, quiet, compile_model=False, shard=None, keep_input=True,
         fx=None, intrinsics=None) -> int:
    # Decode / encode threads share the cores with torch's OpenMP threads; spinning OpenMP
    # workers would starve them (measured: small bf16 end to end 1.6x slower on 2 busy cores).
    # Read by libgomp when torch is first imported (below); an explicit setting wins.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    from .. import batch, io
    from ..api import as_rgb, as_sparse
    from ..inference import all_cores

    formats = list(dict.fromkeys(formats or ("png16",)))
    extensions = io.RGB_EXTENSIONS if task == "estimate" else io.DEPTH_EXTENSIONS
    the_plan = batch.plan(inputs, extensions, output, formats, recursive)
    if not the_plan.jobs:
        raise batch.UsageError(
            f"no input files found in {' '.join(inputs)} (looked for {', '.join(extensions)}"
            f"{'' if recursive else '; use -r to search sub-folders'})"
        )
    if shard:
        the_plan.jobs = batch.shard(the_plan.jobs, *batch.parse_shard(shard))
    batch.check_output_dir(output)

    pending = [j for j in the_plan.jobs if overwrite or not all(p.exists() for p in the_plan.outputs[j.src].values())]
    predictor = None
    if pending:  # load (and verify) the weights only when there is work to do
        from ..inference import load_model

        predictor = load_model(weights, device=device, precision=precision, compile=compile_model)
        if task == "complete" and not predictor.can_complete:
            raise batch.UsageError("these weights are a single-network model; they cannot complete depth")

    if task == "estimate":
        from ..intrinsics import check_canonical_size

        focal_of = _focal_lengths(fx, intrinsics)
        focals: dict[Path, float | None] = {}

        def read(path):
            focals[path] = focal_of(path)  # a missing / bad intrinsics file fails this image only
            rgb = as_rgb(path, max_pixels=max_pixels)
            check_canonical_size(rgb.shape, focals[path], max_pixels, path)  # the size the network sees
            return rgb
        predict = (lambda arrays, sources: predictor.estimate(arrays, batch_size, [focals[s] for s in sources])
                   ) if predictor else None
    else:
        def read(path):
            return as_sparse(path, max_pixels=max_pixels)
        predict = (lambda arrays, sources: predictor.complete(arrays, batch_size, keep_input)) if predictor else None

    max_depth_m = predictor.config.max_depth_m if predictor else 80.0
    encoders = batch.make_encoders(formats, max_depth_m, png_compression)

    start = time.perf_counter()
    progress = Progress(
        TextColumn(f"[bold]{task}[/]"), BarColumn(), MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"), TimeRemainingColumn(), console=console, disable=quiet,
        transient=False,
    )
    # format warnings (e.g. an 8-bit depth map stored as 16-bit) go to the console, one line each;
    # torch may use every core while this command runs (both restored when it returns)
    show = lambda message: console.print(Text.assemble(("warning: ", "yellow"), message))  # noqa: E731
    with progress, warnings_as_lines(show, io.DepthFormatWarning), all_cores():
        bar = progress.add_task(task, total=len(the_plan.jobs), rate="")
        processed = [0]

        def on_done(src: Path, status: str) -> None:
            if status != "skipped":
                processed[0] += 1
            elapsed = time.perf_counter() - start
            rate = f"{processed[0] / elapsed:.1f} img/s" if processed[0] and elapsed > 0 else ""
            progress.update(bar, advance=1, rate=rate)

        report = batch.run(the_plan, read, predict, encoders, batch_size, overwrite, on_done)

    for src, message in report.failed:
        error_line(message if str(src) in message else f"{src}: {message}")
    if not quiet:
        elapsed = time.perf_counter() - start
        parts = [f"{len(report.written)} written", f"{len(report.skipped)} skipped (outputs exist; --overwrite to redo)"
                 if report.skipped else "0 skipped", f"{len(report.failed)} failed"]
        if report.ignored:
            parts.append(f"{report.ignored} non-image files passed over")
        console.print(f"{task}: " + ", ".join(parts) + f" in {elapsed:.1f} s -> {output}", markup=False)
    return EXIT_SOME_FAILED if report.failed else EXIT_OK


def _focal_lengths(fx: float | None, intrinsics: Path | None):
    """``path -> fx or None`` from ``--fx`` or ``--intrinsics FILE|DIR`` (DIR: ``<image stem>.txt``)."""
    from ..intrinsics import canonical_scale, read_focal_length

    if fx is not None and intrinsics is not None:
        raise click.UsageError("give --fx or --intrinsics, not both")
    if fx is not None:
        canonical_scale(fx)  # refuse a bad value before any work
        return lambda path: fx
    if intrinsics is None:
        return lambda path: None
    if intrinsics.is_dir():
        return lambda path: read_focal_length(intrinsics / f"{Path(path).stem}.txt")
    focal = read_focal_length(intrinsics)
    return lambda path: focal


@click.command("estimate")
@_options
@click.option("--fx", type=float, default=None, metavar="PX",
              help="The camera's focal length in pixels [default: KITTI's 721.5]. Images are resized to KITTI's "
                   "focal length before the model, depth maps back; without it another camera's depth is off by "
                   "about 721.5 / fx.")
@click.option("--intrinsics", type=click.Path(path_type=Path, exists=True), default=None,
              help="Focal length from a file (3x3 K as 9 numbers, or a KITTI calib file with P_rect_02 / P2) or a "
                   "folder holding one such <image stem>.txt per image (like val_selection's intrinsics/).")
@handle_errors
def estimate_cmd(**kwargs) -> None:
    """Estimate metric depth from RGB images (PNG, JPEG, BMP, TIFF).

    INPUT is a file, a folder or a glob. Writes KITTI 16-bit depth PNGs (metres * 256) by
    default, under --output, mirroring each input folder's structure.
    """
    raise SystemExit(_run("estimate", **kwargs))


@click.command("complete")
@_options
@click.option("--keep-input/--no-keep-input", default=True, show_default=True,
              help="Keep the measured depth at the input's returns in the output (--no-keep-input: DG's answer there too).")
@handle_errors
def complete_cmd(**kwargs) -> None:
    """Complete sparse LiDAR depth (KITTI 16-bit PNGs, value / 256 = metres, 0 = none).

    INPUT is a file, a folder or a glob of velodyne_raw-style PNGs; no RGB is needed.
    """
    raise SystemExit(_run("complete", **kwargs))
