"""Folder processing for the CLI: find inputs, plan outputs, run them through the model.

Kept free of click and rich so it can be tested and reused; the CLI passes callbacks for
progress. Reading (decode) and writing (encode) run in worker threads and overlap the model.

Guarantees:

* every output is written atomically (see :func:`depthcli.atomic.atomic_write`), never over an
  existing file unless ``overwrite`` is set;
* a bad input is reported by name and the rest of the batch goes on;
* two inputs that would map to the same output file are detected before any work starts.
"""

from __future__ import annotations

import glob
import os
import threading
from collections import OrderedDict, deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np

from . import io, plyio
from .atomic import atomic_write, remove_stale_temps
from .errors import DepthmtError, InputError
from .pointcloud import Camera, depth_to_points, point_colors

FORMATS = ("png16", "npy", "color", "ply")
_GLOB_CHARS = set("*?[")


class UsageError(DepthmtError):
    """The command line cannot be acted on (missing input, unusable output folder, collisions)."""


@dataclass(frozen=True)
class Job:
    """One input file and where its outputs go (``rel``: path relative to the output folder)."""

    src: Path
    rel: Path


@dataclass
class Plan:
    jobs: list[Job]  # images (or depth maps)
    outputs: dict[Path, dict[str, Path]]  # src -> {format: output path}
    ignored: int  # non-image files passed over in folders
    videos: list[Job] = field(default_factory=list)  # outputs: see video_outputs


@dataclass
class Report:
    written: list[Path] = field(default_factory=list)
    skipped: list[Path] = field(default_factory=list)
    failed: list[tuple[Path, str]] = field(default_factory=list)
    ignored: int = 0


# ----------------------------------------------------------------------------- discovery


def _real(path: Path) -> Path:
    """Canonical path; unlike ``Path.resolve`` it never raises on symlink loops."""
    return Path(os.path.realpath(path))


def _walk(folder: Path, recursive: bool, exclude: set[Path]) -> Iterable[Path]:
    """Files under ``folder`` in sorted order; follows symlinks but never loops."""
    seen: set[tuple[int, int]] = set()
    stack = [folder]
    while stack:
        current = stack.pop()
        try:
            stat = current.stat()
        except OSError:
            continue
        key = (stat.st_dev, stat.st_ino)
        if key in seen:  # a symlink loop, or the same folder reached twice
            continue
        seen.add(key)
        try:
            entries = sorted(os.scandir(current), key=lambda e: e.name)
        except OSError:
            continue
        subdirs = []
        for entry in entries:
            if entry.name.startswith("."):
                continue  # hidden files, including our own temporary files
            path = Path(entry.path)
            try:
                is_dir = entry.is_dir()
            except OSError:  # e.g. a symlink to itself: let reading report it by name
                is_dir = False
            if is_dir:
                if recursive and _real(path) not in exclude:
                    subdirs.append(path)
            else:
                yield path
        stack.extend(reversed(subdirs))


def discover(inputs: Sequence[str], extensions: Sequence[str], recursive: bool,
             exclude: Path | None = None) -> tuple[list[Job], int]:
    """Expand INPUT arguments (files, folders, globs) into jobs.

    A folder's files keep their path relative to that folder; a file or glob match keeps its
    name. Files in folders without one of ``extensions`` are passed over and counted.

    Returns:
        ``(jobs, ignored)``.

    Raises:
        UsageError: an input matches nothing.
    """
    excluded = {_real(exclude)} if exclude is not None else set()
    jobs: list[Job] = []
    ignored = 0
    for raw in inputs:
        path = Path(raw).expanduser()
        if path.is_dir():
            root = path
            for file in _walk(root, recursive, excluded):
                if file.suffix.lower() in extensions:
                    jobs.append(Job(file, file.relative_to(root)))
                else:
                    ignored += 1
        elif path.exists():
            jobs.append(Job(path, Path(path.name)))
        elif _GLOB_CHARS & set(raw):
            matches = sorted(glob.glob(os.path.expanduser(raw), recursive=recursive))
            files = [Path(m) for m in matches if Path(m).is_file()]
            if not files:
                raise UsageError(f"{raw}: the pattern matches no files")
            jobs.extend(Job(f, Path(f.name)) for f in files)
        else:
            raise UsageError(f"{raw}: no such file or folder")
    return jobs, ignored


def output_paths(rel: Path, out_dir: Path, formats: Sequence[str]) -> dict[str, Path]:
    """Output file of each format for an input at ``rel``: ``.png``, ``.npy``, ``_color.png``, ``.ply``."""
    base = out_dir / rel
    paths = {}
    for fmt in formats:
        if fmt == "png16":
            paths[fmt] = base.with_suffix(".png")
        elif fmt == "npy":
            paths[fmt] = base.with_suffix(".npy")
        elif fmt == "color":
            paths[fmt] = base.with_name(base.stem + "_color.png")
        elif fmt == "ply":
            paths[fmt] = base.with_suffix(".ply")
        else:
            raise UsageError(f"unknown output format '{fmt}'; use one of {', '.join(FORMATS)}")
    return paths


def video_outputs(rel: Path, out_dir: Path, formats: Sequence[str]) -> tuple[Path, Path | None]:
    """Where a video at ``rel`` goes: its frames' folder ``<stem>/`` and, with ``color``, ``<stem>_color.mp4``."""
    folder = out_dir / rel.parent / rel.stem
    return folder, (folder.with_name(rel.stem + "_color.mp4") if "color" in formats else None)


def check_output_dir(out_dir: Path) -> None:
    """Create ``out_dir`` if needed and check that files can be created in it."""
    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(f"{out_dir}: output path exists and is not a folder; pass -o with a folder")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{out_dir}: cannot create the output folder ({exc.strerror or exc})") from None
    if not os.access(out_dir, os.W_OK | os.X_OK):
        raise UsageError(f"{out_dir}: output folder is not writable; choose another with -o")


def plan(inputs: Sequence[str], extensions: Sequence[str], out_dir: Path, formats: Sequence[str],
         recursive: bool, video_extensions: Sequence[str] = ()) -> Plan:
    """Discover inputs and map each to its outputs; refuse collisions before any work starts.

    Files ending in one of ``video_extensions`` become video jobs (:attr:`Plan.videos`), whose
    frames are written under :func:`video_outputs`'s folder.
    """
    jobs, ignored = discover(inputs, tuple(extensions) + tuple(video_extensions), recursive, exclude=out_dir)
    outputs: dict[Path, dict[str, Path]] = {}
    owner: dict[Path, Path] = {}
    input_files = {_real(job.src) for job in jobs}
    unique: list[Job] = []
    videos: dict[Path, Job] = {}
    frame_dirs: dict[Path, Path] = {}  # a video's frames folder -> the video
    for job in jobs:
        if job.src.suffix.lower() not in video_extensions or job.src in videos:
            continue
        folder, movie = video_outputs(job.rel, out_dir, formats)
        for out in (folder, movie):
            if out is not None and (_real(out) in frame_dirs or _real(out) in owner):
                raise UsageError(f"{job.src} and {frame_dirs.get(_real(out)) or owner[_real(out)]} would both be "
                                 f"written to {out}; run them separately or give them different -o folders")
        if movie is not None and _real(movie) in input_files:
            raise UsageError(f"{movie} would overwrite the input {movie}; choose another -o folder")
        frame_dirs[_real(folder)] = job.src
        if movie is not None:
            owner[_real(movie)] = job.src
        videos[job.src] = job
    for job in jobs:
        if job.src in outputs or job.src in videos:
            continue  # the same file named twice (e.g. a folder and a glob)
        paths = output_paths(job.rel, out_dir, formats)
        for out in paths.values():
            key = _real(out)
            clash = next((frame_dirs[d] for d in key.parents if d in frame_dirs), None)
            if clash is not None:
                raise UsageError(f"{job.src} would be written to {out}, among the frames of {clash}; "
                                 "run them separately or give them different -o folders")
            if key in owner:
                raise UsageError(
                    f"{job.src} and {owner[key]} would both be written to {out}; "
                    "run them separately or give them different -o folders"
                )
            if key in input_files:
                raise UsageError(f"{out} would overwrite the input {out}; choose another -o folder")
            owner[key] = job.src
        outputs[job.src] = paths
        unique.append(job)
    return Plan(unique, outputs, ignored, list(videos.values()))


def parse_shard(text: str) -> tuple[int, int]:
    """``"K/N"`` -> ``(K, N)`` with ``1 <= K <= N`` (1-based, as in ``split -n l/K/N``).

    Raises:
        UsageError: not of that form.
    """
    try:
        k_text, n_text = text.split("/")
        k, n = int(k_text), int(n_text)
    except ValueError:
        raise UsageError(f"--shard {text}: expected K/N, e.g. 3/8 for the third of eight shards") from None
    if not 1 <= k <= n:
        raise UsageError(f"--shard {text}: need 1 <= K <= N (shards are numbered from 1)")
    return k, n


def shard(jobs: Sequence[Job], k: int, n: int) -> list[Job]:
    """Shard ``k`` of ``n`` (1-based) of ``jobs``: every n-th job of the list sorted by output path.

    Sorting by relative output path (then source path) makes the split independent of the
    order inputs were given in; taking every n-th job spreads neighbouring files over all
    shards and balances their sizes to within one job. N processes that see the same inputs
    each get a disjoint share, and the shares together are all jobs. The split depends on
    the whole list: add or remove files and shards are reassigned (already written outputs
    are still skipped, so a rerun only does the missing work).
    """
    if not 1 <= k <= n:
        raise ValueError(f"need 1 <= k <= n, got {k}/{n}")
    ordered = sorted(jobs, key=lambda job: (job.rel.as_posix(), str(job.src)))
    return ordered[k - 1 :: n]


# ----------------------------------------------------------------------------- running


#: ``(depth_m, input array, input path) -> file bytes``: the input is the RGB image or sparse map
Encoder = Callable[[np.ndarray, np.ndarray, Path], bytes]


def make_encoders(formats: Sequence[str], max_depth_m: float, png_compression: int,
                  ply: Encoder | None = None) -> dict[str, Encoder]:
    """The encoder of each format; ``ply`` is the caller's (it knows the cameras, see :func:`ply_encoder`)."""
    table: dict[str, Encoder] = {
        "png16": lambda d, _input, _src: io.encode_kitti_depth(d, png_compression),
        "npy": lambda d, _input, _src: io.encode_npy(d),
        "color": lambda d, _input, _src: io.encode_color(d, max_depth_m, png_compression),
    }
    if ply is not None:
        table["ply"] = ply
    missing = [fmt for fmt in formats if fmt not in table]
    if missing:
        raise UsageError(f"no encoder for format {missing[0]!r}")
    return {fmt: table[fmt] for fmt in formats}


def ply_encoder(camera_of: Callable[[Path], Camera], colour: bool) -> Encoder:
    """PLY bytes of a depth map's points (:func:`depthcli.pointcloud.depth_to_points`).

    Args:
        camera_of: input path -> its :class:`~depthcli.pointcloud.Camera`.
        colour: take each point's colour from the input (an ``H x W x 3`` RGB image).
    """
    def encode(depth_m: np.ndarray, source: np.ndarray, src: Path) -> bytes:
        fx, fy, cx, cy = camera_of(src).resolved(*depth_m.shape)
        points = depth_to_points(depth_m, fx, fy, cx, cy)
        colors = point_colors(depth_m, source) if colour else None
        return plyio.encode_ply(points, colors, comment=f"depthmt {src.name}: camera frame, x right, y down, z forward, "
                                                     f"metres\nfx {fx:g} fy {fy:g} cx {cx:g} cy {cy:g} px")

    return encode


def run(
    plan: Plan,
    read: Callable[[Path], np.ndarray],
    predict: Callable[[list[np.ndarray], list[Path]], list[np.ndarray]],
    encoders: dict[str, Encoder],
    batch_size: int,
    overwrite: bool = False,
    on_done: Callable[[Path, str], None] | None = None,
    workers: int | None = None,
) -> Report:
    """Process every job: decode (threads) -> batches of equal size -> model -> encode (threads).

    Args:
        read: file -> validated array; raises :class:`InputError` for bad files.
        predict: list of equal-size arrays -> list of ``H x W`` metre maps.
        on_done: called once per input with its status (``written|skipped|failed``).
    """
    report = Report(ignored=plan.ignored)
    lock = threading.Lock()

    def done(src: Path, status: str, message: str = "") -> None:
        with lock:
            if status == "written":
                report.written.append(src)
            elif status == "skipped":
                report.skipped.append(src)
            else:
                report.failed.append((src, message))
        if on_done:
            on_done(src, status)

    todo: list[Job] = []
    for job in plan.jobs:
        outs = plan.outputs[job.src]
        if not overwrite and all(p.exists() for p in outs.values()):
            done(job.src, "skipped")
        else:
            todo.append(job)
    if not todo:
        return report
    for folder in {p.parent for job in todo for p in plan.outputs[job.src].values()}:
        remove_stale_temps(folder)  # left by a killed earlier run on this host
    workers = workers or max(2, min(4, os.cpu_count() or 2))
    with io.opencv_for_workers():  # decoding runs in our own threads: OpenCV's pool would only contend
        _pipeline(todo, plan, read, predict, encoders, batch_size, overwrite, done, workers)
    return report


def _pipeline(todo: list[Job], plan: Plan, read, predict, encoders: dict[str, Encoder], batch_size: int,
              overwrite: bool, done: Callable[..., None], workers: int) -> None:
    """The body of :func:`run`: decode ahead in a thread pool, batch equal sizes, predict, encode."""
    lookahead = max(2 * batch_size, 8)

    def load(job: Job):
        try:
            return read(job.src), None
        except InputError as exc:
            return None, str(exc)
        except MemoryError:
            return None, f"{job.src}: not enough memory to decode this image"

    def write(job: Job, depth_m: np.ndarray, source: np.ndarray) -> None:
        try:
            wrote_any = False
            for fmt, encode in encoders.items():
                out = plan.outputs[job.src][fmt]
                if out.exists() and not overwrite:
                    continue
                out.parent.mkdir(parents=True, exist_ok=True)
                wrote_any |= atomic_write(out, encode(depth_m, source, job.src), overwrite)
            done(job.src, "written" if wrote_any else "skipped")
        except OSError as exc:
            done(job.src, "failed", f"{job.src}: cannot write output ({exc.strerror or exc})")

    with ThreadPoolExecutor(workers, thread_name_prefix="depthmt-io") as pool:
        pending_reads: deque[tuple[Job, Future]] = deque()
        writes: deque[Future] = deque()
        buckets: OrderedDict[tuple, list[tuple[Job, np.ndarray]]] = OrderedDict()
        queue = iter(todo)

        def flush(key) -> None:
            batch = buckets.pop(key)
            try:
                outs = predict([array for _, array in batch], [job.src for job, _ in batch])
            except (RuntimeError, MemoryError) as exc:  # e.g. out of memory on a huge image
                for job, _ in batch:
                    done(job.src, "failed", f"{job.src}: the model failed on this image ({str(exc).splitlines()[0][:160]})")
                return
            for (job, source), depth_m in zip(batch, outs):
                writes.append(pool.submit(write, job, depth_m, source))
            # bound the depth maps waiting to be encoded (a fast GPU outruns the encoders) and
            # drop finished futures, so memory stays flat over any number of images
            while writes and (writes[0].done() or len(writes) > lookahead):
                writes.popleft().result()

        def refill() -> None:
            while len(pending_reads) < lookahead:
                job = next(queue, None)
                if job is None:
                    return
                pending_reads.append((job, pool.submit(load, job)))

        refill()
        while pending_reads:
            job, future = pending_reads.popleft()
            refill()
            array, error = future.result()
            if error is not None:
                done(job.src, "failed", error)
                continue
            key = array.shape
            buckets.setdefault(key, []).append((job, array))
            if len(buckets[key]) >= batch_size:
                flush(key)
            # keep memory bounded when sizes vary a lot: flush the oldest partial batch
            if sum(len(b) for b in buckets.values()) > lookahead:
                flush(next(iter(buckets)))
        for key in list(buckets):
            flush(key)
        for future in writes:
            future.result()
