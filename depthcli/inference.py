"""The inference wrapper: owns device, precision, batching and padding to the network stride.

The model stays a pure ``nn.Module``; this module prepares it for fast inference once at load
(BatchNorm folded into the convolutions, channels_last memory layout, the chosen precision)
and runs it under ``torch.inference_mode``.
"""

from __future__ import annotations

import contextlib
import os
import warnings
from collections import defaultdict
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from torch import nn

from .config import ModelConfig
from .errors import DepthmtError
from .fills import (COARSE_RING_ROWS, COLUMN_BRACKET_ROWS, chosen_fill, classical_fills, column_bracket,
                    close_rings, looks_like_scan, whole_rings)
from .framing import Framing
from .imgproc import resize_depth, resize_rgb
from .inputs import as_arrays, as_rgb, as_sparse
from .intrinsics import canonical_scale
from .models import ConvBNAct, DepthModel
from .road import at_height, check_camera_height
from .road import road_ceiling as cap_by_road
from .sensors import CAMERA_HEIGHT_M, KITTI_CY, KITTI_FY
from .transforms import crop_to, depth_to_tensor, normalize_contrast, pad_to_stride, rgb_to_tensor, tensor_to_depth
from .weights import ProgressFn, ResolvedWeights, load_resolved

PRECISIONS = ("auto", "fp32", "bf16", "fp16")
_DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}


def pick_device(device: str | torch.device | None = "auto") -> torch.device:
    """``auto`` -> CUDA if available, else Apple MPS, else CPU. Refuses unavailable devices."""
    name = str(device or "auto")
    if name == "auto":
        if torch.cuda.is_available():
            return torch.device("cuda")
        if getattr(torch.backends, "mps", None) is not None and torch.backends.mps.is_available():
            return torch.device("mps")
        return torch.device("cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise DepthmtError(f"device '{name}' requested but CUDA is not available here; use --device cpu")
    if name == "mps" and not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
        raise DepthmtError("device 'mps' requested but Apple MPS is not available here; use --device cpu")
    try:
        return torch.device(name)
    except RuntimeError:
        raise DepthmtError(f"unknown device '{name}'; use auto, cpu, cuda, cuda:N or mps") from None


def cpu_has_native_bf16() -> bool:
    """True when the CPU has bf16 matrix instructions (AVX512-BF16 or AMX-BF16)."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return " avx512_bf16" in flags or " amx_bf16" in flags


def pick_precision(precision: str, device: torch.device) -> torch.dtype:
    """Resolve ``auto|fp32|bf16|fp16`` for a device. fp16 is refused on CPU.

    bf16 asked for on a CPU without bf16 instructions runs (same answers as where it is
    native), with a warning: torch emulates it there, hundreds of times slower than fp32.
    """
    if precision not in PRECISIONS:
        raise DepthmtError(f"unknown precision '{precision}'; use one of {', '.join(PRECISIONS)}")
    if precision == "fp16" and device.type == "cpu":
        raise DepthmtError("fp16 is not supported on CPU (slow and inaccurate there); use --precision bf16 or fp32")
    if precision == "bf16" and device.type == "cpu" and not cpu_has_native_bf16():
        warnings.warn("this CPU has no native bf16 (no AVX512-BF16 / AMX): bf16 is emulated and far slower "
                      "than fp32; --precision auto or fp32 is the fast choice here", RuntimeWarning, stacklevel=2)
    if precision == "auto":
        if device.type == "cuda":
            return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float32
        if device.type == "cpu" and cpu_has_native_bf16():
            return torch.bfloat16
        return torch.float32
    return _DTYPES[precision]


def fold_batchnorm(model: nn.Module) -> nn.Module:
    """Fold every eval-mode BatchNorm of a :class:`ConvBNAct` into its convolution (in place)."""
    for module in model.modules():
        if isinstance(module, ConvBNAct) and isinstance(module[1], nn.BatchNorm2d):
            module[0] = torch.nn.utils.fusion.fuse_conv_bn_eval(module[0], module[1])
            module[1] = nn.Identity()
    return model


class DepthPredictor:
    """A loaded model ready for numpy in, numpy out.

    Args:
        model: a :class:`DepthModel` (its weights are not modified; a prepared copy is kept).
        device: ``auto``, ``cpu``, ``cuda[:N]`` or ``mps``.
        precision: ``auto`` (default: bf16 where the hardware has it natively, else fp32),
            ``fp32``, ``bf16`` or ``fp16`` (GPU only).
        compile: run the networks through ``torch.compile``; if compiling fails, warn once and
            run eagerly (same results).

    The predictor leaves torch's process-wide thread count alone; a program that owns the
    process (the CLI) may widen it with :func:`all_cores`.
    """

    def __init__(self, model: DepthModel, device: str | torch.device = "auto", precision: str = "auto",
                 source: ResolvedWeights | None = None, compile: bool = False):
        self.device = pick_device(device)
        self.dtype = pick_precision(precision, self.device)
        self.config: ModelConfig = model.config
        self.source = source
        prepared = fold_batchnorm(_copy_eval(model))
        self.model = prepared.to(self.device, dtype=self.dtype, memory_format=torch.channels_last)
        self._estimate = self.model.estimate
        self._complete = self.model.complete if self.model.can_complete else None
        self.compiled = bool(compile)
        if compile:
            self._estimate = _CompiledOrEager(self.model.estimate, self)
            if self._complete is not None:
                self._complete = _CompiledOrEager(self.model.complete, self)

    @property
    def can_complete(self) -> bool:
        return self.model.can_complete

    def _run(self, fn, batch: torch.Tensor, pad_mode: str) -> list[np.ndarray]:
        padded, size = pad_to_stride(batch, self.config.stride, pad_mode)
        padded = padded.to(self.device, dtype=self.dtype, non_blocking=True)
        padded = padded.contiguous(memory_format=torch.channels_last)
        with torch.inference_mode():
            out = crop_to(fn(padded), size)
        return tensor_to_depth(out)

    def _batched(self, items: Sequence[np.ndarray], batch_size: int, to_tensor, fn, pad_mode: str) -> list[np.ndarray]:
        if batch_size < 1:
            raise DepthmtError(f"batch_size must be >= 1, got {batch_size}")
        by_size: dict[tuple[int, int], list[int]] = defaultdict(list)
        for index, item in enumerate(items):
            by_size[item.shape[:2]].append(index)
        results: list[np.ndarray | None] = [None] * len(items)
        for indices in by_size.values():
            for start in range(0, len(indices), batch_size):
                chunk = indices[start : start + batch_size]
                outs = self._run(fn, to_tensor([items[i] for i in chunk]), pad_mode)
                for i, out in zip(chunk, outs):
                    results[i] = out
        return results  # type: ignore[return-value]

    def estimate(self, rgbs, batch_size: int = 4,
                 fx: float | Sequence[float | None] | None = None,
                 cy: float | Sequence[float | None] | None = None,
                 camera_height: float = CAMERA_HEIGHT_M, road_ceiling: bool = True):
        """Monocular depth. ``rgbs``: a list of images (sizes may differ), each an ``H x W x 3 uint8`` RGB
        array, a PIL image or a path (:func:`depthcli.inputs.as_rgb`); or one such image.

        Args:
            fx: the camera's focal length in pixels (one for all, or one per image; None =
                KITTI's). Each image is resized to KITTI's focal length before the networks
                and its depth map resized back (:mod:`depthcli.intrinsics`), and shown to them
                as KITTI's camera frames a scene (:mod:`depthcli.framing`).
            cy: the principal point's row in pixels, for images with ``fx`` (one for all, or
                one per image; None = the image centre, ``(H - 1) / 2``).
            camera_height: the camera's height above the road in metres (KITTI's: 1.65): the
                networks' depths are scaled by ``camera_height / 1.65`` (:func:`depthcli.road.at_height`).
            road_ceiling: cap the depth below the horizon at 1.1 x a flat road's for that
                height (:func:`depthcli.road.road_ceiling`), with ``fx`` and ``cy``; without
                ``fx``, for images of KITTI's height (370-376 rows) with KITTI's camera, and
                not at all for others (their horizon is unknown). KITTI's height without the
                ceiling gives the networks' answer as it is.

        Returns:
            One ``H x W float32`` metre map per input, each in (0, max_depth_m] (one map for one image).

        Raises:
            InputError: an unreadable or malformed image, a focal length that is not positive or
                maps to an unusable size, or a camera height no car has.
        """
        camera_height = check_camera_height(camera_height, "camera_height")  # before reading any input
        single, rgbs = as_arrays(rgbs, as_rgb)
        focals, rows = _per_image(fx, len(rgbs), "focal lengths"), _per_image(cy, len(rgbs), "principal points")
        crops: list[np.ndarray] = []
        plans: list[tuple[Framing | None, int, int]] = []  # per image: framing, first crop, crop count
        for rgb, focal, row in zip(rgbs, focals, rows):
            scale = canonical_scale(focal)
            seen = normalize_contrast(rgb, self.config.rgb_contrast_std)
            canonical = seen if scale == 1.0 else resize_rgb(seen, scale)
            framing = None
            if focal is not None:
                row = (rgb.shape[0] - 1) / 2 if row is None else float(row)
                framing = Framing.after_resize(row, rgb.shape[0], canonical.shape[0])
            framed = framing is not None and framing.needed
            parts = framing.crops(canonical) if framed else [canonical]
            plans.append((framing if framed else None, len(crops), len(parts)))
            crops += parts
        outs = self._batched(crops, batch_size, rgb_to_tensor, self._estimate, "replicate")
        results = []
        for rgb, focal, row, (framing, first, count) in zip(rgbs, focals, rows, plans):
            out = framing.compose(outs[first:first + count]) if framing is not None else outs[first]
            out = out if out.shape == rgb.shape[:2] else resize_depth(out, rgb.shape[:2])
            out = at_height(out, camera_height, self.config.max_depth_m)
            camera = _camera(rgb.shape[0], focal, row) if road_ceiling else None
            if camera is not None:
                out = cap_by_road(out, *camera, camera_height)
            results.append(out)
        return results[0] if single else results

    def complete(self, sparses, batch_size: int = 4, keep_input: bool = True, bracket: bool | None = None):
        """Depth completion. ``sparses``: a list of sparse depth maps, each ``H x W float32`` metres (0 = no
        measurement), a 16-bit PIL image or a KITTI depth PNG / ``.npy`` path
        (:func:`depthcli.inputs.as_sparse`); or one such map, answered with one.

        Args:
            keep_input: the output holds the measured depth wherever the input has a return
                (a return is a measurement; DG's answer there is an estimate of it). False
                returns DG's own output everywhere.
            bracket: the rows' own fills instead of DG's answer where they are surer
                (:func:`depthcli.fills.classical_fills`): between two returns of a row at most 32 px
                apart that agree within 10 %, their linear fill; and where the input is a random
                subset of a scan (:func:`depthcli.fills.thinned_rings`), within 4 px of returns of
                the row that agree within 10 %, their mean; on depth denser than a scan, DG's
                learned choice among that and six classical fills where DG has one
                (:class:`depthcli.models.FillChoice`), else the per-pixel median of that, a
                row/column linear fill and the nearest return (:func:`depthcli.fills.median_fill`).
                Better where the input is a
                random subset of denser depth, worse on raw LiDAR scans (docs/evaluation.md).
                None (the default): on for each map whose returns do not lie as a raw scan's
                rings do (:func:`depthcli.fills.looks_like_scan`). On a raw scan, unless False:
                :func:`depthcli.fills.column_bracket` (DG's answer held between the scan lines
                above and below, their column's line fill where they agree). False: DG's answer.
        """
        if not self.can_complete:
            raise DepthmtError("these weights are a single-network (SN) model: they can estimate but not complete")
        single, sparses = as_arrays(sparses, as_sparse)
        outs = self._batched(sparses, batch_size, depth_to_tensor, self._complete, "zeros")
        if bracket is not False:
            dg = self.model.dg
            choices = dg.choice, dg.ring_choice, dg.coarse_choice, dg.fine_choice
            median = self.model.config.dg_choice_median
            outs = [_filled(sparse_t, out, bool(bracket), *choices, choice_median=median)
                    for sparse_t, out in zip(map(_as_map, sparses), outs)]
        if keep_input:
            outs = [np.where(sparse > 0, sparse, out).astype(np.float32) for sparse, out in zip(sparses, outs)]
        return outs[0] if single else outs


#: rows of KITTI's colour images (its raw drives' 370-376): without ``fx`` an image this tall is taken as KITTI's
KITTI_ROWS = range(370, 377)


def _as_map(depth: np.ndarray) -> torch.Tensor:
    """One ``H x W`` map as a ``1 x 1 x H x W`` float32 tensor (a copy: the caller's array stays untouched)."""
    return torch.tensor(depth, dtype=torch.float32)[None, None]


def _filled(sparse: torch.Tensor, dense: np.ndarray, bracket: bool, choice: nn.Module | None = None,
            ring_choice: nn.Module | None = None, coarse_choice: nn.Module | None = None,
            fine_choice: nn.Module | None = None, choice_median: float = 0.0) -> np.ndarray:
    """One map's completion (``sparse`` from :func:`_as_map`) with the fills ``complete`` puts on it:
    :func:`depthcli.fills.classical_fills` (with DG's learned fill choices,
    :class:`~depthcli.models.FillChoice`, where it has them) if ``bracket`` or the map neither
    :func:`~depthcli.fills.looks_like_scan` nor is :func:`~depthcli.fills.fine_rings`; then
    :func:`depthcli.fills.column_bracket` on a scan's whole rings (:func:`~depthcli.fills.whole_rings`),
    reaching further on the others (:data:`~depthcli.fills.COARSE_RING_ROWS`), and on those DG's
    coarse-ring choice, on fine rings its fine-ring choice, where it has them (the
    eager counterpart of :func:`depthcli.fills.completion_fills`).
    ``choice_median``: the median fill's share beside DG's denser-depth choice (``ModelConfig.dg_choice_median``)."""
    weights = [None if c is None else [w.detach() for w in c.weight_list()]
               for c in (choice, ring_choice, coarse_choice, fine_choice)]
    sparse = sparse.to(next((given[0].device for given in weights if given is not None), sparse.device))
    with torch.inference_mode():
        out = _as_map(dense).to(sparse.device)
        rings = bool(whole_rings(sparse)[0])
        fine = rings and bool(close_rings(sparse)[0])  # fine_rings, whole_rings computed once
        scan = fine or bool(looks_like_scan(sparse)[0])
        if bracket or not scan:
            out = classical_fills(sparse, out, skip_unused=True, choice=weights[0], ring_choice=weights[1],
                                  choice_median=choice_median)
        if rings:
            out = column_bracket(sparse, out, rows=COLUMN_BRACKET_ROWS if scan else COARSE_RING_ROWS)
            chosen = weights[3] if fine else weights[2] if not scan else None
            if chosen is not None:
                out = chosen_fill(sparse, out, chosen)
    return out[0, 0].cpu().numpy()


def _camera(height: int, fx: float | None, cy: float | None) -> tuple[float, float] | None:
    """Focal length and principal point row of an image as :meth:`DepthPredictor.estimate` takes it:
    with ``fx``, square pixels and ``cy`` (None: the image centre); without, KITTI's camera for
    an image of KITTI's height, else None (the horizon is unknown)."""
    if fx is None:
        return (KITTI_FY, KITTI_CY) if height in KITTI_ROWS else None
    return float(fx), (height - 1) / 2 if cy is None else float(cy)


def _per_image(value, count: int, what: str) -> list:
    """One value for all ``count`` images, or a list of one per image."""
    values = list(value) if isinstance(value, (list, tuple)) else [value] * count
    if len(values) != count:
        raise DepthmtError(f"got {len(values)} {what} for {count} images")
    return values


def _usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def use_all_cores() -> int:
    """Let torch use every core this process may run on, unless ``OMP_NUM_THREADS`` is set.

    torch's default already follows the core count on most machines, but not inside some
    containers and cgroups. Process-wide and not undone: for scripts that own the process
    (benchmarks); code that returns to a caller uses :func:`all_cores`.

    Returns:
        The number of intra-op threads now in use.
    """
    if not os.environ.get("OMP_NUM_THREADS") and torch.get_num_threads() != _usable_cores():
        torch.set_num_threads(_usable_cores())
    return torch.get_num_threads()


#: glibc's mallopt parameters, and the values :func:`reuse_freed_memory` sets
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_MMAP_THRESHOLD_MAX = 32 * 1024 * 1024  # glibc's ceiling for M_MMAP_THRESHOLD on 64-bit
_TRIM_THRESHOLD = 1 << 30


def reuse_freed_memory() -> bool:
    """Keep the memory torch frees for its next tensors instead of giving it back to the system.

    glibc serves blocks above an adaptive threshold (at most 32 MiB) with fresh ``mmap`` pages and
    unmaps them on free, so each call of the networks page-faults its feature maps in anew
    (measured: ~20000 faults, ~80 MiB, per 375 x 1242 call, 12-17 % of its time). This makes
    glibc serve blocks up to 32 MiB from its heap and keep up to 1 GiB of freed heap memory: after
    the first calls of a size (one to three), no page faults. Process-wide and not undone, so only for
    programs that own the process (the CLI, benchmarks, your own batch script); importing or
    calling depthcli never does it on its own. The process keeps its peak memory until it exits.

    Returns:
        True if applied (glibc), False elsewhere (no change).
    """
    import ctypes
    import platform

    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_MAX) and mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD))


@contextlib.contextmanager
def all_cores():
    """Within the block, :func:`use_all_cores`; torch's previous thread count is restored on exit."""
    before = torch.get_num_threads()
    try:
        yield use_all_cores()
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)


class _CompiledOrEager:
    """``torch.compile(fn)``, falling back to ``fn`` with one warning if compiling fails.

    Compilation happens lazily at the first call (and again for new input sizes), so the
    fallback has to sit at call time, not at construction.
    """

    def __init__(self, fn, owner: "DepthPredictor"):
        self.eager = fn
        self.owner = owner
        try:
            self.fn = torch.compile(fn, dynamic=None)
        except Exception as exc:  # e.g. unsupported Python version
            self._fall_back(exc)

    def _fall_back(self, exc: Exception) -> None:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:160]
        warnings.warn(f"torch.compile failed, running without it ({type(exc).__name__}: {first})",
                      RuntimeWarning, stacklevel=3)
        self.fn = self.eager
        self.owner.compiled = False

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        if self.fn is self.eager:
            return self.eager(x)
        try:
            return self.fn(x)
        except Exception as exc:  # inductor / C++ compiler errors surface here
            self._fall_back(exc)
            return self.eager(x)


def _copy_eval(model: DepthModel) -> DepthModel:
    copy = DepthModel(model.config)
    copy.load_state_dict(model.state_dict())
    return copy.eval()


def build_model(config: ModelConfig, state: dict, where: str = "checkpoint") -> DepthModel:
    """Rebuild a :class:`DepthModel` from a config and a state dict (strict: every key must match)."""
    model = DepthModel(config)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()[0] if str(exc) else "mismatch"
        raise DepthmtError(f"{where}: weights do not match their config ({first})") from None
    return model.eval()


def load_model(weights: str | os.PathLike | None = None, device: str = "auto", precision: str = "auto",
               progress: ProgressFn | None = None, compile: bool = False) -> DepthPredictor:
    """Resolve and verify weights (manifest name, path or the default), and load them.

    ``precision`` and ``compile`` are as for :class:`DepthPredictor`.

    Returns:
        A :class:`DepthPredictor` with ``estimate`` and ``complete``.

    Raises:
        WeightsError: the weights are missing, fail their sha256, or are unsafe.
    """
    config, state, resolved = load_resolved(weights, progress=progress)
    return DepthPredictor(build_model(config, state, str(resolved.path)), device, precision, resolved, compile)
