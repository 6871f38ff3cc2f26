"""Datasets for training and evaluation: indexing the published layouts and drawing samples.

Layouts (SPEC sections 2-4):

* KITTI depth completion ``<kitti_root>/data_depth_{velodyne,annotated}/{train,val}/...`` with
  RGB from KITTI raw ``<raw_root>/<date>/<drive>/image_0{2,3}/data/<frame>.png``;
* ``<kitti_root>/depth_selection/val_selection_cropped/`` (1000 frames, 1216 x 352);
* Virtual KITTI 1.3.1 (``vkitti_1.3.1_rgb/`` + ``vkitti_1.3.1_depthgt/``) and 2
  (``Scene01/<variation>/frames/{rgb,depth}/Camera_0/``), detected from the folder;
* the Eigen test split (a list file + raw velodyne scans + calibration).

Every file is read through :mod:`depthcli.io`. Arrays: RGB ``H x W x 3 uint8``, depth
``H x W float32`` metres with 0 = no measurement.

Depth caps and sky (decision, see README "Training"): every target is clipped to
``max_depth_m`` (80 m). Virtual KITTI sky / no-hit pixels (65535 cm) are *valid and far*
(``max_depth_m``) in the synthetic dense target, so DG learns that the sky is far away, but
they are never part of a sparse target (a LiDAR gets no return from the sky).
"""

from __future__ import annotations

import json
import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import numpy as np

from . import augment as augmentations
from .errors import DataError, InputError
from .io import read_calib_file, read_kitti_depth, read_rgb, read_text_lines, read_velodyne_points, read_vkitti_depth

ENV_ROOTS = {
    "kitti_root": "DEPTHMT_KITTI_ROOT",
    "kitti_raw_root": "DEPTHMT_KITTI_RAW_ROOT",
    "vkitti_root": "DEPTHMT_VKITTI_ROOT",
}
KITTI_CAMERAS = ("image_02", "image_03")
VKITTI1_RGB, VKITTI1_DEPTH = "vkitti_1.3.1_rgb", "vkitti_1.3.1_depthgt"
RGB_SUFFIXES = (".png", ".jpg")

# simulated Velodyne HDL-64E scan pattern (SPEC section 7), used for eq. 2 when no real scan exists
SIM_BEAMS = 64
SIM_ELEVATION_TOP_DEG = 2.0
SIM_ELEVATION_BOTTOM_DEG = -24.9
SIM_FY_PX, SIM_CY_PX, SIM_IMAGE_HEIGHT_PX = 721.5377, 172.854, 375
#: fraction of the pixels along a projected beam that get a return; gives ~4-5 % density
#: over a 1242 x 375 frame, like real velodyne_raw
SIM_KEEP_PROBABILITY = 0.4


# ----------------------------------------------------------------------------- roots


@dataclass(frozen=True)
class DataRoots:
    """Dataset root folders (None = not given)."""

    kitti_root: Path | None = None
    kitti_raw_root: Path | None = None
    vkitti_root: Path | None = None


def resolve_roots(kitti_root=None, kitti_raw_root=None, vkitti_root=None, config_file=None) -> DataRoots:
    """Roots from explicit values, else a JSON config file, else environment variables.

    The JSON file may hold ``kitti_root``, ``kitti_raw_root`` and ``vkitti_root`` (strings).

    Raises:
        DataError: the config file is unreadable or not a JSON object of strings.
    """
    from_file: dict = {}
    if config_file is not None:
        path = Path(config_file)
        try:
            from_file = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise DataError(f"{path}: cannot read data config JSON ({exc}); expected e.g. "
                            '{"kitti_root": "...", "kitti_raw_root": "...", "vkitti_root": "..."}') from None
        if not isinstance(from_file, dict):
            raise DataError(f"{path}: data config must be a JSON object")
    given = {"kitti_root": kitti_root, "kitti_raw_root": kitti_raw_root, "vkitti_root": vkitti_root}
    resolved = {}
    for key, env in ENV_ROOTS.items():
        value = given[key] or from_file.get(key) or os.environ.get(env) or None
        resolved[key] = Path(value).expanduser() if value else None
    return DataRoots(**resolved)


def _require_dir(path: Path | None, what: str, option: str, env: str) -> Path:
    if path is None:
        raise DataError(f"no {what} given: pass {option} DIR or set ${env}")
    if not path.is_dir():
        raise DataError(f"{path}: {what} not found (expected a folder); fix {option} or ${env}")
    return path


# ----------------------------------------------------------------------------- samples


@dataclass(frozen=True)
class DepthSample:
    """One frame's files. ``kind`` is ``kitti`` (uint16/256 depth) or ``vkitti`` (cm depth)."""

    rgb: Path
    dense: Path
    sparse: Path | None
    kind: str
    sequence: str = ""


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


def _rgb_path(folder: Path, stem: str) -> Path | None:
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
    kitti_root = _require_dir(kitti_root, "KITTI depth completion root", "--kitti-root", ENV_ROOTS["kitti_root"])
    raw_root = _require_dir(raw_root, "KITTI raw root (RGB images)", "--kitti-raw-root", ENV_ROOTS["kitti_raw_root"])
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
        rgb = _rgb_path(raw_root / date / drive / camera / "data", sparse.stem)
        if not gt.is_file():
            report.drop("without annotated ground truth", gt)
        elif rgb is None:
            report.drop("without KITTI raw RGB", raw_root / date / drive / camera / "data" / sparse.name)
        else:
            samples.append(DepthSample(rgb, gt, sparse, "kitti", f"{drive}/{camera}"))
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
        kitti_root = _require_dir(kitti_root, "KITTI depth completion root", "--kitti-root", ENV_ROOTS["kitti_root"])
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
    root = _require_dir(vkitti_root, "Virtual KITTI root", "--vkitti-root", ENV_ROOTS["vkitti_root"])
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
        rgb_files = sorted(p for p in root.glob("Scene*/*/frames/rgb/Camera_*/rgb_*")
                           if p.suffix.lower() in RGB_SUFFIXES)
        for rgb in rgb_files:
            frame = rgb.stem.split("_", 1)[1]
            depth = rgb.parents[2] / "depth" / rgb.parent.name / f"depth_{frame}.png"
            if depth.is_file():
                sequence = str(rgb.parents[3].relative_to(root) / rgb.parent.name)
                samples.append(DepthSample(rgb, depth, None, "vkitti", sequence))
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
        if sample.kind == "kitti":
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
    return Frame(rgb, dense.astype(np.float32), valid, sparse, sky)


def read_lidar_mask(path: Path) -> np.ndarray:
    """``H x W bool``: where a real velodyne_raw image has a return (the eq. 2 pattern)."""
    try:
        return read_kitti_depth(path) > 0
    except InputError as exc:
        raise DataError(str(exc)) from None


def simulated_scan_mask(shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """A 64-beam scan pattern for eq. 2 when no real velodyne_raw image is available.

    Each HDL-64E beam elevation (+2.0 to -24.9 deg, evenly spaced) is projected with the KITTI
    colour camera's fy / cy (scaled to the image height) to an image row, shifted by one random
    sub-beam offset per call; each pixel along a beam row returns with probability
    ``SIM_KEEP_PROBABILITY``. Rows above the top beam stay empty, as in real scans.

    Returns:
        ``H x W bool``.
    """
    height, width = shape
    scale = height / SIM_IMAGE_HEIGHT_PX
    elevations = np.deg2rad(np.linspace(SIM_ELEVATION_TOP_DEG, SIM_ELEVATION_BOTTOM_DEG, SIM_BEAMS))
    spacing = abs(elevations[1] - elevations[0])
    elevations = elevations + rng.uniform(-0.5, 0.5) * spacing
    rows = np.rint((SIM_CY_PX - SIM_FY_PX * np.tan(elevations)) * scale).astype(int)
    rows = np.unique(rows[(rows >= 0) & (rows < height)])
    mask = np.zeros((height, width), dtype=bool)
    mask[rows] = rng.random((len(rows), width)) < SIM_KEEP_PROBABILITY
    return mask


def fit_to_shape(mask: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Crop or zero-pad a mask to ``shape``, anchored bottom-centre (the road is at the bottom)."""
    height, width = shape
    out = np.zeros((height, width), dtype=bool)
    mh, mw = mask.shape
    h, w = min(mh, height), min(mw, width)
    src_left, dst_left = (mw - w) // 2, (width - w) // 2
    out[height - h:, dst_left:dst_left + w] = mask[mh - h:, src_left:src_left + w]
    return out


def synthetic_sparse(dense_m: np.ndarray, lidar_mask: np.ndarray, sky: np.ndarray | None) -> np.ndarray:
    """Paper eq. 2: ``y_s = y_d`` where a real scan has a return, else 0 (never on sky pixels)."""
    keep = lidar_mask if sky is None else lidar_mask & ~sky
    return np.where(keep, dense_m, 0.0).astype(np.float32)


# ----------------------------------------------------------------------------- training samples

#: how many frames a sample may try before giving up when files are unreadable (on_bad_file=skip)
MAX_DRAWS = 20
ON_BAD_FILE = ("stop", "skip")
_REPORTED_BAD: set[str] = set()


class BadFileWarning(UserWarning):
    """A training file could not be read and its frame was skipped (``--on-bad-file skip``)."""


def _bad_file(exc: DataError, on_bad_file: str) -> None:
    if on_bad_file != "skip":
        raise exc
    message = str(exc)
    if message not in _REPORTED_BAD:  # once per file and process
        _REPORTED_BAD.add(message)
        warnings.warn(f"{message}; skipped (--on-bad-file skip)", BadFileWarning, stacklevel=3)


@dataclass(frozen=True)
class TrainSources:
    """Training frames of each domain and the real velodyne_raw files used for eq. 2."""

    real: tuple[DepthSample, ...]
    synthetic: tuple[DepthSample, ...]
    lidar_masks: tuple[Path, ...]


def draw_training_sample(sources: TrainSources, index: int, seed: int, crop_hw: tuple[int, int],
                         synthetic_ratio: float, max_depth_m: float, flip: bool = True,
                         augment: bool = False, on_bad_file: str = "stop") -> dict[str, np.ndarray]:
    """Training sample number ``index``: a pure function of ``(seed, index)``.

    That makes the data order part of the step count: resuming at step s, or sharding the
    indices over ranks, reproduces the same samples without saving any sampler state.

    Returns:
        ``rgb`` (h x w x 3 uint8), ``sparse_m`` (SG target y_s), ``dense_m`` (DG target y_d),
        ``dense_valid`` (bool, M), all ``h x w`` = ``crop_hw``; ``synthetic`` (bool scalar array).

    Raises:
        DataError: a frame is smaller than the crop, or (``on_bad_file="stop"``) a file of the
            drawn frame cannot be read.

    With ``on_bad_file="skip"``, a frame whose files cannot be read is reported once (a
    :class:`BadFileWarning` naming the file) and another frame is drawn from the same
    generator, so the sample stays a pure function of ``(seed, index)``.

    With ``augment``, the RGB crop gets random camera effects and the sparse depth random
    density changes and range noise (:mod:`depthcli.augment`), drawn from the same generator.
    """
    rng = np.random.default_rng([seed, index])
    if sources.real and sources.synthetic:
        is_synthetic = bool(rng.random() < synthetic_ratio)
    else:
        is_synthetic = not sources.real
    pool = sources.synthetic if is_synthetic else sources.real
    frame = None
    for _ in range(MAX_DRAWS):
        sample = pool[int(rng.integers(len(pool)))]
        try:
            frame = read_frame(sample, max_depth_m)
            break
        except DataError as exc:
            _bad_file(exc, on_bad_file)
    if frame is None:
        raise DataError(f"{MAX_DRAWS} frames in a row could not be read (last: {sample.rgb}); check the dataset")
    shape = frame.dense_m.shape
    if is_synthetic:
        mask = None
        for _ in range(MAX_DRAWS if sources.lidar_masks else 0):
            try:
                mask = fit_to_shape(read_lidar_mask(sources.lidar_masks[int(rng.integers(len(sources.lidar_masks)))]),
                                    shape)
                break
            except DataError as exc:
                _bad_file(exc, on_bad_file)
        if sources.lidar_masks and mask is None:
            raise DataError(f"{MAX_DRAWS} velodyne_raw files in a row could not be read; check the dataset")
        if mask is None:  # no real scans given: a simulated HDL-64E pattern
            mask = simulated_scan_mask(shape, rng)
        sparse = synthetic_sparse(frame.dense_m, mask, frame.sky)
    else:
        sparse = frame.sparse_m
    crop_h, crop_w = crop_hw
    if shape[0] < crop_h or shape[1] < crop_w:
        raise DataError(f"{sample.rgb}: frame is {shape[1]}x{shape[0]}, smaller than the {crop_w}x{crop_h} crop; "
                        "use a smaller --crop")
    top = int(rng.integers(shape[0] - crop_h + 1))
    left = int(rng.integers(shape[1] - crop_w + 1))
    mirror = flip and bool(rng.random() < 0.5)

    def cut(array: np.ndarray) -> np.ndarray:
        out = array[top:top + crop_h, left:left + crop_w]
        return np.ascontiguousarray(out[:, ::-1] if mirror else out)

    rgb = cut(frame.rgb)
    sparse = cut(sparse)
    if augment:  # camera and LiDAR changes for transfer to real sensors (depthcli.augment)
        rgb = augmentations.camera(rgb, rng)
        sparse = augmentations.lidar(sparse, rng)
    return {
        "rgb": rgb,
        "sparse_m": sparse,
        "dense_m": cut(frame.dense_m),
        "dense_valid": cut(frame.dense_valid),
        "synthetic": np.array(is_synthetic),
    }


def bottom_centre_crop(array: np.ndarray, height: int, width: int) -> np.ndarray:
    """Crop the bottom ``height`` rows and the central ``width`` columns (KITTI's road is at the bottom)."""
    left = (array.shape[1] - width) // 2
    return np.ascontiguousarray(array[array.shape[0] - height:, left:left + width])


# ----------------------------------------------------------------------------- Eigen split


@dataclass(frozen=True)
class EigenFrame:
    """One line of the Eigen test list: ``2011_09_26/2011_09_26_drive_0002_sync 0000000069 l``."""

    date: str
    drive: str
    frame: str
    camera: int  # 2 (left, ``l``) or 3 (right, ``r``)

    @property
    def name(self) -> str:
        return f"{self.drive}_{self.frame}_image_0{self.camera}"


_EIGEN_LINE = re.compile(r"^(\d{4}_\d{2}_\d{2})/(\S+_sync) (\d+) ([lr])$")


def read_eigen_list(path: Path) -> list[EigenFrame]:
    """Parse an Eigen split list file.

    Raises:
        DataError: missing file, or a line not of the form ``<date>/<drive> <frame> l|r``.
    """
    try:
        lines = read_text_lines(path)
    except InputError as exc:
        raise DataError(f"{exc}; pass the Eigen test list with --split-file") from None
    frames = []
    for number, line in enumerate(lines, 1):
        match = _EIGEN_LINE.match(line)
        if not match:
            raise DataError(f"{path}:{number}: '{line}' is not '<date>/<date>_drive_<id>_sync <frame> l|r'")
        date, drive, frame, side = match.groups()
        frames.append(EigenFrame(date, drive, f"{int(frame):010d}", 2 if side == "l" else 3))
    if not frames:
        raise DataError(f"{path}: empty split list")
    return frames


def velodyne_to_depth(points: np.ndarray, cam_to_cam: dict[str, np.ndarray], velo_to_cam: dict[str, np.ndarray],
                      camera: int, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Project a velodyne scan into camera ``camera`` (2 or 3): the Eigen-split ground truth.

    ``P = P_rect_0c @ R_rect_00 @ [R|T]``; points with x < 0 are dropped; pixel =
    round(u, v) - 1 (monodepth / MATLAB parity); points outside the image are dropped; where
    several points hit a pixel the nearest wins; depth = the velodyne forward coordinate x.

    Args:
        points: ``N x 4`` float32 (x, y, z, reflectance).
        shape: ``(H, W)``; default from ``S_rect_0c`` in the calibration.

    Returns:
        ``H x W float32`` metres, 0 where no point projects.
    """
    velo_to_cam_4 = np.eye(4)
    velo_to_cam_4[:3, :3] = velo_to_cam["R"].reshape(3, 3)
    velo_to_cam_4[:3, 3] = velo_to_cam["T"].reshape(3)
    rect = np.eye(4)
    rect[:3, :3] = cam_to_cam["R_rect_00"].reshape(3, 3)
    projection = cam_to_cam[f"P_rect_0{camera}"].reshape(3, 4) @ rect @ velo_to_cam_4
    if shape is None:
        width, height = cam_to_cam[f"S_rect_0{camera}"].astype(int)
        shape = (int(height), int(width))
    height, width = shape
    pts = np.asarray(points, dtype=np.float64)[:, :4].copy()
    pts = pts[pts[:, 0] >= 0]
    pts[:, 3] = 1.0
    image = pts @ projection.T
    with np.errstate(divide="ignore", invalid="ignore"):  # x == 0 points land at infinity: dropped below
        u = np.round(image[:, 0] / image[:, 2]) - 1
        v = np.round(image[:, 1] / image[:, 2]) - 1
    depth = pts[:, 0]
    inside = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (v >= 0) & (u < width) & (v < height)
    u, v, depth = u[inside].astype(int), v[inside].astype(int), depth[inside]
    out = np.zeros((height, width), dtype=np.float32)
    # nearest point per pixel, explicitly: sort by (pixel, depth) and keep each pixel's first
    pixel = v * width + u
    order = np.lexsort((depth, pixel))
    first = np.unique(pixel[order], return_index=True)[1]
    keep = order[first]
    out[v[keep], u[keep]] = depth[keep]
    return out


@dataclass(frozen=True)
class EigenItem:
    """Files of one Eigen test frame; ground truth from ``velodyne`` (a .bin) or ``annotated`` (a PNG)."""

    frame: EigenFrame
    rgb: Path
    velodyne: Path | None
    annotated: Path | None


def index_eigen(frames: Iterable[EigenFrame], raw_root: Path, gt: str = "velodyne",
                kitti_root: Path | None = None) -> tuple[list[EigenItem], IndexReport]:
    """Find the files of an Eigen split. ``gt='annotated'`` keeps frames with annotated ground truth (652 of 697).

    Raises:
        DataError: a root is missing, or no frame has all its files.
    """
    raw_root = _require_dir(raw_root, "KITTI raw root", "--kitti-raw-root", ENV_ROOTS["kitti_raw_root"])
    if gt == "annotated":
        kitti_root = _require_dir(kitti_root, "KITTI depth completion root (annotated ground truth)",
                                  "--kitti-root", ENV_ROOTS["kitti_root"])
    report = IndexReport(f"eigen ({gt} ground truth)", raw_root)
    items = []
    for frame in frames:
        drive_dir = raw_root / frame.date / frame.drive
        camera = f"image_0{frame.camera}"
        rgb = _rgb_path(drive_dir / camera / "data", frame.frame)
        if rgb is None:
            report.drop("without RGB", drive_dir / camera / "data" / f"{frame.frame}.png")
            continue
        if gt == "annotated":
            candidates = [kitti_root / "data_depth_annotated" / split / frame.drive / "proj_depth" / "groundtruth"
                          / camera / f"{frame.frame}.png" for split in ("train", "val")]
            found = next((c for c in candidates if c.is_file()), None)
            if found is None:
                report.drop("without annotated ground truth", kitti_root / "data_depth_annotated" / "{train,val}"
                            / frame.drive / "proj_depth" / "groundtruth" / camera / f"{frame.frame}.png")
                continue
            items.append(EigenItem(frame, rgb, None, found))
        else:
            velodyne = drive_dir / "velodyne_points" / "data" / f"{frame.frame}.bin"
            if not velodyne.is_file():
                report.drop("without velodyne scan", velodyne)
                continue
            items.append(EigenItem(frame, rgb, velodyne, None))
    report.usable = len(items)
    if not items:
        raise DataError(f"{report.summary()}: no usable frame; check --kitti-raw-root (and --kitti-root for "
                        "--gt annotated)")
    return items, report


def read_eigen_gt(item: EigenItem, raw_root: Path) -> np.ndarray:
    """Ground truth of an Eigen frame, ``H x W float32`` metres (0 = none).

    Raises:
        DataError: unreadable scan / calibration / PNG.
    """
    try:
        if item.annotated is not None:
            return read_kitti_depth(item.annotated)
        date_dir = raw_root / item.frame.date
        cam_to_cam = read_calib_file(date_dir / "calib_cam_to_cam.txt")
        velo_to_cam = read_calib_file(date_dir / "calib_velo_to_cam.txt")
        points = read_velodyne_points(item.velodyne)
    except InputError as exc:
        raise DataError(str(exc)) from None
    for key in ("R_rect_00", f"P_rect_0{item.frame.camera}"):
        if key not in cam_to_cam:
            raise DataError(f"{date_dir / 'calib_cam_to_cam.txt'}: no '{key}' entry")
    for key in ("R", "T"):
        if key not in velo_to_cam:
            raise DataError(f"{date_dir / 'calib_velo_to_cam.txt'}: no '{key}' entry")
    shape = None if f"S_rect_0{item.frame.camera}" in cam_to_cam else read_rgb(item.rgb).shape[:2]
    return velodyne_to_depth(points, cam_to_cam, velo_to_cam, item.frame.camera, shape)
