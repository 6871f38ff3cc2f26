"""Checkpoints averaged in weight space: fine-tuned runs of one network, and their base.

Runs fine-tuned from the same weights sit in one basin of the loss, so their average is a
network too (a "model soup", Wortsman et al. 2022), and interpolating it with the weights they
started from keeps what the base was good at where the fine-tuning traded it away (WiSE-FT,
Wortsman et al. 2022)::

    average = base_weight * base + (1 - base_weight) * mean(runs)

``depthmt weights average`` writes it; ``small-wise``, whose networks the shipped default uses, is one (its model card).
Every file is resolved and verified like any ``--weights`` (:func:`depthcli.weights.load_resolved`).
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from .config import ModelConfig
from .errors import WeightsError
from .weights import NETWORKS, load_resolved, save_output_checkpoint


def average_states(states: list[dict[str, torch.Tensor]], weights: list[float]) -> dict[str, torch.Tensor]:
    """``sum(w_i * state_i)`` for floating-point tensors (in float64, cast back to each tensor's dtype);
    integer tensors (BatchNorm's batch counters) are taken from the first state.

    Raises:
        ValueError: the states differ in names, shapes or dtypes, or ``weights`` do not sum to 1.
    """
    if len(states) != len(weights) or not states:
        raise ValueError("one weight per state, at least one state")
    if abs(sum(weights) - 1.0) > 1e-9 or any(w < 0 for w in weights):
        raise ValueError(f"the weights must be >= 0 and sum to 1, got {weights}")
    first = states[0]
    for i, state in enumerate(states[1:], 1):
        if state.keys() != first.keys():
            differ = sorted(state.keys() ^ first.keys())
            raise ValueError(f"source {i + 1} has other tensors than source 1 (e.g. {differ[0]})")
        bad = next((k for k, v in state.items() if v.shape != first[k].shape or v.dtype != first[k].dtype), None)
        if bad is not None:
            raise ValueError(f"source {i + 1}: tensor {bad} is {tuple(state[bad].shape)} {state[bad].dtype}, "
                             f"source 1's {tuple(first[bad].shape)} {first[bad].dtype}")
    out = {}
    for key, tensor in first.items():
        if not torch.is_floating_point(tensor):
            out[key] = tensor.clone()
            continue
        total = sum(w * s[key].double() for w, s in zip(weights, states))
        out[key] = total.to(tensor.dtype)
    return out


def average_checkpoints(runs: list[str | os.PathLike], out: str | os.PathLike,
                        base: str | os.PathLike | None = None, base_weight: float = 0.0,
                        networks: tuple[str, ...] = NETWORKS) -> str:
    """Write ``base_weight * base + (1 - base_weight) * mean(runs)`` to ``out`` (and its side file).

    ``runs`` and ``base`` are manifest names or paths, each verified by its sha256; they must have
    one design (the same :class:`ModelConfig`). Only ``networks`` (``sg``, ``dg``) are averaged;
    the others are the base's, bit for bit (e.g. a DG fitted with ``depthmt train-dg`` on another
    SG, mixed into the default's DG alone). The file's ``meta`` records each source's sha256 and weight.

    Returns:
        ``out``'s sha256.

    Raises:
        WeightsError: a source that cannot be used, designs that differ, or a bad weight.
    """
    if not 0.0 <= base_weight < 1.0 or (base is None and base_weight != 0.0):
        raise WeightsError(f"base weight {base_weight}: expected 0 <= w < 1, and a base to give it to")
    if not networks or set(networks) - set(NETWORKS):
        raise WeightsError(f"networks {', '.join(networks) or 'none'}: expected some of {', '.join(NETWORKS)}")
    if base is None and set(networks) != set(NETWORKS):
        raise WeightsError("averaging some networks only takes the others from a base: give one")
    sources = ([base] if base is not None else []) + list(runs)
    if len(sources) < 2:
        raise WeightsError("averaging needs at least two checkpoints (runs, or one run and a base)")
    weights = ([base_weight] if base is not None else []) + [(1.0 - base_weight) / len(runs)] * len(runs)
    configs: list[ModelConfig] = []
    states, meta = [], []
    for source, weight in zip(sources, weights):
        config, state, resolved = load_resolved(source)
        if configs and config != configs[0]:
            raise WeightsError(f"{source}: another design than {sources[0]} ({_difference(configs[0], config)}); "
                               "only checkpoints of one design can be averaged")
        configs.append(config)
        states.append(state)
        meta.append({"weights": str(source), "sha256": resolved.sha256, "weight": weight})
    try:
        state = average_states(states, weights)
    except ValueError as exc:
        raise WeightsError(f"cannot average {', '.join(map(str, sources))}: {exc}") from None
    kept = [n for n in NETWORKS if n not in networks]  # the base's own, bit for bit
    state.update({k: v.clone() for k, v in states[0].items() if k.split(".")[0] in kept})
    meta = {"averaged": meta, "networks": list(networks)}
    return save_output_checkpoint(Path(out), configs[0], state, meta=meta)


def _difference(a: ModelConfig, b: ModelConfig) -> str:
    da, db = a.to_dict(), b.to_dict()
    key = next(k for k in da if da[k] != db.get(k))
    return f"{key} {db.get(key)!r} against {da[key]!r}"
