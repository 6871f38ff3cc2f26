"""Older checkpoints load through depthcli.legacy: every manifest entry, removed fields, removed DG designs."""

from __future__ import annotations

import dataclasses
import hashlib
import io as _io
import json

import numpy as np
import pytest
import torch

from depthcli import legacy
from depthcli import weights as W
from depthcli.config import DG_INPUTS, PRESETS
from depthcli.errors import WeightsError
from depthcli.inference import DepthPredictor, build_model, load_model
from depthcli.models import DG_DESIGNS, DepthModel, bounded

MANIFEST = W.Manifest.load()
SHIPPED = [name for name, entry in MANIFEST.entries.items() if entry.file is not None]


def _write(path, payload: dict) -> None:
    """A checkpoint file as an older depthmt wrote it (config and key names as given), with its side file."""
    buffer = _io.BytesIO()
    torch.save(payload, buffer)
    path.write_bytes(buffer.getvalue())
    W.write_sidecar(path, hashlib.sha256(buffer.getvalue()).hexdigest())


def _payload(config: dict, state: dict) -> dict:
    return {"format": W.CHECKPOINT_FORMAT, "format_version": W.CHECKPOINT_VERSION, "config": config, "model": state}


def test_the_dg_designs_are_the_config_choices():
    assert tuple(DG_DESIGNS) == DG_INPUTS
    for name in DG_INPUTS:  # each builds, runs and keeps its parameters in the trunk and the head only
        dg = DepthModel(dataclasses.replace(PRESETS["tiny"], dg_input=name)).dg.eval()
        assert not list(dg.encoder.parameters())
        assert dg(torch.rand(1, 1, 16, 16) * 20).shape == (1, 1, 16, 16)


@pytest.mark.parametrize("name", SHIPPED)
def test_every_manifest_entry_loads_builds_and_runs(name):
    entry = MANIFEST.entries[name]
    if W.locate(entry) is None:
        pytest.skip(f"{entry.file} is not in this installation (the wheel ships the default only)")
    config, state, resolved = W.load_resolved(name)
    assert config == entry.config and resolved.entry.name == name
    predictor = DepthPredictor(build_model(config, state, str(resolved.path)), "cpu", "fp32")
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (100, 200, 3), dtype=np.uint8)
    sparse = np.where(rng.random((100, 200)) < 0.05, rng.uniform(2, 60, (100, 200)), 0).astype(np.float32)
    for depth_m in (predictor.estimate([rgb])[0], predictor.complete([sparse])[0]):
        assert depth_m.shape == (100, 200) and np.isfinite(depth_m).all() and (depth_m > 0).all()


def test_removed_fields_at_their_neutral_value_load_and_other_values_are_refused(tmp_path, tiny_model, tiny_config):
    old = {**tiny_config.to_dict(), "rgb_lowpass_px": 0.0}
    _write(tmp_path / "old.pt", _payload(old, tiny_model.state_dict()))
    assert load_model(str(tmp_path / "old.pt"), device="cpu").config == tiny_config
    _write(tmp_path / "blur.pt", _payload({**old, "rgb_lowpass_px": 1.5}, tiny_model.state_dict()))
    with pytest.raises(WeightsError, match=r"blur\.pt: rgb_lowpass_px 1\.5 is no longer supported") as info:
        load_model(str(tmp_path / "blur.pt"), device="cpu")
    assert "\n" not in str(info.value)
    assert legacy.filter_scan_config({"steps": 3, "choice_weight": 0.0}) == {"steps": 3}
    with pytest.raises(legacy.LegacyError, match="choice_weight 0.5"):
        legacy.filter_scan_config({"choice_weight": 0.5})


def test_a_manifest_entry_with_a_removed_field_parses_at_its_neutral_value(tiny_weights, tiny_config):
    entry = {"file": tiny_weights.name, "sha256": W.sha256_file(tiny_weights), "size": tiny_weights.stat().st_size,
             "urls": [], "config": {**tiny_config.to_dict(), "rgb_lowpass_px": 0.0}, "trained_on": "test",
             "metrics": {}, "license": "MIT"}
    text = json.dumps({"format_version": 1, "default": None, "weights": {"x": entry}})
    assert W.Manifest.parse(text).entries["x"].config == tiny_config
    entry["config"]["rgb_lowpass_px"] = 2.0
    with pytest.raises(WeightsError, match="rgb_lowpass_px"):
        W.Manifest.parse(json.dumps({"format_version": 1, "default": None, "weights": {"x": entry}}))


def test_an_old_snap_checkpoint_loads_with_its_second_head_renamed(tmp_path):
    config = dataclasses.replace(PRESETS["tiny"], dg_input="snap")
    torch.manual_seed(3)
    model = DepthModel(config).eval()
    old_state = {k.replace("dg.head.snap.", "dg.snap."): v for k, v in model.state_dict().items()}
    assert "dg.snap.weight" in old_state
    _write(tmp_path / "snap.pt", _payload(config.to_dict(), old_state))
    config_read, state, _ = W.load_resolved(str(tmp_path / "snap.pt"))
    loaded = build_model(config_read, state)  # strict: every key where the current model has it
    assert all(torch.equal(loaded.state_dict()[key], value) for key, value in model.state_dict().items())


def test_a_lines_dg_becomes_a_snap_dg_that_answers_exactly_the_same(tmp_path):
    config = dataclasses.replace(PRESETS["tiny"], dg_input="snap")
    torch.manual_seed(4)
    model = DepthModel(config).eval()
    with torch.no_grad():  # a trained residual, so that the answer is not the fill
        torch.nn.init.normal_(model.dg.head.conv.weight, std=0.05)
    lines_state = {k: v for k, v in model.state_dict().items() if not k.startswith("dg.head.snap.")}
    _write(tmp_path / "lines.pt", _payload({**config.to_dict(), "dg_input": "lines"}, lines_state))
    config_read, state, _ = W.load_resolved(str(tmp_path / "lines.pt"))
    assert config_read.dg_input == "snap"
    snap = build_model(config_read, state)
    sparse = torch.zeros(2, 1, 32, 48)
    sparse[:, :, 12::3, ::2] = torch.rand(2, 1, 7, 24) * 30 + 3
    with torch.no_grad():  # what the lines DG computed: the fill plus its residual, bounded; no snaps
        encoded = model.dg.encoder(sparse)
        features = model.dg.feature_parts(encoded.x)
        lines_answer = bounded(encoded.fill + model.dg.head.residual(features), encoded, config.min_depth_m,
                               config.max_depth_m)
        assert torch.equal(snap.dg(sparse), lines_answer)
        assert not torch.equal(model.dg(sparse), lines_answer)  # open snaps would answer otherwise


def test_a_gated_dg_checkpoint_is_refused_in_one_line(tmp_path, tiny_model, tiny_config):
    _write(tmp_path / "gate.pt", _payload({**tiny_config.to_dict(), "dg_input": "gate"}, tiny_model.state_dict()))
    with pytest.raises(WeightsError, match=r"gate\.pt: dg_input 'gate'.*cannot be loaded"):
        load_model(str(tmp_path / "gate.pt"), device="cpu")


def test_a_fill_dg_grows_into_a_snap_dg_that_answers_about_the_same(tiny_config):
    fill_config = dataclasses.replace(tiny_config, dg_input="fill")
    torch.manual_seed(5)
    fill = DepthModel(fill_config).eval()
    with torch.no_grad():
        fill.dg.head.conv.weight.normal_(0.0, 0.05)
    snap = legacy.convert_dg(fill_config, fill.state_dict(), "snap").eval()
    assert snap.config.dg_input == "snap"
    sparse = torch.zeros(1, 1, 16, 24)
    sparse[:, :, ::4, ::3] = torch.rand(1, 1, 4, 8) * 20 + 5
    with torch.no_grad():
        torch.testing.assert_close(snap.dg(sparse), fill.dg(sparse), rtol=0.02, atol=1e-3)  # the snaps start at ~1 %
        rgb = torch.rand(1, 3, 16, 24)
        assert torch.equal(snap.sg(rgb), fill.sg(rgb))  # SG copied as it is
    paper = DepthModel(tiny_config)  # the paper's sparse DG: a new fill DG with its inner layers
    grown = legacy.convert_dg(tiny_config, paper.state_dict(), "fill")
    assert torch.equal(grown.dg.down[1].body[0][0].weight, paper.dg.down[1].body[0][0].weight)
