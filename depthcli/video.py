"""Videos through the model: frames decoded in batches, one set of outputs per frame, resumable.

A video ``<rel>/clip.mp4`` gives ``<out>/<rel>/clip/<frame>.png`` (and the other formats' files,
named as for images), ``<frame>`` being the frame's index in the video, from 0, zero-padded
to :data:`FRAME_DIGITS` digits. With ``stride`` N only frames 0, N, 2N, ... are predicted
(they keep their index in the video). With ``color``, ``<out>/<rel>/clip_color.mp4`` is made
from the selected frames' ``_color.png`` once they all exist, at ``fps / stride``.

Resuming: a frame whose outputs all exist is passed (grabbed, not converted) without running
the model, unless ``overwrite``; so an interrupted run restarts at the first missing frame.

Kept free of click and rich, like :mod:`depthcli.batch`; decoding and encoding run in worker
threads, at most a few batches of frames are in memory at a time.
"""

from __future__ import annotations

import os
import threading
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from itertools import islice
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from . import io
from .atomic import atomic_write, remove_stale_temps
from .batch import Encoder, Job, output_paths, video_outputs
from .errors import DepthmtError, InputError
from .intrinsics import check_canonical_size
from .videoio import VideoReader, write_video

#: digits of the frame numbers in output names (more when a video has a million frames or more)
FRAME_DIGITS = 6


@dataclass
class VideoReport:
    """One video's outcome: frames written / skipped (outputs existed), and why it failed, if it did."""

    written: int = 0
    skipped: int = 0
    error: str | None = None


def frame_name(index: int) -> str:
    """``12 -> "000012"``: a frame's index, zero-padded to :data:`FRAME_DIGITS` digits."""
    return f"{index:0{FRAME_DIGITS}d}"


def frame_outputs(job: Job, out_dir: Path, formats: Sequence[str], index: int) -> dict[str, Path]:
    """The output file of each format for frame ``index`` of the video ``job``."""
    folder, _ = video_outputs(job.rel, out_dir, formats)
    return output_paths(folder.relative_to(out_dir) / frame_name(index), out_dir, formats)


def selected_frames(frame_count: int | None, stride: int) -> int | None:
    """How many frames ``stride`` selects out of ``frame_count`` (None when the count is unknown)."""
    return None if frame_count is None else -(-frame_count // stride)


def probe(job: Job, out_dir: Path, formats: Sequence[str], stride: int, overwrite: bool) -> tuple[int | None, bool]:
    """``(frames to process or None if unknown, whether any work is left)`` without decoding frames.

    An unreadable video counts as work left: running it reports the problem.
    """
    try:
        with VideoReader(job.src) as reader:
            count = reader.frame_count
    except InputError:
        return None, True
    total = selected_frames(count, stride)
    if overwrite or total is None:
        return total, True
    _, movie = video_outputs(job.rel, out_dir, formats)
    done = all(p.exists() for i in range(0, count, stride) for p in frame_outputs(job, out_dir, formats, i).values())
    return total, not (done and (movie is None or movie.exists()))


def run_video(job: Job, out_dir: Path, formats: Sequence[str], predict: Callable[[list[np.ndarray]], list[np.ndarray]],
              encoders: dict[str, Encoder], batch_size: int, stride: int = 1, overwrite: bool = False,
              max_pixels: int | None = None, on_frame: Callable[[str], None] | None = None,
              workers: int | None = None, fx: float | None = None) -> VideoReport:
    """Predict the selected frames of one video and write their outputs (see the module docstring).

    Args:
        predict: list of ``H x W x 3 uint8`` RGB frames -> list of ``H x W`` metre maps.
        on_frame: called once per selected frame with ``written`` or ``skipped``.
        fx: the camera's focal length when ``predict`` resizes frames to KITTI's (estimate
            ``--fx``): ``max_pixels`` then applies to the resized size, as for images.

    Returns:
        The counts, and in ``error`` one line (naming the file) when the video cannot be used:
        unreadable, too large, truncated, or the model or a write failed. Frames written
        before a failure are complete files and stay.
    """
    report = VideoReport()
    on_frame = on_frame or (lambda status: None)
    folder, movie = video_outputs(job.rel, out_dir, formats)
    try:
        with VideoReader(job.src) as reader:
            if max_pixels is not None and reader.width * reader.height > max_pixels:
                raise InputError(f"{job.src}: {reader.width} x {reader.height} frames are more than the "
                                 f"{max_pixels / 1e6:.1f} MP limit; downscale the video or raise --max-pixels")
            check_canonical_size((reader.height, reader.width), fx, max_pixels, job.src)
            folder.mkdir(parents=True, exist_ok=True)
            remove_stale_temps(folder)
            remove_stale_temps(folder.parent)
            _frames(job, reader, out_dir, formats, predict, encoders, batch_size, stride, overwrite, report,
                    on_frame, workers or max(2, min(4, os.cpu_count() or 2)))
            if reader.decoded_to == 0:
                raise InputError(f"{job.src}: no frame could be decoded (corrupt, or a codec this OpenCV lacks); "
                                 "re-copy or re-encode it, e.g. to H.264 .mp4")
            if reader.truncated():
                raise InputError(f"{job.src}: decoding stopped at frame {reader.decoded_to} of the "
                                 f"{reader.frame_count} its header announces (truncated or corrupt); the frames "
                                 "before are written, re-copy the file and rerun for the rest")
            fps = reader.fps / stride
            last = reader.decoded_to
        if movie is not None:
            _assemble(job, out_dir, formats, movie, range(0, last, stride), fps, overwrite)
    except DepthmtError as exc:
        report.error = str(exc)
    except MemoryError:
        report.error = f"{job.src}: not enough memory for these frames; lower --batch-size"
    except OSError as exc:
        report.error = f"{job.src}: cannot write output ({exc.strerror or exc})"
    return report


def _frames(job: Job, reader: VideoReader, out_dir: Path, formats: Sequence[str], predict, encoders, batch_size: int,
            stride: int, overwrite: bool, report: VideoReport, on_frame, workers: int) -> None:
    """The body of :func:`run_video`: decode a batch ahead (one thread), predict, encode (``workers`` threads)."""
    lock = threading.Lock()

    def count(status: str) -> None:
        with lock:
            if status == "written":
                report.written += 1
            else:
                report.skipped += 1
        on_frame(status)

    def wanted(index: int) -> bool:
        if index % stride:
            return False
        if not overwrite and all(p.exists() for p in frame_outputs(job, out_dir, formats, index).values()):
            count("skipped")
            return False
        return True

    frames = ((i, rgb) for i, rgb in reader.frames(wanted) if rgb is not None)

    def write(index: int, depth_m: np.ndarray, rgb: np.ndarray) -> None:
        wrote_any = False
        for fmt, out in frame_outputs(job, out_dir, formats, index).items():
            if overwrite or not out.exists():
                wrote_any |= atomic_write(out, encoders[fmt](depth_m, rgb, job.src), overwrite)
        count("written" if wrote_any else "skipped")

    with ThreadPoolExecutor(1, thread_name_prefix="depthmt-video") as decoder, \
            ThreadPoolExecutor(workers, thread_name_prefix="depthmt-io") as pool, io.opencv_for_workers():
        writes: deque[Future] = deque()
        ahead = decoder.submit(lambda: list(islice(frames, batch_size)))
        while True:
            batch = ahead.result()
            if not batch:
                break
            ahead = decoder.submit(lambda: list(islice(frames, batch_size)))  # overlaps the model
            try:
                depths = predict([rgb for _, rgb in batch])
            except (RuntimeError, MemoryError) as exc:  # e.g. out of memory on huge frames
                ahead.result()  # the decoder thread must be idle before the video is closed
                raise DepthmtError(f"{job.src}: the model failed on frame {batch[0][0]} "
                                   f"({str(exc).splitlines()[0][:160]})") from None
            for (index, rgb), depth_m in zip(batch, depths):
                writes.append(pool.submit(write, index, depth_m, rgb))
            while writes and (writes[0].done() or len(writes) > 2 * batch_size):  # bounded memory
                writes.popleft().result()
        for future in writes:
            future.result()


def _assemble(job: Job, out_dir: Path, formats: Sequence[str], movie: Path, indices: range, fps: float,
              overwrite: bool) -> None:
    """Write ``<stem>_color.mp4`` from the selected frames' ``_color.png`` files (all must exist)."""
    if movie.exists() and not overwrite:
        return
    pictures = [frame_outputs(job, out_dir, formats, i)["color"] for i in indices]
    missing = next((p for p in pictures if not p.exists()), None)
    if missing is not None:
        raise InputError(f"{job.src}: {missing} is missing, so {movie.name} was not made; rerun to write it")
    write_video(movie, (io.read_rgb(p) for p in pictures), fps, overwrite)
