"""What the Python API takes as an image or a depth map: arrays, PIL images, paths, or lists of these.

``file -> array``: each converter returns a validated array (``H x W x 3 uint8`` RGB, ``H x W float32``
metres) or raises :class:`~depthcli.errors.InputError` in one line naming the input. Used by
:mod:`depthcli.api`, the CLI and :class:`~depthcli.inference.DepthPredictor` alike.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable

import numpy as np

from . import io
from .errors import InputError
from .transforms import check_rgb, check_sparse


def _is_pil(item: Any) -> bool:
    return type(item).__module__.startswith("PIL.") and hasattr(item, "mode")


def as_rgb(item: Any, name: str = "<input>", max_pixels: int | None = None) -> np.ndarray:
    """Array, PIL image or path -> validated ``H x W x 3 uint8`` RGB."""
    if isinstance(item, (str, os.PathLike)):
        return io.read_rgb(item, max_pixels)
    if _is_pil(item):
        return io.rgb_from_pil(item)
    if isinstance(item, np.ndarray):
        return check_rgb(item, name)
    raise InputError(f"{name}: expected a numpy array, PIL image or path, got {type(item).__name__}")


def as_sparse(item: Any, name: str = "<input>", max_pixels: int | None = None) -> np.ndarray:
    """Array (metres), PIL 16-bit image (KITTI encoding), ``.png``/``.npy`` path -> ``H x W`` metres."""
    if isinstance(item, (str, os.PathLike)):
        path = Path(item)
        if path.suffix.lower() == ".npy":
            return check_sparse(io.read_npy_depth(path), str(path))
        return io.read_kitti_depth(path, max_pixels)
    if _is_pil(item):
        if not item.mode.startswith("I"):
            raise InputError(f"{name}: PIL image mode {item.mode!r} is not 16-bit depth (expected 'I;16')")
        return check_sparse(np.asarray(item).astype(np.float32) / io.KITTI_DEPTH_SCALE, name)
    if isinstance(item, np.ndarray):
        return check_sparse(item, name)
    raise InputError(f"{name}: expected a numpy array, PIL image or path, got {type(item).__name__}")


def as_arrays(inputs: Any, convert: Callable[..., np.ndarray]) -> tuple[bool, list[np.ndarray]]:
    """``(single, arrays)``: one input or a list / tuple of them, each through ``convert`` (:func:`as_rgb`
    or :func:`as_sparse`); ``single`` says whether the caller gave one, to answer it with one."""
    single = not isinstance(inputs, (list, tuple))
    items = [inputs] if single else list(inputs)
    return single, [convert(item, "input" if single else f"input {i}") for i, item in enumerate(items)]
