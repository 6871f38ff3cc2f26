"""``depthmt estimate`` and ``depthmt complete``: folders of files in, depth maps out."""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import click
from rich.text import Text
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from ..errors import InputError
from ..sensors import CAMERA_HEIGHT_M
from .common import EXIT_OK, EXIT_SOME_FAILED, console, error_line, handle_errors, warnings_as_lines

DEFAULT_OUTPUT = "depthmt-out"
#: 50 MP: far beyond driving cameras (KITTI is 0.47 MP) yet safe for the small model's memory
DEFAULT_MAX_PIXELS = 50_000_000


def _options(fn):
    options = [
        click.argument("inputs", nargs=-1, required=True, metavar="INPUT..."),
        click.option("-o", "--output", type=click.Path(path_type=Path), default=DEFAULT_OUTPUT, show_default=True,
                     help="Output folder; each input folder's structure is mirrored inside it."),
        click.option("--format", "formats", type=click.Choice(["png16", "npy", "color", "ply"]), multiple=True,
                     help="Output format, repeatable: png16 (KITTI 16-bit PNG, default), npy (float32 metres), "
                          "color (visualisation PNG), ply (point cloud in the camera frame: x right, y down, "
                          "z forward, metres; camera from --fx / --intrinsics, else KITTI's; principal point from "
                          "--intrinsics, else the image centre)."),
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
         bracket=None, fx=None, intrinsics=None, stride=1, camera_height=CAMERA_HEIGHT_M, road_ceiling=True) -> int:
    # Decode / encode threads share the cores with torch's OpenMP threads; spinning OpenMP
    # workers would starve them (measured: small bf16 end to end 1.6x slower on 2 busy cores).
    # Read by libgomp when torch is first imported (below); an explicit setting wins.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    # FFmpeg prints its own lines about broken videos; we report each one once, by name.
    # Read when OpenCV opens its first video; an explicit setting wins.
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    from .. import batch, io, video
    from ..inference import all_cores, reuse_freed_memory
    from ..road import check_camera_height

    formats = list(dict.fromkeys(formats or ("png16",)))
    reuse_freed_memory()  # this command owns the process: no page faults for each call's feature maps
    camera_of = _cameras(fx, intrinsics, resizes=task == "estimate")  # options first: a bad --fx before any work
    check_camera_height(camera_height)
    the_plan = _plan(task, inputs, output, formats, recursive, shard)
    probes = {job.src: video.probe(job, output, formats, stride, overwrite) for job in the_plan.videos}
    pending = [j for j in the_plan.jobs if overwrite or not all(p.exists() for p in the_plan.outputs[j.src].values())]
    predictor = None

    def model():
        nonlocal predictor
        if predictor is None:
            from ..inference import load_model

            predictor = load_model(weights, device=device, precision=precision, compile=compile_model)
            if task == "complete" and not predictor.can_complete:
                raise batch.UsageError("these weights are a single-network model; they cannot complete depth")
        return predictor

    # load (and verify) the weights up front only when there is work; a video holding more frames
    # than its header announces may still need them later (model() loads them then)
    if pending or any(left for _, left in probes.values()):
        model()

    read, predict, predict_frames = _predictors(task, model, camera_of, batch_size, (keep_input, bracket), max_pixels,
                                                "ply" in formats, (camera_height, road_ceiling))
    max_depth_m = predictor.config.max_depth_m if predictor else 80.0
    ply = batch.ply_encoder(lambda src: camera_of(src) or _kitti_camera(), colour=task == "estimate")
    encoders = batch.make_encoders(formats, max_depth_m, png_compression, ply)

    start = time.perf_counter()
    unit = "frames/s" if the_plan.videos else "img/s"
    progress = Progress(
        TextColumn(f"[bold]{task}[/]"), BarColumn(), MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"), TimeRemainingColumn(), console=console, disable=quiet,
        transient=False,
    )
    frame_totals = [total for total, _ in probes.values()]
    total = None if None in frame_totals else len(the_plan.jobs) + sum(frame_totals)
    # format warnings (e.g. an 8-bit depth map stored as 16-bit) go to the console, one line each;
    # torch may use every core while this command runs (both restored when it returns)
    show = lambda message: console.print(Text.assemble(("warning: ", "yellow"), message))  # noqa: E731
    with progress, warnings_as_lines(show, io.DepthFormatWarning), all_cores():
        bar = progress.add_task(task, total=total, rate="")
        processed = [0]

        def on_done(src, status: str) -> None:
            if status != "skipped":
                processed[0] += 1
            elapsed = time.perf_counter() - start
            rate = f"{processed[0] / elapsed:.1f} {unit}" if processed[0] and elapsed > 0 else ""
            progress.update(bar, advance=1, rate=rate)

        report = batch.run(the_plan, read, predict, encoders, batch_size, overwrite, on_done)
        videos = [(job.src, _run_video(video, job, output, formats, predict_frames, camera_of, encoders, batch_size,
                                       stride, overwrite, max_pixels, on_done)) for job in the_plan.videos]
        progress.update(bar, total=progress.tasks[0].completed)

    return _summary(task, report, videos, output, quiet, time.perf_counter() - start)


def _plan(task: str, inputs, output: Path, formats, recursive: bool, shard: str | None):
    """Inputs -> :class:`depthcli.batch.Plan` (videos only for estimate), sharded, output folder checked."""
    from .. import batch, io, videoio

    extensions = io.RGB_EXTENSIONS if task == "estimate" else io.DEPTH_EXTENSIONS
    video_extensions = videoio.VIDEO_EXTENSIONS if task == "estimate" else ()
    the_plan = batch.plan(inputs, extensions, output, formats, recursive, video_extensions)
    if not the_plan.jobs and not the_plan.videos:
        raise batch.UsageError(
            f"no input files found in {' '.join(inputs)} (looked for {', '.join(extensions + video_extensions)}"
            f"{'' if recursive else '; use -r to search sub-folders'})"
        )
    if shard:
        mine = {job.src for job in batch.shard(the_plan.jobs + the_plan.videos, *batch.parse_shard(shard))}
        the_plan.jobs = [job for job in the_plan.jobs if job.src in mine]
        the_plan.videos = [job for job in the_plan.videos if job.src in mine]
    batch.check_output_dir(output)
    return the_plan


def _predictors(task: str, model, camera_of, batch_size: int, completion: tuple[bool, bool], max_pixels: int, ply: bool,
                mounting: tuple[float, bool] = (CAMERA_HEIGHT_M, True)):
    """``(read, predict, predict_frames)`` for :func:`depthcli.batch.run` and :func:`depthcli.video.run_video`.

    ``model()`` returns the :class:`~depthcli.inference.DepthPredictor`, loading it on first use.
    ``completion``: complete's ``(keep_input, bracket)``; ``mounting``: estimate's ``(camera_height, road_ceiling)``.

    ``read`` looks up each input's camera first, so a missing or bad intrinsics file fails
    that input alone.
    """
    from ..inputs import as_rgb, as_sparse

    if task == "estimate":
        from ..intrinsics import check_canonical_size

        def read(path):
            camera = camera_of(path)  # a missing / bad intrinsics file fails this image only
            rgb = as_rgb(path, max_pixels=max_pixels)
            check_canonical_size(rgb.shape, camera.fx if camera else None, max_pixels, path)  # the size the network sees
            return rgb

        def focal(path):
            camera = camera_of(path)
            return camera.fx if camera is not None else None

        def row(path):  # the principal point's row: the file's, else (None) the image centre
            camera = camera_of(path)
            return camera.cy if camera is not None else None

        def predict(arrays, sources):
            return model().estimate(arrays, batch_size, [focal(s) for s in sources], [row(s) for s in sources],
                                    *mounting)

        def predict_frames(src):
            return lambda frames: model().estimate(frames, batch_size, focal(src), row(src), *mounting)
        return read, predict, predict_frames

    def read(path):
        if ply:
            camera_of(path)
        return as_sparse(path, max_pixels=max_pixels)

    def predict(arrays, sources):
        return model().complete(arrays, batch_size, *completion)
    return read, predict, None


def _run_video(video, job, output, formats, predict_frames, camera_of, encoders, batch_size, stride, overwrite,
               max_pixels, on_done):
    """One video through :func:`depthcli.video.run_video`; its intrinsics file is looked up first."""
    try:
        camera = camera_of(job.src)
    except InputError as exc:
        return video.VideoReport(error=str(exc))
    resized_fx = camera.fx if camera is not None and predict_frames is not None else None
    return video.run_video(job, output, formats, predict_frames(job.src), encoders, batch_size, stride, overwrite, max_pixels,
                           on_frame=lambda status: on_done(job.src, status), fx=resized_fx)


def _summary(task: str, report, videos, output: Path, quiet: bool, elapsed: float) -> int:
    """Print the failures (one line each) and the summary; the exit code."""
    failed = list(report.failed) + [(src, r.error) for src, r in videos if r.error]
    for src, message in failed:
        error_line(message if str(src) in message else f"{src}: {message}")
    if not quiet:
        frames_written = sum(r.written for _, r in videos)
        written, skipped = len(report.written) + frames_written, len(report.skipped) + sum(r.skipped for _, r in videos)
        parts = [f"{written} written" + (f" ({frames_written} video frames)" if videos else ""),
                 f"{skipped} skipped (outputs exist; --overwrite to redo)" if skipped else "0 skipped",
                 f"{len(failed)} failed"]
        if report.ignored:
            parts.append(f"{report.ignored} non-image files passed over")
        console.print(f"{task}: " + ", ".join(parts) + f" in {elapsed:.1f} s -> {output}", markup=False)
    return EXIT_SOME_FAILED if failed else EXIT_OK


def _kitti_camera():
    from ..pointcloud import Camera
    from ..sensors import KITTI_FX, KITTI_FY

    return Camera(KITTI_FX, KITTI_FY)


def _cameras(fx: float | None, intrinsics: Path | None, resizes: bool = True):
    """``path -> Camera or None`` from ``--fx`` or ``--intrinsics FILE|DIR`` (DIR: ``<input stem>.txt``).

    None when neither is given. Each file is read once; a bad one raises :class:`InputError`
    for the inputs that need it (a single FILE: before any work). ``resizes``: the focal
    length resizes images (estimate), so it must map to a usable size, not only be positive.
    """
    from ..intrinsics import canonical_scale, read_camera
    from ..pointcloud import Camera

    if fx is not None and intrinsics is not None:
        raise click.UsageError("give --fx or --intrinsics, not both")
    if fx is not None:
        if resizes:
            canonical_scale(fx)  # refuse a bad value before any work
        elif not (math.isfinite(fx) and fx > 0):
            raise InputError(f"--fx {fx:g}: not a positive number of pixels; give the camera's focal length")
        camera = Camera(fx)
        return lambda path: camera
    if intrinsics is None:
        return lambda path: None
    if not intrinsics.is_dir():
        camera = read_camera(intrinsics)
        return lambda path: camera
    cache: dict[Path, Camera] = {}

    def camera_of(path):
        path = Path(path)
        if path not in cache:
            cache[path] = read_camera(intrinsics / f"{path.stem}.txt")
        return cache[path]
    return camera_of


@click.command("estimate")
@_options
@click.option("--fx", type=float, default=None, metavar="PX",
              help="The camera's focal length in pixels [default: KITTI's 721.5]. Images are resized to KITTI's "
                   "focal length before the model, depth maps back; without it another camera's depth is off by "
                   "about 721.5 / fx.")
@click.option("--intrinsics", type=click.Path(path_type=Path, exists=True), default=None,
              help="Focal length (and, for ply, the principal point) from a file (3x3 K as 9 numbers, or a KITTI "
                   "calib file with P_rect_02 / P2) or a folder holding one such <input stem>.txt per image or video "
                   "(like val_selection's intrinsics/).")
@click.option("--camera-height", type=float, default=CAMERA_HEIGHT_M, show_default=True, metavar="M",
              help="The camera's height above the road in metres: the model learned KITTI's, and its depths are "
                   "scaled by M / 1.65; below the horizon (from --fx / --intrinsics, else KITTI's camera for "
                   "KITTI-sized images) they are capped just beyond a flat road's.")
@click.option("--road-ceiling/--no-road-ceiling", default=True, show_default=True,
              help="Cap the depth below the horizon at 1.1 x a flat road's (--no-road-ceiling: the networks' answer).")
@click.option("--stride", type=click.IntRange(min=1), default=1, show_default=True, metavar="N",
              help="Videos: predict every N-th frame (0, N, 2N, ...; outputs keep the frame's number).")
@handle_errors
def estimate_cmd(**kwargs) -> None:
    """Estimate metric depth from RGB images (PNG, JPEG, BMP, TIFF) and videos (.mp4, .avi, .mov, .mkv, ...).

    INPUT is a file, a folder or a glob. Writes KITTI 16-bit depth PNGs (metres * 256) by
    default, under --output, mirroring each input folder's structure. A video clip.mp4 gives
    clip/000000.png, clip/000001.png, ... (frame numbers from 0) and, with --format color,
    clip_color.mp4; a rerun resumes at the first missing frame.
    """
    raise SystemExit(_run("estimate", **kwargs))


@click.command("complete")
@_options
@click.option("--fx", type=float, default=None, metavar="PX",
              help="For --format ply: the camera's focal length in pixels [default: KITTI's 721.5].")
@click.option("--intrinsics", type=click.Path(path_type=Path, exists=True), default=None,
              help="For --format ply: the camera from a file (3x3 K as 9 numbers, or a KITTI calib file with "
                   "P_rect_02 / P2) or a folder holding one such <input stem>.txt per input.")
@click.option("--keep-input/--no-keep-input", default=True, show_default=True,
              help="Keep the measured depth at the input's returns in the output (--no-keep-input: DG's answer there too).")
@click.option("--bracket/--no-bracket", default=None,
              help="Classical fills instead of DG's answer where they are surer: between two returns of a row "
                   "<= 32 px apart that agree within 10 %, their linear fill; on a random subset of a scan also the mean "
                   "of agreeing returns of the row within 4 px; on denser depth DG's learned per-pixel choice among that "
                   "and six classical fills (the default weights; others: the median of that, a line fill and the "
                   "nearest return). Better on a random subset of denser depth, worse on "
                   "raw scans (docs/evaluation.md). On a raw scan, unless --no-bracket: DG's answer held between "
                   "the scan lines above and below, their column's line fill where they agree. "
                   "[default: on for each input whose returns do not lie as a scan's rings do]")
@handle_errors
def complete_cmd(**kwargs) -> None:
    """Complete sparse LiDAR depth (KITTI 16-bit PNGs, value / 256 = metres, 0 = none).

    INPUT is a file, a folder or a glob of velodyne_raw-style PNGs; no RGB is needed.
    """
    raise SystemExit(_run("complete", **kwargs))
