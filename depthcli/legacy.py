"""Older checkpoints and configs, read as the current code builds them; and growing one DG into another.

Like timm's ``checkpoint_filter_fn``, :func:`filter_checkpoint` turns a checkpoint written by
an older depthmt into one the current :class:`~depthcli.models.DepthModel` loads strictly. The
weights loader (:func:`depthcli.weights.read_checkpoint`) applies it to every checkpoint it
reads, and the manifest parser applies :func:`filter_model_config` to every entry's config,
so nothing else needs to know what changed:

* config fields of experiments since removed (:data:`REMOVED_MODEL_FIELDS`) are dropped when
  they hold the value at which they changed nothing, and refused in one line otherwise;
* the ``"lines"`` DG design became a snap DG whose snaps are closed (:func:`_closed_snaps`):
  it answers exactly what the lines DG answered; the ``"gate"`` design is refused (no weights
  of it were ever published);
* the snap DG's second head moved into ``dg.head`` (:data:`RENAMED_KEYS`).

:func:`filter_scan_config` does the same for ``depthmt train-dg``'s options (a run folder's
``scan_config.json``, or a checkpoint's ``meta``). Nothing here reads files: tensors and dicts
in, tensors and dicts out. Every function raises :class:`LegacyError` (a ``ValueError``) with one
line that says what cannot be read and why; callers add the file name.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

from .config import DG_INPUTS, ModelConfig

if TYPE_CHECKING:  # only for annotations: importing torch here would slow `depthmt --help`
    from .models import DepthModel

#: ModelConfig fields since removed -> the value at which they changed nothing, and what they were
REMOVED_MODEL_FIELDS: dict[str, tuple[float, str]] = {
    "rgb_lowpass_px": (0.0, "a Gaussian blur of SG's RGB input, measured worse on real photos (docs/training.md)"),
}
#: ScanConfig (``depthmt train-dg``) fields since removed, the same way
REMOVED_SCAN_FIELDS: dict[str, tuple[float, str]] = {
    "choice_weight": (0.0, "a cross-entropy on the snap DG's choice of line fill, measured worse on real scans (docs/training.md)"),
}
#: DG designs since removed -> why; ``"lines"`` is read as a snap DG (:func:`_closed_snaps`)
REMOVED_DG_INPUTS = {
    "gate": "the gated DG (a per-pixel blend of classical fills) was measured worse on real scans and removed",
}
#: old state-dict key prefix -> new one
RENAMED_KEYS = {"dg.snap.": "dg.head.snap."}
#: the snap conv's bias of a closed snap (logit -1e4 after ``models.SNAP_LOGIT_SCALE``): softmax weight exactly 0
CLOSED_SNAP_BIAS = -1000.0


class LegacyError(ValueError):
    """A checkpoint or config uses something this depthmt no longer builds."""


def _drop_neutral(fields: dict[str, Any], removed: dict[str, tuple[float, str]]) -> dict[str, Any]:
    kept = dict(fields)
    for name, (neutral, what) in removed.items():
        if name in kept:
            value = kept.pop(name)
            if value != neutral:
                raise LegacyError(f"{name} {value!r} is no longer supported ({what}); only {neutral} loads: "
                                  f"retrain without it or use the depthmt release that wrote it")
    return kept


def filter_model_config(fields: dict[str, Any]) -> dict[str, Any]:
    """An older checkpoint's or manifest entry's model config as :class:`ModelConfig` reads it.

    Raises:
        LegacyError: a removed field at a value that changed the model, or a removed DG design.
    """
    fields = _drop_neutral(fields, REMOVED_MODEL_FIELDS)
    design = fields.get("dg_input")
    if design in REMOVED_DG_INPUTS:
        raise LegacyError(f"dg_input {design!r}: {REMOVED_DG_INPUTS[design]}; these weights cannot be loaded "
                          f"(DG designs now: {', '.join(DG_INPUTS)})")
    if design == "lines":
        fields["dg_input"] = "snap"
    return fields


def filter_scan_config(fields: dict[str, Any]) -> dict[str, Any]:
    """Older ``depthmt train-dg`` options (:class:`~depthcli.train.scan_config.ScanConfig` fields) as read now.

    Raises:
        LegacyError: a removed option at a value that changed training.
    """
    return _drop_neutral(fields, REMOVED_SCAN_FIELDS)


def _closed_snaps(state: dict[str, Any]) -> dict[str, Any]:
    """A lines DG's state dict as a snap DG's: the snap head added, every snap at weight exactly 0.

    The snap logits are then ``CLOSED_SNAP_BIAS * models.SNAP_LOGIT_SCALE`` against the residual
    answer's 0, so the softmax gives the residual answer weight 1 and the line fills 0: the
    snap DG computes the lines DG's answer bit for bit.
    """
    from .models import LINE_FILLS

    conv = state["dg.head.conv.weight"]
    new = dict(state)
    new["dg.head.snap.weight"] = conv.new_zeros(LINE_FILLS, *conv.shape[1:])
    new["dg.head.snap.bias"] = conv.new_full((LINE_FILLS,), CLOSED_SNAP_BIAS)
    return new


def filter_state_dict(state: dict[str, Any], old_dg_input: str | None = None) -> dict[str, Any]:
    """An older checkpoint's ``model`` section with the current key names (``old_dg_input``: its config's)."""
    renamed = {}
    for key, value in state.items():
        for old, new in RENAMED_KEYS.items():
            if key.startswith(old):
                key = new + key[len(old):]
        renamed[key] = value
    return _closed_snaps(renamed) if old_dg_input == "lines" else renamed


def filter_checkpoint(payload: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint dict (see :mod:`depthcli.weights`) as the current model loads it: config and state dict.

    Raises:
        LegacyError: see :func:`filter_model_config`.
    """
    old_dg_input = payload["config"].get("dg_input")
    config = filter_model_config(payload["config"])
    return {**payload, "config": config, "model": filter_state_dict(payload["model"], old_dg_input)}


def convert_dg(config: ModelConfig, state: dict[str, Any], dg_input: str) -> "DepthModel":
    """A model with ``config``'s SG (``state``'s tensors) and a ``dg_input`` DG grown from ``state``'s DG.

    The model surgery of ``depthmt train-dg --dg-input``. A fill DG becomes a snap DG whole: its
    tensors are kept and the weights of the six new input channels start at 0, the snaps at
    ~0.25 % each (``models.SNAP_INIT_LOGIT``), so the new DG answers about what the old one did.
    Otherwise (e.g. the paper's sparse DG into a fill DG) the new DG starts from every tensor of
    the old DG whose shape fits (the U-Net's inner layers), the rest new.

    Args:
        config: the model config ``state`` was trained with (already filtered).
        state: a full :class:`DepthModel` state dict.
        dg_input: the design of the new DG, one of ``config.DG_INPUTS``.
    """
    import torch

    from .models import DepthModel

    model = DepthModel(dataclasses.replace(config, dg_input=dg_input))
    model.sg.load_state_dict({k[3:]: v for k, v in state.items() if k.startswith("sg.")})
    dg_state = model.dg.state_dict()
    extend = config.dg_input == "fill" and dg_input == "snap"
    fits = {}
    for key, value in state.items():
        name = key[3:]
        if not key.startswith("dg.") or name not in dg_state or (key.startswith("dg.head.") and not extend):
            continue
        new = dg_state[name]
        if new.shape == value.shape:
            fits[name] = value
        elif extend and new.dim() == 4 and new.shape[0] == value.shape[0] and new.shape[1] > value.shape[1]:
            extra = value.new_zeros(new.shape[0], new.shape[1] - value.shape[1], *new.shape[2:])
            fits[name] = torch.cat([value, extra], dim=1)
    model.dg.load_state_dict({**dg_state, **fits})
    return model
