"""Export ``estimate`` / ``complete`` as self-contained graphs (TorchScript or ONNX).

The exported graph takes any height and width: a small wrapper pads the input at the bottom
and right to the network stride inside the graph (edge replicate for RGB, zeros for sparse
depth, exactly as :class:`depthcli.inference.DepthPredictor` does) and crops the output
back. BatchNorm is folded into the convolutions first. Layouts, for both formats:

* ``estimate``: input ``rgb``  ``B x 3 x H x W`` float32 RGB in [0, 1] (whole images: a model
  with ``rgb_contrast_std`` brings each to its contrast inside the graph);
  output ``depth_m`` ``B x 1 x H x W`` float32 metres.
* ``complete``: input ``sparse_m`` ``B x 1 x H x W`` float32 metres, 0 = no measurement;
  output ``depth_m`` as above, holding the measured depth at the input's returns and row
  brackets on inputs that are not raw scans (as ``depthmt complete`` does by default).

ONNX needs the optional packages ``onnx`` (and ``onnxruntime`` to check the result):
``pip install 'depthmt[export]'``.
"""

from __future__ import annotations

import io as _io
import os
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from .errors import DepthmtError
from .inference import _copy_eval, fold_batchnorm
from .fills import completion_fills
from .atomic import atomic_write
from .models import DepthModel
from .transforms import normalize_contrast_tensor

FORMATS = ("torchscript", "onnx")
TASKS = ("estimate", "complete")
ONNX_OPSET = 17
INPUT_NAMES = {"estimate": "rgb", "complete": "sparse_m"}
OUTPUT_NAME = "depth_m"


class PaddedTask(nn.Module):
    """One task of a :class:`DepthModel` for any ``H x W``: pad to the stride, run, crop.

    Args:
        model: the model (used as is: fold BatchNorm before, if wanted).
        task: ``estimate`` (``B x 3 x H x W`` RGB in [0, 1]) or ``complete``
            (``B x 1 x H x W`` sparse metres).

    Raises:
        DepthmtError: ``complete`` asked of a single-network model, or an unknown task.
    """

    def __init__(self, model: DepthModel, task: str):
        super().__init__()
        if task not in TASKS:
            raise DepthmtError(f"unknown task '{task}'; use estimate or complete")
        if task == "complete" and model.dg is None:
            raise DepthmtError("these weights are a single-network (SN) model: they can estimate but not complete")
        nets = [model.dg] if task == "complete" else [model.sg] + ([model.dg] if model.dg is not None else [])
        self.nets = nn.Sequential(*nets)
        # DG's learned fill choices (on depth denser than a scan, on random subsets of one, on coarse rings, on fine rings)
        self.choice = model.dg.choice if task == "complete" else None
        self.choice_median = float(model.config.dg_choice_median)
        self.ring_choice = model.dg.ring_choice if task == "complete" else None
        self.coarse_choice = model.dg.coarse_choice if task == "complete" else None
        self.fine_choice = model.dg.fine_choice if task == "complete" else None
        self.stride = model.config.stride
        self.replicate = task == "estimate"
        self.contrast_std = model.config.rgb_contrast_std if task == "estimate" else 0.0

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        height, width = x.shape[-2], x.shape[-1]
        pad_h = (self.stride - height % self.stride) % self.stride
        pad_w = (self.stride - width % self.stride) % self.stride
        if self.contrast_std:  # as DepthPredictor brings every image to the model's contrast
            x = normalize_contrast_tensor(x, self.contrast_std)
        if self.replicate:
            x = F.pad(x, [0, pad_w, 0, pad_h], mode="replicate")
        else:
            x = F.pad(x, [0, pad_w, 0, pad_h])
        out = self.nets(x)[:, :, :height, :width]
        if not self.replicate:  # complete: the fills and the measured returns, as DepthPredictor
            x = x[:, :, :height, :width]
            choice: list[torch.Tensor] | None = None
            ring_choice: list[torch.Tensor] | None = None
            if self.choice is not None:
                choice = self.choice.weight_list()
            coarse_choice: list[torch.Tensor] | None = None
            if self.ring_choice is not None:
                ring_choice = self.ring_choice.weight_list()
            if self.coarse_choice is not None:
                coarse_choice = self.coarse_choice.weight_list()
            fine_choice: list[torch.Tensor] | None = None
            if self.fine_choice is not None:
                fine_choice = self.fine_choice.weight_list()
            out = torch.where(x > 0, x, completion_fills(x, out, choice, ring_choice, coarse_choice=coarse_choice,
                                                         choice_median=self.choice_median, fine_choice=fine_choice))
        return out


def exportable(model: DepthModel, task: str) -> PaddedTask:
    """A BatchNorm-folded, eval-mode fp32 copy of one task, wrapped in :class:`PaddedTask`."""
    return PaddedTask(fold_batchnorm(_copy_eval(model)).float(), task).eval()


def _example(model: DepthModel, task: str, multiple: bool) -> torch.Tensor:
    """A small input; ``multiple=False`` makes it *not* a multiple of the stride."""
    stride = model.config.stride
    extra = (0, 0) if multiple else (3, 5)
    return torch.rand(1, 3 if task == "estimate" else 1, 2 * stride + extra[0], 3 * stride + extra[1])


def to_torchscript(model: DepthModel, task: str) -> bytes:
    """Serialized TorchScript module of one task (load with ``torch.jit.load``).

    The networks are traced (they have no data-dependent control flow; TorchScript cannot
    compile their ``super()`` calls) and the padding wrapper is scripted around them, so the
    padding stays computed from each input's size.
    """
    wrapper = exportable(model, task)
    with torch.no_grad():
        wrapper.nets = torch.jit.trace(wrapper.nets, _example(model, task, multiple=True))
        scripted = torch.jit.script(wrapper)
    buffer = _io.BytesIO()
    torch.jit.save(scripted, buffer)
    return buffer.getvalue()


def to_onnx(model: DepthModel, task: str, opset: int = ONNX_OPSET) -> bytes:
    """ONNX model bytes of one task, with dynamic batch, height and width.

    Raises:
        DepthmtError: the ``onnx`` package is missing.
    """
    try:
        import onnx  # noqa: F401  (torch's exporter needs it)
    except ImportError:
        raise DepthmtError("ONNX export needs the 'onnx' package: pip install 'depthmt[export]'") from None
    wrapper = exportable(model, task)
    example = _example(model, task, multiple=False)  # so that the padding is in the graph
    name = INPUT_NAMES[task]
    axes = {0: "batch", 2: "height", 3: "width"}
    buffer = _io.BytesIO()
    with torch.no_grad():
        torch.onnx.export(
            wrapper, (example,), buffer, input_names=[name], output_names=[OUTPUT_NAME],
            dynamic_axes={name: axes, OUTPUT_NAME: axes}, opset_version=opset, dynamo=False,
        )
    return buffer.getvalue()


def export(model: DepthModel, task: str, fmt: str, path: str | os.PathLike, overwrite: bool = True) -> Path:
    """Write one task of ``model`` to ``path`` as ``torchscript`` or ``onnx`` (atomically).

    Returns:
        The path written.

    Raises:
        DepthmtError: unknown format or task, missing ``onnx`` package, or ``complete``
            asked of a single-network model.
    """
    if fmt not in FORMATS:
        raise DepthmtError(f"unknown export format '{fmt}'; use {' or '.join(FORMATS)}")
    data = to_torchscript(model, task) if fmt == "torchscript" else to_onnx(model, task)
    path = Path(path)
    atomic_write(path, data, overwrite)
    return path
