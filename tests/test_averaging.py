"""Checkpoints averaged in weight space (`depthmt weights average`): runs, and their base."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from click.testing import CliRunner

from depthcli import weights as W
from depthcli.averaging import average_checkpoints, average_states
from depthcli.cli import main
from depthcli.errors import WeightsError


def _shifted(state: dict, by: float) -> dict:
    return {k: (v + by if v.is_floating_point() else v + 3) for k, v in state.items()}


@pytest.fixture
def base_and_runs(tmp_path, tiny_model, tiny_config, isolated_home):
    """A base checkpoint and two runs 'fine-tuned' from it: every float tensor moved by +1 and by +3."""
    state = tiny_model.state_dict()
    paths = []
    for name, by in (("base", 0.0), ("run1", 1.0), ("run2", 3.0)):
        path = tmp_path / f"{name}.pt"
        W.save_checkpoint(path, tiny_config, _shifted(state, by) if by else state)
        paths.append(path)
    return state, paths


def test_the_average_is_the_weighted_sum_of_the_tensors(base_and_runs, tmp_path):
    state, (base, run1, run2) = base_and_runs
    out = tmp_path / "avg.pt"
    digest = average_checkpoints([run1, run2], out, base=base, base_weight=0.25)
    assert W.read_sidecar(out) == digest == W.sha256_file(out)
    config, averaged, _ = W.load_resolved(str(out))
    assert averaged.keys() == state.keys()
    for key, value in state.items():
        if value.is_floating_point():  # 0.25 * base + 0.75 * (base + 2) = base + 1.5
            torch.testing.assert_close(averaged[key], value + 1.5, rtol=0, atol=1e-6)
        else:  # BatchNorm's batch counters: the first source's
            assert torch.equal(averaged[key], value)
    meta = W.read_checkpoint(out, digest)["meta"]["averaged"]
    assert [m["weight"] for m in meta] == [0.25, 0.375, 0.375]
    assert meta[1]["sha256"] == W.read_sidecar(run1)


def test_two_copies_of_one_network_average_to_it_bit_for_bit(base_and_runs, tmp_path):
    state, (base, _, _) = base_and_runs
    out = tmp_path / "same.pt"
    average_checkpoints([base, base, base], out)
    averaged = W.load_resolved(str(out))[1]
    assert all(torch.equal(averaged[k], v) for k, v in state.items())


def test_another_design_or_other_tensors_are_refused_in_one_line(base_and_runs, tmp_path, tiny_config, tiny_model):
    _, (base, run1, _) = base_and_runs
    other = tmp_path / "other.pt"
    W.save_checkpoint(other, dataclasses.replace(tiny_config, max_depth_m=90.0), tiny_model.state_dict())
    with pytest.raises(WeightsError, match=r"other\.pt: another design than .*max_depth_m 90.0 against 80.0") as info:
        average_checkpoints([run1, other], tmp_path / "x.pt")
    assert "\n" not in str(info.value) and not (tmp_path / "x.pt").exists()
    with pytest.raises(ValueError, match="other tensors"):
        average_states([{"a": torch.zeros(1)}, {"b": torch.zeros(1)}], [0.5, 0.5])
    with pytest.raises(ValueError, match="tensor a is"):
        average_states([{"a": torch.zeros(1)}, {"a": torch.zeros(2)}], [0.5, 0.5])
    with pytest.raises(WeightsError, match="at least two"):
        average_checkpoints([run1], tmp_path / "x.pt")


def test_depthmt_weights_average(base_and_runs, tmp_path):
    state, (base, run1, run2) = base_and_runs
    out = tmp_path / "wise.pt"
    result = CliRunner().invoke(main, ["weights", "average", str(run1), str(run2), "--base", str(base), "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert "0.5 x" in result.output and "sha256" in result.output
    averaged = W.load_resolved(str(out))[1]  # 0.5 * base + 0.5 * (base + 2)
    key = next(k for k, v in state.items() if v.is_floating_point())
    torch.testing.assert_close(averaged[key], state[key] + 1.0, rtol=0, atol=1e-6)
    before = out.read_bytes()
    again = CliRunner().invoke(main, ["weights", "average", str(run1), str(run2), "-o", str(out)])
    assert again.exit_code != 0 and "already exists" in again.output and out.read_bytes() == before
    lone = CliRunner().invoke(main, ["weights", "average", str(run1), str(run2), "--base-weight", "0.3",
                                     "-o", str(tmp_path / "y.pt")])
    assert lone.exit_code == 2 and "needs --base" in lone.output and not (tmp_path / "y.pt").exists()
    missing = CliRunner().invoke(main, ["weights", "average", str(run1), str(tmp_path / "nope.pt"), "-o", str(tmp_path / "z.pt")])
    assert missing.exit_code == 3 and "weights file not found" in missing.output and not (tmp_path / "z.pt").exists()


def test_an_output_that_cannot_be_written_is_one_line(base_and_runs, tmp_path, monkeypatch):
    _, (base, run1, _) = base_and_runs

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr("depthcli.weights.save_checkpoint", refuse)
    result = CliRunner().invoke(main, ["weights", "average", str(run1), str(base), "-o", str(tmp_path / "o.pt")])
    assert result.exit_code == 3 and "o.pt: cannot be written (Permission denied)" in result.output
    assert "Traceback" not in result.output and not (tmp_path / "o.pt").exists()


def test_one_network_averaged_and_the_other_kept_from_the_base(base_and_runs, tmp_path):
    state, (base, run1, run2) = base_and_runs
    out = tmp_path / "dg_only.pt"
    result = CliRunner().invoke(main, ["weights", "average", str(run1), "--base", str(run2), "--networks", "dg",
                                       "-o", str(out)])
    assert result.exit_code == 0 and "DG only" in result.output, result.output
    averaged = W.load_resolved(str(out))[1]
    run2_state = W.load_resolved(str(run2))[1]
    for key, value in state.items():
        if key.startswith("sg."):  # run2's (the base's), bit for bit
            assert torch.equal(averaged[key], run2_state[key])
        elif value.is_floating_point():  # 0.5 * (base + 3) + 0.5 * (base + 1)
            torch.testing.assert_close(averaged[key], value + 2.0, rtol=0, atol=1e-6)
    assert W.read_checkpoint(out, W.read_sidecar(out))["meta"]["networks"] == ["dg"]
    no_base = CliRunner().invoke(main, ["weights", "average", str(run1), str(run2), "--networks", "dg",
                                        "-o", str(tmp_path / "x.pt")])
    assert no_base.exit_code == 2 and "needs --base" in no_base.output and not (tmp_path / "x.pt").exists()
    bad = CliRunner().invoke(main, ["weights", "average", str(run1), "--base", str(base), "--networks", "head",
                                    "-o", str(tmp_path / "y.pt")])
    assert bad.exit_code == 2 and "expected sg, dg" in bad.output
