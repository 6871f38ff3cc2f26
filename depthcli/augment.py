"""Training augmentations aimed at transfer from synthetic data to real sensors.

All functions are numpy in, numpy out, driven by an explicit ``np.random.Generator`` so that a
training sample stays a pure function of ``(seed, index)`` (exact resume, DDP sharding).

* Camera: exposure / contrast / gamma, white balance, saturation, sensor noise, defocus or
  motion blur, JPEG re-compression: real cameras differ from the renderer in all of these.
* LiDAR: dropout of individual returns, removal of whole scan lines (lower-resolution
  scanners, rain, dark surfaces), and range noise: real scans are never as clean as a
  simulated one and differ in density between sensors.
"""

from __future__ import annotations

import numpy as np

from . import io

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
