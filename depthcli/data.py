"""Datasets for training and evaluation: finding the frames of each published layout and decoding them.

Layouts (``docs/training.md`` shows each tree):

* KITTI depth completion ``<kitti_root>/data_depth_{velodyne,annotated}/{train,val}/...`` with
  RGB from KITTI raw ``<raw_root>/<date>/<drive>/image_0{2,3}/data/<frame>.png``;
* ``<kitti_root>/depth_selection/val_selection_cropped/`` (1000 frames, 1216 x 352);
* Virtual KITTI 1.3.1 (``vkitti_1.3.1_rgb/`` + ``vkitti_1.3.1_depthgt/``) and 2
  (``Scene01/<variation>/frames/{rgb,depth}/Camera_0/``), detected from the folder;
* the Eigen test split lives in :mod:`depthcli.eigen`; drawing training samples from these
  frames in :mod:`depthcli.train.data`.

Every file is read through :mod:`depthcli.io`. Arrays: RGB ``H x W x 3 uint8``, depth
``H x W float32`` metres with 0 = no measurement.

Depth caps and sky (decision, see ``docs/training.md``): every target is clipped to
``max_depth_m`` (80 m). Virtual KITTI sky / no-hit pixels (65535 cm) are *valid and far*
(``max_depth_m``) in the synthetic dense target, so DG learns that the sky is far away, but
they are never part of a sparse target (a LiDAR gets no return from the sky).
"""

from __future__ import annotations

import functools
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import DataError, InputError
from .framing import Framing
from .imgproc import move_returns, resize_nearest, resize_rgb
from .intrinsics import canonical_scale
from .io import read_kitti_depth, read_rgb, read_text_lines, read_vkitti_depth
from .projection import CAM_TO_CAM, VELO_TO_CAM, read_calib_camera, read_scan_depth
from .road import ground_height
from .sensors import CAMERA_HEIGHT_M, KITTI_CY, KITTI_FX, KITTI_HEIGHT, KITTI_WIDTH

ENV_ROOTS = {
    "kitti_root": "DEPTHMT_KITTI_ROOT",
    "kitti_raw_root": "DEPTHMT_KITTI_RAW_ROOT",
    "vkitti_root": "DEPTHMT_VKITTI_ROOT",
}
KITTI_CAMERAS = ("image_02", "image_03")
VKITTI1_RGB, VKITTI1_DEPTH = "vkitti_1.3.1_rgb", "vkitti_1.3.1_depthgt"
VKITTI2_INTRINSIC = "intrinsic.txt"  #: per variation: frame cameraID K[0,0] K[1,1] K[0,2] K[1,2]
RGB_SUFFIXES = (".png", ".jpg")
#: real scans' masks kept per process for eq. 2 (H x W bool each, ~0.5 MB at KITTI's size)
MASK_CACHE_FRAMES = 64

# ----------------------------------------------------------------------------- roots


@dataclass(frozen=True)
class DataRoots:
    """Dataset root folders (None = not given)."""

    kitti_root: Path | None = None
    kitti_raw_root: Path | None = None
    vkitti_root: Path | None = None


def resolve_roots(kitti_root=None, kitti_raw_root=None, vkitti_root=None, roots_file=None) -> DataRoots:
    """Roots from explicit values, else a JSON roots file (``--roots``), else environment variables.

    The JSON file may hold ``kitti_root``, ``kitti_raw_root`` and ``vkitti_root`` (strings).

    Raises:
        DataError: the roots file is unreadable or not a JSON object of strings.
    """
    from_file: dict = {}
    if roots_file is not None:
        path = Path(roots_file)
        try:
            from_file = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise DataError(f"{path}: cannot read dataset roots JSON ({exc}); expected e.g. "
                            '{"kitti_root": "...", "kitti_raw_root": "...", "vkitti_root": "..."}') from None
        if not isinstance(from_file, dict):
            raise DataError(f"{path}: the dataset roots file must be a JSON object")
    given = {"kitti_root": kitti_root, "kitti_raw_root": kitti_raw_root, "vkitti_root": vkitti_root}
    resolved = {}
    for key, env in ENV_ROOTS.items():
        value = given[key] or from_file.get(key) or os.environ.get(env) or None
        resolved[key] = Path(value).expanduser() if value else None
    return DataRoots(**resolved)


def require_dir(path: Path | None, what: str, option: str, env: str) -> Path:
    if path is None:
        raise DataError(f"no {what} given: pass {option} DIR or set ${env}")
    if not path.is_dir():
        raise DataError(f"{path}: {what} not found (expected a folder); fix {option} or ${env}")
    return path


# ----------------------------------------------------------------------------- samples


@dataclass(frozen=True)
class DepthSample:
    """One frame's files.

    ``kind`` is ``kitti`` (uint16/256 depth PNGs), ``vkitti`` (cm depth PNG) or ``kitti_raw``
    (``dense`` = ``sparse`` = a velodyne ``.bin`` scan, projected on read with the calibration
    files in ``calib``, the drive's date folder). ``camera`` is the frame's focal length and
    principal point row where its files give them: :func:`read_frame` then shows the frame as
    ``depthmt estimate --fx`` shows an image to the networks (:func:`canonical_frame`). ``level``:
    its depths are scaled to KITTI's camera height, its own fitted to its road (:func:`level_camera`).
    """

    rgb: Path
    dense: Path
    sparse: Path | None
    kind: str
    sequence: str = ""
    calib: Path | None = None
    camera: tuple[float, float] | None = None  # (fx, cy) pixels when known; None: KITTI's camera
    level: bool = False


@dataclass
class IndexReport:
    """What an indexer found: frames used and frames dropped for a missing partner file."""

    name: str
    root: Path
    usable: int = 0
    missing: dict[str, int] = field(default_factory=dict)
    example_missing: dict[str, str] = field(default_factory=dict)

    def drop(self, reason: str, path: Path) -> None:
        self.missing[reason] = self.missing.get(reason, 0) + 1
        self.example_missing.setdefault(reason, str(path))

    def summary(self) -> str:
        """One line, e.g. ``kitti train: 850 frames (12 without RGB, e.g. /...png)``."""
        parts = [f"{count} {reason}, e.g. {self.example_missing[reason]}" for reason, count in self.missing.items()]
        return f"{self.name} ({self.root}): {self.usable} frames" + (f" ({'; '.join(parts)})" if parts else "")


def rgb_path(folder: Path, stem: str) -> Path | None:
    for suffix in RGB_SUFFIXES:
        candidate = folder / f"{stem}{suffix}"
        if candidate.is_file():
            return candidate
    return None


def index_kitti_completion(kitti_root: Path, raw_root: Path, split: str) -> tuple[list[DepthSample], IndexReport]:
    """Index KITTI depth completion ``split`` (``train`` or ``val``): velodyne_raw + groundtruth + RGB.

    Frames are keyed by velodyne_raw files; a frame without ground truth or without its raw
    RGB image is counted in the report, not used.

    Raises:
        DataError: a root is missing, or the split has no velodyne_raw file at all.
    """
    kitti_root = require_dir(kitti_root, "KITTI depth completion root", "--kitti-root", ENV_ROOTS["kitti_root"])
    raw_root = require_dir(raw_root, "KITTI raw root (RGB images)", "--kitti-raw-root", ENV_ROOTS["kitti_raw_root"])
    velodyne_dir = kitti_root / "data_depth_velodyne" / split
    annotated_dir = kitti_root / "data_depth_annotated" / split
    pattern = "*_sync/proj_depth/velodyne_raw/image_0[23]/*.png"
    sparse_files = sorted(velodyne_dir.glob(pattern))
    if not sparse_files:
        raise DataError(
            f"{velodyne_dir}: no velodyne_raw PNGs found; expected "
            f"{velodyne_dir}/<date>_drive_<id>_sync/proj_depth/velodyne_raw/image_02/<frame>.png"
        )
    report = IndexReport(f"kitti {split}", kitti_root)
    samples = []
    for sparse in sparse_files:
        camera, drive = sparse.parent.name, sparse.parents[3].name
        gt = annotated_dir / drive / "proj_depth" / "groundtruth" / camera / sparse.name
        date = drive[:10]
        rgb = rgb_path(raw_root / date / drive / camera / "data", sparse.stem)
        if not gt.is_file():
            report.drop("without annotated ground truth", gt)
        elif rgb is None:
            report.drop("without KITTI raw RGB", raw_root / date / drive / camera / "data" / sparse.name)
        else:
            samples.append(DepthSample(rgb, gt, sparse, "kitti", f"{drive}/{camera}"))
    report.usable = len(samples)
    return samples, report


def index_kitti_raw(raw_root: Path) -> tuple[list[DepthSample], IndexReport]:
    """Index KITTI raw drives for training: every ``velodyne_points`` scan with its camera image.

    ``<raw_root>/<date>/<date>_drive_<id>_sync/velodyne_points/data/<frame>.bin`` with
    ``image_02`` (and ``image_03`` where present) ``/data/<frame>.png`` and the date's
    ``calib_cam_to_cam.txt`` / ``calib_velo_to_cam.txt``. The scan, projected into the camera on
    read (nearest return per pixel, as the Eigen ground truth), is both the sparse input and the
    target: no depth-completion tree is needed. A scan without its image, or a date without its
    calibration, is counted in the report, not used. Each sample's ``camera`` is its date's
    ``P_rect_0c`` (fx, cy).

    Raises:
        DataError: the root is missing, holds no velodyne scan at all, or a calibration file
            has no usable ``P_rect_0c``.
    """
    raw_root = require_dir(raw_root, "KITTI raw root", "--kitti-raw-root", ENV_ROOTS["kitti_raw_root"])
    scans = sorted(raw_root.glob("*/*_sync/velodyne_points/data/*.bin"))
    if not scans:
        raise DataError(f"{raw_root}: no velodyne scans found; expected "
                        f"{raw_root}/<date>/<date>_drive_<id>_sync/velodyne_points/data/<frame>.bin")
    report = IndexReport("kitti raw", raw_root)
    samples = []
    cameras: dict[tuple[Path, str], tuple[float, float]] = {}
    for scan in scans:
        drive_dir = scan.parents[2]
        date_dir = drive_dir.parent
        missing = [name for name in (CAM_TO_CAM, VELO_TO_CAM) if not (date_dir / name).is_file()]
        if missing:
            report.drop("without the date's calibration", date_dir / missing[0])
            continue
        found = False
        for camera in KITTI_CAMERAS:
            rgb = rgb_path(drive_dir / camera / "data", scan.stem)
            if rgb is not None:
                if (date_dir, camera) not in cameras:
                    cameras[date_dir, camera] = read_calib_camera(date_dir, int(camera[-1]))
                samples.append(DepthSample(rgb, scan, scan, "kitti_raw", f"{drive_dir.name}/{camera}", date_dir,
                                           cameras[date_dir, camera]))
                found = True
        if not found:
            report.drop("without its camera image", drive_dir / KITTI_CAMERAS[0] / "data" / f"{scan.stem}.png")
    report.usable = len(samples)
    return samples, report


def index_val_selection(kitti_root: Path, layout: str = "kitti_root") -> tuple[list[DepthSample], IndexReport]:
    """Index ``depth_selection/val_selection_cropped`` (image, velodyne_raw, groundtruth_depth).

    Args:
        kitti_root: the KITTI depth root (``layout="kitti_root"``), or with ``layout="folder"``
            a folder in the val_selection_cropped layout itself.

    Raises:
        DataError: the folder or its ``image`` sub-folder is missing or empty.
    """
    if layout == "folder":
        base = Path(kitti_root)
        if not base.is_dir():
            raise DataError(f"{base}: folder not found; --val-dir takes a folder holding image/, velodyne_raw/ "
                            "and groundtruth_depth/")
    else:
        kitti_root = require_dir(kitti_root, "KITTI depth completion root", "--kitti-root", ENV_ROOTS["kitti_root"])
        base = kitti_root / "depth_selection" / "val_selection_cropped"
    images = sorted((base / "image").glob("*_image_*.png"))
    if not images:
        raise DataError(f"{base}/image: no '<drive>_image_<frame>_image_0X.png' files; expected the KITTI "
                        "depth_selection/val_selection_cropped folder (image/, velodyne_raw/, groundtruth_depth/)")
    report = IndexReport("val_selection_cropped", base)
    samples = []
    for image in images:
        sparse = base / "velodyne_raw" / image.name.replace("_image_", "_velodyne_raw_", 1)
        gt = base / "groundtruth_depth" / image.name.replace("_image_", "_groundtruth_depth_", 1)
        if not sparse.is_file():
            report.drop("without velodyne_raw", sparse)
        elif not gt.is_file():
            report.drop("without groundtruth_depth", gt)
        else:
            samples.append(DepthSample(image, gt, sparse, "kitti", "val_selection_cropped"))
    report.usable = len(samples)
    return samples, report


def index_vkitti(vkitti_root: Path) -> tuple[list[DepthSample], IndexReport]:
    """Index Virtual KITTI 1.3.1 or 2 (detected from the folder's layout).

    1.3.1: ``vkitti_1.3.1_rgb/<world>/<variation>/00000.png`` + ``vkitti_1.3.1_depthgt/...``.
    2: ``Scene01/<variation>/frames/rgb/Camera_0/rgb_00000.jpg`` + ``.../depth/Camera_0/depth_00000.png``.

    Raises:
        DataError: neither layout is found, or no frame has its depth partner.
    """
    root = require_dir(vkitti_root, "Virtual KITTI root", "--vkitti-root", ENV_ROOTS["vkitti_root"])
    samples = []
    if (root / VKITTI1_RGB).is_dir():
        report = IndexReport("vkitti 1.3.1", root)
        for rgb in sorted((root / VKITTI1_RGB).glob("*/*/*.png")):
            rel = rgb.relative_to(root / VKITTI1_RGB)
            depth = root / VKITTI1_DEPTH / rel
            if depth.is_file():
                samples.append(DepthSample(rgb, depth, None, "vkitti", str(rel.parent)))
            else:
                report.drop("without depthgt", depth)
    else:
        report = IndexReport("vkitti 2", root)
        intrinsics: dict[Path, dict[tuple[int, int], tuple[float, float]]] = {}
        rgb_files = sorted(p for p in root.glob("Scene*/*/frames/rgb/Camera_*/rgb_*")
                           if p.suffix.lower() in RGB_SUFFIXES)
        for rgb in rgb_files:
            frame = rgb.stem.split("_", 1)[1]
            depth = rgb.parents[2] / "depth" / rgb.parent.name / f"depth_{frame}.png"
            if depth.is_file():
                sequence = str(rgb.parents[3].relative_to(root) / rgb.parent.name)
                variation = rgb.parents[3]
                if variation not in intrinsics:
                    intrinsics[variation] = read_vkitti_intrinsics(variation / VKITTI2_INTRINSIC)
                camera = intrinsics[variation].get((int(frame), int(rgb.parent.name.rsplit("_", 1)[1])))
                samples.append(DepthSample(rgb, depth, None, "vkitti", sequence, camera=camera))
            else:
                report.drop("without depth", depth)
    if not samples:
        raise DataError(
            f"{root}: no Virtual KITTI frames found; expected {VKITTI1_RGB}/<world>/<variation>/00000.png with "
            f"{VKITTI1_DEPTH}/ beside it (v1.3.1), or Scene01/<variation>/frames/rgb/Camera_0/rgb_00000.jpg "
            "with frames/depth/Camera_0/depth_00000.png (v2)"
        )
    report.usable = len(samples)
    return samples, report


def read_vkitti_intrinsics(path: Path) -> dict[tuple[int, int], tuple[float, float]]:
    """Virtual KITTI 2 ``intrinsic.txt``: ``(frame, camera) -> (fx, cy)`` pixels; {} if there is none.

    Raises:
        DataError: a line that is not ``frame cameraID fx fy cx cy`` numbers.
    """
    if not path.is_file():
        return {}
    try:
        lines = read_text_lines(path)
    except InputError as exc:
        raise DataError(str(exc)) from None
    out = {}
    for number, line in enumerate(lines[1:], 2):  # line 1 is the header
        try:
            frame, camera, fx, _, _, cy = (float(v) for v in line.split())
        except ValueError:
            raise DataError(f"{path}:{number}: '{line[:60]}' is not 'frame cameraID fx fy cx cy'; "
                            "restore the file from the dataset") from None
        out[int(frame), int(camera)] = (fx, cy)
    return out


def canonical_frame(frame: "Frame", fx: float, cy: float, name: Path) -> "Frame":
    """A frame of another camera as the networks see it in ``depthmt estimate --fx`` (training
    through the same transform): resized to KITTI's focal length (RGB as estimate resizes it,
    dense depth and masks by nearest neighbour, scan returns moved to their new pixel, never
    blended), then the KITTI window around the principal point (:class:`depthcli.framing.Framing`;
    depth outside the image is 0, not scored). A KITTI-camera frame comes back unchanged.

    Raises:
        DataError: a focal length that is not one (naming ``name``).
    """
    try:
        scale = canonical_scale(fx)
    except InputError as exc:
        raise DataError(f"{name}: {exc}") from None
    height = frame.rgb.shape[0]
    if scale != 1.0:
        rgb = resize_rgb(frame.rgb, scale)
        shape = rgb.shape[:2]
        frame = Frame(rgb, resize_nearest(frame.dense_m, shape), resize_nearest(frame.dense_valid, shape),
                      None if frame.sparse_m is None else move_returns(frame.sparse_m, shape),
                      None if frame.sky is None else resize_nearest(frame.sky, shape))
    framing = Framing.after_resize(cy, height, frame.rgb.shape[0])
    if not framing.needed:
        return frame
    return Frame(framing.window(frame.rgb), framing.window(frame.dense_m, 0.0), framing.window(frame.dense_valid, False),
                 None if frame.sparse_m is None else framing.window(frame.sparse_m, 0.0),
                 None if frame.sky is None else framing.window(frame.sky, False))


def split_holdout(samples: list[DepthSample], fraction: float) -> tuple[list[DepthSample], list[DepthSample]]:
    """Hold out the last ``fraction`` of every sequence (at least one frame of sequences of >= 2).

    Returns:
        ``(train, held_out)``; deterministic (samples are sorted by path within a sequence).
    """
    by_sequence: dict[str, list[DepthSample]] = {}
    for sample in samples:
        by_sequence.setdefault(sample.sequence, []).append(sample)
    train, held = [], []
    for sequence in sorted(by_sequence):
        frames = by_sequence[sequence]
        keep = len(frames) - (max(1, int(round(fraction * len(frames)))) if len(frames) >= 2 else 0)
        train += frames[:keep]
        held += frames[keep:]
    return train, held


# ----------------------------------------------------------------------------- reading


@dataclass
class Frame:
    """Decoded arrays of one sample (before cropping).

    ``dense_m``: target depth (capped); ``dense_valid``: where it counts (M of the paper);
    ``sparse_m``: the real LiDAR input (KITTI) or None (vKITTI); ``sky``: vKITTI sky pixels.
    """

    rgb: np.ndarray
    dense_m: np.ndarray
    dense_valid: np.ndarray
    sparse_m: np.ndarray | None
    sky: np.ndarray | None


def read_frame(sample: DepthSample, max_depth_m: float) -> Frame:
    """Decode a sample; depths clipped to ``max_depth_m``; vKITTI sky -> far (``max_depth_m``).

    Raises:
        DataError: a file is unreadable or RGB and depth sizes differ.
    """
    try:
        rgb = read_rgb(sample.rgb)
        if sample.kind == "kitti_raw":
            camera = int(sample.rgb.parents[1].name[-1])
            dense = np.minimum(read_scan_depth(sample.dense, sample.calib, camera, shape=rgb.shape[:2]), max_depth_m)
            valid = dense > 0
            sparse, sky = dense, None
        elif sample.kind == "kitti":
            dense = np.minimum(read_kitti_depth(sample.dense), max_depth_m)
            valid = dense > 0
            sparse = np.minimum(read_kitti_depth(sample.sparse), max_depth_m) if sample.sparse else None
            sky = None
        else:
            depth = read_vkitti_depth(sample.dense, sky_m=0.0)
            sky = depth <= 0
            dense = np.where(sky, max_depth_m, np.minimum(depth, max_depth_m)).astype(np.float32)
            valid = np.ones_like(sky)
            sparse = None
    except InputError as exc:
        raise DataError(str(exc)) from None
    for name, array in (("depth", dense), ("velodyne_raw", sparse)):
        if array is not None and array.shape != rgb.shape[:2]:
            raise DataError(f"{sample.rgb}: RGB is {rgb.shape[1]}x{rgb.shape[0]} but its {name} is "
                            f"{array.shape[1]}x{array.shape[0]}; the files do not belong together")
    frame = Frame(rgb, dense.astype(np.float32), valid, sparse, sky)
    if sample.level:
        frame = level_camera(frame, sample.camera, max_depth_m)
    return frame if sample.camera is None else canonical_frame(frame, *sample.camera, sample.rgb)


def level_camera(frame: Frame, camera: tuple[float, float] | None, max_depth_m: float) -> Frame:
    """The frame as a camera at KITTI's height would see it: every depth times ``1.65 / h``, ``h`` the
    camera's height fitted to the frame's road (:func:`depthcli.road.ground_height`; ``camera`` is
    ``(fx, cy)``, None: KITTI's). Scaling the world about the camera leaves the image as it is, so
    this is what ``depthmt estimate --camera-height h`` undoes. Unchanged where no road is found.
    """
    fx, cy = camera if camera is not None else (KITTI_FX * frame.rgb.shape[1] / KITTI_WIDTH,
                                                  KITTI_CY * frame.rgb.shape[0] / KITTI_HEIGHT)
    seen = frame.dense_m * (frame.dense_valid & (True if frame.sky is None else ~frame.sky))
    height = ground_height(seen, fx, frame.rgb.shape[1] / 2, cy)
    if height is None:
        return frame
    scale = CAMERA_HEIGHT_M / height
    dense = np.minimum(frame.dense_m * scale, max_depth_m)
    if frame.sky is not None:
        dense[frame.sky] = max_depth_m
    sparse = None if frame.sparse_m is None else np.minimum(frame.sparse_m * scale, max_depth_m)
    return Frame(frame.rgb, dense.astype(np.float32), frame.dense_valid, sparse, frame.sky)


@functools.lru_cache(maxsize=MASK_CACHE_FRAMES)
def read_lidar_mask(sample: DepthSample) -> np.ndarray:
    """``H x W bool``, read-only: where a real frame's scan has a return (the eq. 2 pattern).

    A velodyne_raw PNG, or (``kitti_raw``) the projected scan, in the image's size. Every
    synthetic training sample draws one, so the latest :data:`MASK_CACHE_FRAMES` are kept per
    process (a raw scan is ~2 MB to read and 120k points to project).
    """
    try:
        if sample.kind == "kitti_raw":
            camera = int(sample.rgb.parents[1].name[-1])
            mask = read_scan_depth(sample.sparse, sample.calib, camera, sample.rgb) > 0
        else:
            mask = read_kitti_depth(sample.sparse) > 0
    except InputError as exc:
        raise DataError(str(exc)) from None
    mask.flags.writeable = False  # shared by the cache
    return mask
