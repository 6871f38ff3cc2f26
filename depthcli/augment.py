"""Training augmentations aimed at transfer from synthetic data to real sensors.

All functions are numpy in, numpy out, driven by an explicit ``np.random.Generator`` so that a
training sample stays a pure function of ``(seed, index)`` (exact resume, DDP sharding).

* Camera: exposure / contrast / gamma, white balance, saturation, sensor noise, defocus or
  motion blur, JPEG re-compression: real cameras differ from the renderer in all of these.
* Appearance of real photos: the low-frequency Fourier amplitude of a synthetic image replaced
  by that of a real photograph (:func:`fourier_style`, Yang & Soatto, "FDA", CVPR 2020): colour,
  illumination and contrast statistics of real cameras, with the synthetic image's phase (its
  geometry) kept; and the fine detail of real photographs laid over a synthetic image
  (:func:`photo_detail`), so that fine texture stops being a cue for distance (procedural
  textures have little of it near the camera; real surfaces have it at every range). The photos
  carry no depth and need none (:class:`StylePhotos`).
* LiDAR: dropout of individual returns, removal of whole scan lines (lower-resolution
  scanners, rain, dark surfaces), and range noise: real scans are never as clean as a
  simulated one and differ in density between sensors.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from . import io
from .errors import DataError, InputError
from .transforms import normalize_contrast

#: probability that each family of camera effects is applied to a sample
P_PHOTOMETRIC = 0.9
P_NOISE = 0.5
P_BLUR = 0.3
P_JPEG = 0.3
#: LiDAR: probability of any density change, and the ranges drawn from
P_LIDAR = 0.7
MAX_DROPOUT = 0.5  #: fraction of individual returns removed
MAX_LINE_DROP = 0.5  #: fraction of scan-line bands removed
RANGE_NOISE_M = 0.03  #: sigma of the range noise added to kept returns
#: Fourier style transfer: half-width of the swapped low-frequency window, as a fraction of the
#: shorter image side (FDA's beta), drawn uniformly per sample from this range
STYLE_BETA = (0.002, 0.015)
DETAIL_SIGMA_PX = (0.7, 2.0)  #: photo detail = photo minus its Gaussian blur of this sigma
DETAIL_STRENGTH = (0.05, 0.25)  #: relative luminance modulation per standard deviation of detail
STYLE_PHOTO_MAX_WIDTH = 640  #: style photos are kept in memory at most this wide
PHOTO_SUFFIXES = (".png", ".jpg", ".jpeg")
STYLE_PHOTO_MIN_SIDE = 32  #: a smaller style photo (e.g. a 1 x 1 placeholder) has no appearance to take


def _box_blur_rows(image: np.ndarray, radius: int, axis: int) -> np.ndarray:
    """Mean filter of width 2 * radius + 1 along one axis (edge-replicated), float32."""
    pad = [(0, 0)] * image.ndim
    pad[axis] = (radius, radius)
    padded = np.pad(image, pad, mode="edge")
    csum = np.cumsum(padded, axis=axis, dtype=np.float32)
    zero = np.zeros_like(np.take(csum, [0], axis=axis))
    csum = np.concatenate([zero, csum], axis=axis)
    n = image.shape[axis]
    width = 2 * radius + 1
    return (np.take(csum, np.arange(width, width + n), axis=axis) - np.take(csum, np.arange(n), axis=axis)) / width


def camera(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Random photometric changes of an ``H x W x 3 uint8`` RGB image (same shape and dtype)."""
    out = rgb.astype(np.float32) / 255.0
    if rng.random() < P_PHOTOMETRIC:
        out = out * rng.uniform(0.6, 1.4)  # exposure
        mean = out.mean()
        out = (out - mean) * rng.uniform(0.7, 1.3) + mean  # contrast
        out = out * rng.uniform(0.85, 1.15, size=3).astype(np.float32)  # white balance
        gray = out.mean(axis=2, keepdims=True)
        out = gray + (out - gray) * rng.uniform(0.6, 1.4)  # saturation
        out = np.clip(out, 0.0, 1.0) ** rng.uniform(0.75, 1.35)  # gamma
    if rng.random() < P_BLUR:
        radius = int(rng.integers(1, 3))
        if rng.random() < 0.5:  # horizontal motion blur
            out = _box_blur_rows(out, radius, axis=1)
        else:  # defocus, separable box
            out = _box_blur_rows(_box_blur_rows(out, 1, axis=0), 1, axis=1)
    if rng.random() < P_NOISE:
        sigma = rng.uniform(0.005, 0.04)
        out = out + rng.normal(0.0, sigma, size=out.shape).astype(np.float32) * np.sqrt(np.clip(out, 0.05, 1.0))
    result = np.clip(out * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if rng.random() < P_JPEG:
        result = io.decode_rgb(io.encode_rgb_jpeg(result, int(rng.integers(35, 90))), "<augment>")
    return result


def lidar(sparse_m: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Random density changes and range noise of an ``H x W`` sparse depth map (0 = none)."""
    if rng.random() >= P_LIDAR:
        return sparse_m
    out = sparse_m.copy()
    valid = out > 0
    keep = rng.random(out.shape) >= rng.uniform(0.0, MAX_DROPOUT)
    rows = np.flatnonzero(valid.any(axis=1))
    if rows.size and rng.random() < 0.5:
        # scan lines are near-horizontal bands of a few pixels; drop a random subset of bands
        band = int(rng.integers(2, 5))
        bands = rows // band
        dropped = rng.random(bands.max() + 1) < rng.uniform(0.0, MAX_LINE_DROP)
        keep[rows[dropped[bands]]] = False
    out[~keep] = 0.0
    kept = out > 0
    out[kept] = np.maximum(out[kept] + rng.normal(0.0, RANGE_NOISE_M, size=int(kept.sum())).astype(np.float32), 1e-2)
    return out


def fourier_style(rgb: np.ndarray, style: np.ndarray, beta: float) -> np.ndarray:
    """``rgb`` with the low-frequency Fourier amplitude of ``style`` (same shape, uint8).

    Per colour channel, the amplitude inside the centred ``(2b + 1) x (2b + 1)`` window of the
    shifted spectrum, ``b = floor(beta * min(H, W))``, is taken from ``style``; every phase and
    the other amplitudes stay ``rgb``'s, so edges and shapes are kept while global colour,
    brightness and shading gradients move towards the photo's. ``beta = 0`` swaps only the
    mean colour (the DC term).
    """
    if rgb.shape != style.shape:
        raise ValueError(f"fourier_style: image {rgb.shape} and style {style.shape} differ in shape")
    height, width = rgb.shape[:2]
    b = int(np.floor(beta * min(height, width)))
    src = np.fft.fftshift(np.fft.fft2(rgb.astype(np.float32), axes=(0, 1)), axes=(0, 1))
    tgt = np.fft.fftshift(np.fft.fft2(style.astype(np.float32), axes=(0, 1)), axes=(0, 1))
    cy, cx = height // 2, width // 2
    window = (slice(cy - b, cy + b + 1), slice(cx - b, cx + b + 1))
    amplitude = np.abs(src)
    amplitude[window] = np.abs(tgt[window])
    mixed = amplitude * np.exp(1j * np.angle(src))
    out = np.fft.ifft2(np.fft.ifftshift(mixed, axes=(0, 1)), axes=(0, 1)).real
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


class StylePhotos:
    """Real photographs (a folder of PNG / JPEG files) to take appearance statistics from.

    Every photo's header is checked when the folder is listed (cheap: no pixels decoded), so an
    unreadable or tiny photo is found before training; photos are decoded lazily, once per
    process, at most :data:`STYLE_PHOTO_MAX_WIDTH` wide; :meth:`crop` gives a random crop with
    the requested aspect ratio, resized to that shape.

    Args:
        on_bad: called with a :class:`DataError` naming each bad photo; it raises to stop (the
            default) or returns to skip the photo (e.g. a warning under ``on_bad_file: skip``).
        contrast_std: the model's ``rgb_contrast_std``; each photo is brought to that contrast
            (:func:`depthcli.transforms.normalize_contrast`) as the images SG sees are.

    Raises:
        DataError: no folder, no photos, none usable, or (from ``on_bad``) a bad photo.
    """

    def __init__(self, folder: str | Path, on_bad: Callable[[DataError], None] | None = None,
                 contrast_std: float = 0.0):
        folder = Path(folder)
        self.contrast_std = contrast_std  # the model's rgb_contrast_std: photos at the contrast SG sees
        if not folder.is_dir():
            raise DataError(f"{folder}: style photo folder not found; give a folder of real PNG / JPEG photos")
        self.on_bad = on_bad or _stop
        paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in PHOTO_SUFFIXES)
        if not paths:
            raise DataError(f"{folder}: no PNG or JPEG photos in the style photo folder")
        self.paths = [path for path in paths if self._usable(path)]
        if not self.paths:
            raise DataError(f"{folder}: none of its {len(paths)} style photos can be used")
        self._cache: dict[int, np.ndarray | None] = {}

    def _usable(self, path: Path) -> bool:
        size = io.image_size(path)
        if size is None:
            problem = "not a readable image (corrupt, or not PNG / JPEG)"
        elif min(size) < STYLE_PHOTO_MIN_SIDE:
            problem = f"{size[0]} x {size[1]} px; a style photo needs at least {STYLE_PHOTO_MIN_SIDE} px a side"
        else:
            return True
        self.on_bad(DataError(f"{path}: style photo is {problem}; remove it"))
        return False

    def __len__(self) -> int:
        return len(self.paths)

    def photo(self, index: int) -> np.ndarray | None:
        """Photo ``index`` (``H x W x 3 uint8``), or None when it proved unreadable and is skipped."""
        if index not in self._cache:
            try:
                image = io.read_rgb(self.paths[index])
            except InputError as exc:  # e.g. a body cut short behind a good header
                self.on_bad(DataError(f"{exc} (a style photo)"))
                image = None
            if image is not None:
                image = normalize_contrast(image, self.contrast_std)
            if image is not None and STYLE_PHOTO_MAX_WIDTH < image.shape[1]:
                scale = STYLE_PHOTO_MAX_WIDTH / image.shape[1]
                image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            self._cache[index] = image
        return self._cache[index]

    def crop(self, shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
        """A random crop of a random photo with ``shape``'s aspect ratio, resized to ``shape``.

        Raises:
            DataError: no photo could be decoded.
        """
        for _ in range(4 * len(self.paths)):
            image = self.photo(int(rng.integers(len(self.paths))))
            if image is not None:
                break
        else:
            raise DataError(f"{self.paths[0].parent}: no style photo there could be decoded")
        height, width = shape
        ph, pw = image.shape[:2]
        cw = min(pw, ph * width / height) * rng.uniform(0.6, 1.0)
        ch = cw * height / width
        top = rng.uniform(0, ph - ch)
        left = rng.uniform(0, pw - cw)
        window = image[int(top):int(top + ch), int(left):int(left + cw)]
        if not window.size:  # a photo a few pixels high after the resize: take it whole
            window = image
        return cv2.resize(window, (width, height), interpolation=cv2.INTER_AREA)


def _stop(error: DataError) -> None:
    raise error


def real_style(rgb: np.ndarray, photos: StylePhotos, rng: np.random.Generator) -> np.ndarray:
    """:func:`fourier_style` towards a random crop of a random real photo, with a random beta."""
    style = photos.crop(rgb.shape[:2], rng)
    return fourier_style(rgb, style, float(rng.uniform(*STYLE_BETA)))


def photo_detail(rgb: np.ndarray, photos: StylePhotos, rng: np.random.Generator) -> np.ndarray:
    """``rgb`` modulated by the high-pass luminance of a random real photo crop (same shape, uint8).

    ``rgb * (1 + s * d)``, where ``d`` is the photo's grey level minus its Gaussian blur (sigma
    drawn from :data:`DETAIL_SIGMA_PX`), in units of its standard deviation and soft-clipped
    (``1.5 tanh(d / 1.5)``, so the photo's own edges do not stand out), and ``s`` is drawn from
    :data:`DETAIL_STRENGTH`. Colours and shapes stay the synthetic image's; fine texture appears
    at every distance.
    """
    grey = cv2.cvtColor(photos.crop(rgb.shape[:2], rng), cv2.COLOR_RGB2GRAY).astype(np.float32)
    detail = grey - cv2.GaussianBlur(grey, (0, 0), float(rng.uniform(*DETAIL_SIGMA_PX)))
    detail = detail / (detail.std() + 1e-3)
    detail = 1.5 * np.tanh(detail / 1.5)  # soft-clipped: grain stays, the photo's strong edges fade
    out = rgb.astype(np.float32) * (1.0 + float(rng.uniform(*DETAIL_STRENGTH)) * detail[..., None])
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)
