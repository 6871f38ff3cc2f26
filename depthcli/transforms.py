"""numpy <-> tensor, input validation and padding to the network stride.

Arrays at the edges (``H x W x 3 uint8`` RGB, ``H x W float32`` metres), tensors in the
middle (``B x 3 x H x W`` float in [0, 1], ``B x 1 x H x W`` metres).
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from .errors import InputError

#: :func:`normalize_contrast`'s grey level: the mean of R, G and B
GREY_WEIGHTS = np.full((1, 3), 1.0 / 3.0, np.float32)


def check_rgb(rgb: np.ndarray, name: str = "<array>") -> np.ndarray:
    """Validate an RGB array: ``H x W x 3`` uint8, or float in [0, 1] (converted to uint8).

    Raises:
        InputError: wrong shape, or non-finite / out-of-range float values.
    """
    rgb = np.asarray(rgb)
    if rgb.ndim == 2:
        rgb = np.repeat(rgb[:, :, None], 3, axis=2)
    if rgb.ndim != 3 or rgb.shape[2] not in (3, 4):
        raise InputError(f"{name}: expected an H x W x 3 RGB array, got shape {rgb.shape}")
    rgb = rgb[:, :, :3]
    if rgb.shape[0] < 1 or rgb.shape[1] < 1:
        raise InputError(f"{name}: empty image of shape {rgb.shape}")
    if rgb.dtype == np.uint8:
        return rgb
    if np.issubdtype(rgb.dtype, np.floating):
        if not np.isfinite(rgb).all():
            raise InputError(f"{name}: RGB array contains NaN or inf")
        if rgb.min() < 0 or rgb.max() > 1:
            raise InputError(f"{name}: float RGB must lie in [0, 1] (or pass uint8 0..255)")
        return np.rint(rgb * 255).astype(np.uint8)
    raise InputError(f"{name}: RGB array must be uint8 or float in [0, 1], got {rgb.dtype}")


def check_sparse(sparse_m: np.ndarray, name: str = "<array>") -> np.ndarray:
    """Validate a sparse depth array: ``H x W`` metres, 0 = no measurement.

    Raises:
        InputError: wrong shape, NaN / inf, or negative depths.
    """
    sparse_m = np.asarray(sparse_m)
    if sparse_m.ndim == 3 and sparse_m.shape[2] == 1:
        sparse_m = sparse_m[:, :, 0]
    if sparse_m.ndim != 2:
        raise InputError(f"{name}: expected an H x W depth array in metres, got shape {sparse_m.shape}")
    if not (np.issubdtype(sparse_m.dtype, np.floating) or np.issubdtype(sparse_m.dtype, np.integer)):
        raise InputError(f"{name}: depth array must be numeric, got {sparse_m.dtype}")
    sparse_m = sparse_m.astype(np.float32, copy=False)
    if not np.isfinite(sparse_m).all():
        raise InputError(f"{name}: depth contains NaN or inf; mark missing measurements with 0")
    if (sparse_m < 0).any():
        raise InputError(f"{name}: depth contains negative values; depths are metres >= 0, 0 = missing")
    return sparse_m


def normalize_contrast(rgb: np.ndarray, std: float) -> np.ndarray:
    """``H x W x 3 uint8`` RGB with its grey level's standard deviation scaled to ``std`` about its mean.

    One gain per image, the same for the three channels, so hue, brightness and every edge stay;
    only the global contrast changes. Real car cameras give grey-level deviations of 60-85 (of 255)
    where the renderer's images have ~50 (docs/training.md, "Contrast"): a model with
    ``ModelConfig.rgb_contrast_std`` sees every image, synthetic or real, in training and in
    inference, at that one contrast. ``std`` 0 (the field's "off") and an image of one grey level
    (deviation < 1) return ``rgb`` as it is.
    """
    if not std:
        return rgb
    grey = cv2.transform(rgb, GREY_WEIGHTS)  # the mean of the three channels, rounded (uint8)
    mean, deviation = (float(v[0, 0]) for v in cv2.meanStdDev(grey))
    if deviation < 1.0:
        return rgb
    levels = np.arange(256, dtype=np.float32)
    lut = np.clip((levels - mean) * (std / deviation) + mean + 0.5, 0, 255).astype(np.uint8)
    return cv2.LUT(np.ascontiguousarray(rgb), lut)


def normalize_contrast_tensor(rgb: torch.Tensor, std: float) -> torch.Tensor:
    """:func:`normalize_contrast` of ``B x 3 x H x W`` RGB in [0, 1], per image, rounded to 1/255 as
    the uint8 version is (inside exported graphs, whose input is the whole image)."""
    grey = rgb.mean(dim=1, keepdim=True) * 255.0
    mean = grey.mean(dim=(2, 3), keepdim=True)
    deviation = grey.std(dim=(2, 3), keepdim=True, unbiased=False)
    gain = torch.where(deviation < 1.0, torch.ones_like(deviation), std / deviation.clamp(min=1.0))
    return torch.floor(((rgb * 255.0 - mean) * gain + mean + 0.5).clamp(0.0, 255.0)) / 255.0


def rgb_to_tensor(batch: list[np.ndarray]) -> torch.Tensor:
    """List of equal-size ``H x W x 3 uint8`` -> ``B x 3 x H x W`` float32 in [0, 1]."""
    stacked = torch.from_numpy(np.stack(batch))  # B x H x W x 3 uint8
    return stacked.permute(0, 3, 1, 2).float().div_(255.0)


def depth_to_tensor(batch: list[np.ndarray]) -> torch.Tensor:
    """List of equal-size ``H x W`` float32 metres -> ``B x 1 x H x W`` float32."""
    return torch.from_numpy(np.stack(batch).astype(np.float32, copy=False)).unsqueeze(1)


def tensor_to_depth(depth: torch.Tensor) -> list[np.ndarray]:
    """``B x 1 x H x W`` metres -> list of ``H x W`` float32 arrays."""
    out = depth.detach().float().cpu().numpy()
    return [np.ascontiguousarray(d[0]) for d in out]


def pad_to_stride(x: torch.Tensor, stride: int, mode: str) -> tuple[torch.Tensor, tuple[int, int]]:
    """Pad ``B x C x H x W`` at the bottom and right to multiples of ``stride``.

    Args:
        mode: ``"replicate"`` for images, ``"zeros"`` for sparse depth (0 = no measurement).

    Returns:
        The padded tensor and the original ``(H, W)`` for :func:`crop_to`.
    """
    height, width = x.shape[-2:]
    pad_h = (-height) % stride
    pad_w = (-width) % stride
    if pad_h or pad_w:
        if mode == "zeros":
            x = F.pad(x, (0, pad_w, 0, pad_h))
        else:
            # replicate works for any pad size, also larger than the image itself
            x = F.pad(x, (0, pad_w, 0, pad_h), mode="replicate")
    return x, (height, width)


def crop_to(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Undo :func:`pad_to_stride`."""
    return x[..., : size[0], : size[1]]
