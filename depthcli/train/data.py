"""Training data: which frames train and validate, and sample number ``i`` as a pure function.

Data order is a pure function of ``(seed, sample index)`` (:func:`draw_training_sample`): step
``s`` on rank ``r`` of ``W`` uses sample indices ``(s * W + r) * B ... + B - 1``
(:class:`StepBatches`). Samples are drawn with replacement (the paper draws every sample at
random from the synthetic or the real set), the ranks' shards are disjoint, and resuming at
step ``s`` needs no sampler state.

Synthetic frames get their sparse input by paper eq. 2 (:func:`synthetic_sparse`): the dense
depth where a real velodyne_raw scan has a return, or, without real scans, where a simulated
HDL-64E scan would (:func:`simulated_scan_mask`, the same beam geometry as the synthetic LiDAR).
"""

from __future__ import annotations

import dataclasses
import functools
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .. import augment as augmentations
from .. import data as datasets
from ..data import DepthSample, read_frame, read_lidar_mask
from ..errors import DataError
from ..sensors import KITTI_CY, KITTI_FY, KITTI_HEIGHT, UPPER_BOTTOM_DEG, UPPER_TOP_DEG, N_BEAMS, beam_elevations_deg
from ..transforms import normalize_contrast
from .config import TrainConfig

#: fraction of the pixels along a projected beam that get a return; gives ~4-5 % density
#: over a 1242 x 375 frame, like real velodyne_raw
SIM_KEEP_PROBABILITY = 0.4
HOLDOUT_FRACTION = 0.05  #: per sequence, when a domain has no separate validation split


def simulated_scan_mask(shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """A 64-beam scan pattern for eq. 2 when no real velodyne_raw image is available.

    Each HDL-64E laser's nominal elevation (:func:`depthcli.sensors.beam_elevations_deg`, the
    synthetic LiDAR's two blocks from +2.0 to -24.9 deg) is projected with the KITTI colour
    camera's fy / cy (scaled to the image height) to an image row, all shifted by one random
    sub-beam offset per call (within the upper block's spacing); each pixel along a beam row
    returns with probability ``SIM_KEEP_PROBABILITY``. Rows above the top beam stay empty, as
    in real scans.

    Returns:
        ``H x W bool``.
    """
    height, width = shape
    scale = height / KITTI_HEIGHT
    spacing_deg = (UPPER_TOP_DEG - UPPER_BOTTOM_DEG) / (N_BEAMS // 2 - 1)
    elevations = np.deg2rad(beam_elevations_deg() + rng.uniform(-0.5, 0.5) * spacing_deg)
    rows = np.rint((KITTI_CY - KITTI_FY * np.tan(elevations)) * scale).astype(int)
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
_REPORTED_BAD: set[str] = set()


class BadFileWarning(UserWarning):
    """A training file could not be read and its frame was skipped (``on_bad_file`` ``"skip"``)."""


def _bad_file(exc: DataError, on_bad_file: str) -> None:
    if on_bad_file != "skip":
        raise exc
    message = str(exc)
    if message not in _REPORTED_BAD:  # once per file and process
        _REPORTED_BAD.add(message)
        warnings.warn(f"{message}; skipped (on_bad_file 'skip')", BadFileWarning, stacklevel=3)


@dataclass(frozen=True)
class TrainSources:
    """Training frames of each domain and the real frames whose scans are the eq. 2 masks."""

    real: tuple[DepthSample, ...]
    synthetic: tuple[DepthSample, ...]
    lidar_masks: tuple[DepthSample, ...]


def draw_training_sample(sources: TrainSources, index: int, seed: int, crop_hw: tuple[int, int],
                         synthetic_ratio: float, max_depth_m: float, flip: bool = True,
                         augment: bool = False, on_bad_file: str = "stop",
                         style: augmentations.StylePhotos | None = None,
                         style_prob: float = 0.0, detail_prob: float = 0.0,
                         pad_limit: int = 0, contrast_std: float = 0.0) -> dict[str, np.ndarray]:
    """Training sample number ``index``: a pure function of ``(seed, index)``.

    That makes the data order part of the step count: resuming at step s, or sharding the
    indices over ranks, reproduces the same samples without saving any sampler state.

    Returns:
        ``rgb`` (h x w x 3 uint8), ``sparse_m`` (SG target y_s), ``dense_m`` (DG target y_d),
        ``dense_valid`` (bool, M), all ``h x w`` = ``crop_hw``; ``synthetic`` (bool scalar array).

    A frame up to ``pad_limit`` pixels smaller than the crop (e.g. KITTI's 375 rows for a
    384-row crop: the whole image height, as the network sees it in inference) is padded at the
    bottom / right the way inference pads to the network stride: the image edge-replicated,
    depth 0 and not scored there.

    Raises:
        DataError: a frame is smaller than the crop by more than ``pad_limit``, or
            (``on_bad_file="stop"``) a file of the drawn frame cannot be read.

    With ``on_bad_file="skip"``, a frame whose files cannot be read is reported once (a
    :class:`BadFileWarning` naming the file) and another frame is drawn from the same
    generator, so the sample stays a pure function of ``(seed, index)``.

    With ``augment``, the RGB crop gets random camera effects and the sparse depth random
    density changes and range noise (:mod:`depthcli.augment`), drawn from the same generator.
    With ``style`` (real photographs), the RGB crop first takes, with probability ``style_prob``,
    the low-frequency Fourier amplitude of a random photo (:func:`depthcli.augment.real_style`);
    both domains get it (for a real frame it is one more photometric change); then, with
    probability ``detail_prob``, a photo's fine detail (:func:`depthcli.augment.photo_detail`).
    With ``contrast_std`` (the model's ``rgb_contrast_std``), the whole frame is first brought to
    that contrast (:func:`depthcli.transforms.normalize_contrast`), as inference brings every image.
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
    sparse = _eq2_sparse(sources, frame, rng, on_bad_file) if is_synthetic else frame.sparse_m
    crop_h, crop_w = crop_hw
    seen = normalize_contrast(frame.rgb, contrast_std)
    rgb_frame, sparse, dense, valid = pad_to_crop(seen, sparse, frame.dense_m, frame.dense_valid, crop_hw,
                                                  pad_limit, sample.rgb)
    shape = dense.shape
    top = int(rng.integers(shape[0] - crop_h + 1))
    left = int(rng.integers(shape[1] - crop_w + 1))
    mirror = flip and bool(rng.random() < 0.5)

    def cut(array: np.ndarray) -> np.ndarray:
        out = array[top:top + crop_h, left:left + crop_w]
        return np.ascontiguousarray(out[:, ::-1] if mirror else out)

    rgb = cut(rgb_frame)
    sparse = cut(sparse)
    if style is not None:  # appearance of real photos
        if rng.random() < style_prob:
            rgb = augmentations.real_style(rgb, style, rng)
        if rng.random() < detail_prob:
            rgb = augmentations.photo_detail(rgb, style, rng)
    if augment:  # camera and LiDAR changes for transfer to real sensors (depthcli.augment)
        rgb = augmentations.camera(rgb, rng)
        sparse = augmentations.lidar(sparse, rng)
    return {
        "rgb": rgb,
        "sparse_m": sparse,
        "dense_m": cut(dense),
        "dense_valid": cut(valid),
        "synthetic": np.array(is_synthetic),
    }


def _eq2_sparse(sources: TrainSources, frame, rng: np.random.Generator, on_bad_file: str) -> np.ndarray:
    """A synthetic frame's sparse target (eq. 2): its dense depth where a random real scan has a
    return, or, with no real scans given, where a simulated HDL-64E pattern has one."""
    shape = frame.dense_m.shape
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
    if mask is None:
        mask = simulated_scan_mask(shape, rng)
    return synthetic_sparse(frame.dense_m, mask, frame.sky)


def pad_to_crop(rgb: np.ndarray, sparse: np.ndarray, dense: np.ndarray, valid: np.ndarray, crop_hw: tuple[int, int],
                pad_limit: int, name: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pad a frame up to ``pad_limit`` px smaller than the crop at the bottom / right, as inference pads.

    The image is edge-replicated; sparse and dense depth are 0 and ``valid`` False there.

    Raises:
        DataError: the frame is smaller than the crop by more than ``pad_limit``.
    """
    (height, width), (crop_h, crop_w) = dense.shape, crop_hw
    short_h, short_w = max(0, crop_h - height), max(0, crop_w - width)
    if short_h > pad_limit or short_w > pad_limit:
        raise DataError(f"{name}: frame is {width}x{height}, smaller than the {crop_w}x{crop_h} crop; "
                        "use a smaller --crop")
    if not (short_h or short_w):
        return rgb, sparse, dense, valid
    pad = ((0, short_h), (0, short_w))
    return (np.pad(rgb, pad + ((0, 0),), mode="edge"), *(np.pad(a, pad) for a in (sparse, dense, valid)))


def bottom_centre_crop(array: np.ndarray, height: int, width: int) -> np.ndarray:
    """Crop the bottom ``height`` rows and the central ``width`` columns (KITTI's road is at the bottom)."""
    left = (array.shape[1] - width) // 2
    return np.ascontiguousarray(array[array.shape[0] - height:, left:left + width])


# ----------------------------------------------------------------------------- splits and loading


@dataclass
class Splits:
    """Training sources, validation samples per domain, and what the indexers reported."""

    sources: TrainSources
    val: dict[str, list[DepthSample]]
    reports: list[datasets.IndexReport] = field(default_factory=list)


def build_splits(cfg: TrainConfig, roots: datasets.DataRoots) -> Splits:
    """Index the requested datasets and choose held-out validation frames.

    KITTI is the depth-completion tree, or, with a raw root and no ``kitti_root``, the raw drives'
    velodyne scans (:func:`depthcli.data.index_kitti_raw`). It validates on ``data_depth_*/val``
    when present, else on val_selection_cropped, else on a held-out tail of each training drive;
    Virtual KITTI on a held-out tail of each sequence.
    """
    real, synthetic, val, reports = [], [], {}, []
    if "kitti" in cfg.data and roots.kitti_root is None and roots.kitti_raw_root is not None:
        # raw drives alone: each velodyne scan, projected, is the input and the target
        real, report = datasets.index_kitti_raw(roots.kitti_raw_root)
        reports.append(report)
        real, val["kitti"] = datasets.split_holdout(real, HOLDOUT_FRACTION)
    elif "kitti" in cfg.data:
        real, report = datasets.index_kitti_completion(roots.kitti_root, roots.kitti_raw_root, "train")
        reports.append(report)
        if (roots.kitti_root / "data_depth_velodyne" / "val").is_dir():
            val["kitti"], report = datasets.index_kitti_completion(roots.kitti_root, roots.kitti_raw_root, "val")
            reports.append(report)
        elif (roots.kitti_root / "depth_selection" / "val_selection_cropped").is_dir():
            val["kitti"], report = datasets.index_val_selection(roots.kitti_root)
            reports.append(report)
        else:
            real, val["kitti"] = datasets.split_holdout(real, HOLDOUT_FRACTION)
    if "vkitti" in cfg.data:
        synthetic, report = datasets.index_vkitti(roots.vkitti_root)
        reports.append(report)
        synthetic, val["vkitti"] = datasets.split_holdout(synthetic, HOLDOUT_FRACTION)
        if cfg.level_vkitti_cameras:  # training and validation frames alike: the networks answer for 1.65 m
            synthetic = [dataclasses.replace(s, level=True) for s in synthetic]
            val["vkitti"] = [dataclasses.replace(s, level=True) for s in val["vkitti"]]
    for domain, pool in (("kitti", real), ("vkitti", synthetic)):
        if domain in cfg.data and not pool:
            raise DataError(f"no {domain} training frames left after holding out validation frames; "
                            "the dataset needs at least two frames per sequence")
    val = {domain: _evenly(samples, cfg.val_frames) for domain, samples in val.items()}
    val = {domain: samples for domain, samples in val.items() if samples}
    masks = tuple(real)
    return Splits(TrainSources(tuple(real), tuple(synthetic), masks), val, reports)


def _evenly(items: list, count: int) -> list:
    if len(items) <= count:
        return list(items)
    return [items[int(i * len(items) / count)] for i in range(count)]


class SampleDataset(torch.utils.data.Dataset):
    """Sample index -> dict of tensors (see :func:`data.draw_training_sample`)."""

    def __init__(self, sources: TrainSources, cfg: TrainConfig, max_depth_m: float, stride: int = 1,
                 contrast_std: float = 0.0):
        self.sources, self.cfg, self.max_depth_m, self.contrast_std = sources, cfg, max_depth_m, contrast_std
        self.pad_limit = stride - 1  # what inference pads at most
        # the folder is listed and its photos' headers checked here (a bad one fails or is skipped before
        # training); photos decode lazily per worker
        on_bad = functools.partial(_bad_file, on_bad_file=cfg.on_bad_file)  # picklable for loader workers
        self.style = augmentations.StylePhotos(cfg.style_photos, on_bad, contrast_std) if cfg.style_photos else None

    def __len__(self) -> int:  # indices are unbounded; the batch sampler chooses them
        return 2**62

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        sample = draw_training_sample(self.sources, index, self.cfg.seed, self.cfg.crop_hw,
                                      self.cfg.synthetic_ratio, self.max_depth_m, self.cfg.flip,
                                      self.cfg.augment, self.cfg.on_bad_file, self.style, self.cfg.style_prob,
                                      self.cfg.detail_prob, self.pad_limit, self.contrast_std)
        return {key: torch.from_numpy(value) for key, value in sample.items()}


class StepBatches(torch.utils.data.Sampler):
    """Yields, for steps ``start..stop-1``, this rank's ``batch_size`` sample indices."""

    def __init__(self, start: int, stop: int, batch_size: int, rank: int, world: int):
        self.start, self.stop, self.batch_size, self.rank, self.world = start, stop, batch_size, rank, world

    def __len__(self) -> int:
        return self.stop - self.start

    def __iter__(self):
        for step in range(self.start, self.stop):
            first = (step * self.world + self.rank) * self.batch_size
            yield list(range(first, first + self.batch_size))
