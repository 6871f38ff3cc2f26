"""No weights stored twice: a checkpoint may take a network from another entry's file, bit for bit."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from depthcli import weights as W
from depthcli.cli import main
from depthcli.errors import WeightsError

MANIFEST = W.Manifest.load()


def _network_digests(path: Path) -> dict[str, str]:
    """sha256 of each network a file holds itself (names, dtypes, shapes and bytes)."""
    model = W.read_checkpoint(path, None)["model"]
    digests = {}
    for network in W.NETWORKS:
        digest = hashlib.sha256()
        for key in sorted(k for k in model if k.startswith(network + ".")):
            tensor = model[key].contiguous()
            digest.update(f"{key}{tensor.dtype}{tuple(tensor.shape)}".encode() + tensor.numpy().tobytes())
        if any(k.startswith(network + ".") for k in model):
            digests[network] = digest.hexdigest()
    return digests


def test_no_network_of_the_manifest_is_stored_twice():
    present = {name: W.locate(entry) for name, entry in MANIFEST.entries.items() if entry.file is not None}
    present = {name: path for name, path in present.items() if path is not None}
    if len(present) < 2:
        pytest.skip("this installation holds the default's file only (the wheel)")
    seen: dict[str, str] = {}
    for name, path in present.items():
        for network, digest in _network_digests(path).items():
            assert digest not in seen, f"{name}'s {network.upper()} is stored in {seen[digest]}'s file too"
            seen[digest] = name


def _register(home: Path, **files: Path) -> None:
    """Copy files into $DEPTHMT_HOME and register them there (verified by sha256 like any entry)."""
    entries = {}
    for name, path in files.items():
        shutil.copy(path, home / path.name)
        config = W.read_checkpoint(path, None)["config"]
        entries[name] = {"file": path.name, "sha256": W.sha256_file(path), "size": path.stat().st_size, "urls": [],
                         "config": config, "trained_on": "test", "metrics": {}, "license": "MIT"}
    (home / W.MANIFEST_NAME).write_text(json.dumps({"format_version": 1, "default": None, "weights": entries}))


@pytest.fixture
def base_and_finetuned(tmp_path, tiny_model, tiny_config, isolated_home):
    """'base' registered; a second checkpoint with base's SG and another DG, as `train-dg` writes one."""
    base = tmp_path / "base.pt"
    W.save_checkpoint(base, tiny_config, tiny_model.state_dict())
    _register(isolated_home, base=base)
    state = {k: (v + 1 if k.startswith("dg.") and v.is_floating_point() else v) for k, v in tiny_model.state_dict().items()}
    tuned = tmp_path / "tuned.pt"
    W.save_checkpoint(tuned, tiny_config, state, step=7, meta={"note": "dg fine-tuned"})
    return base, tuned, state


def test_a_split_file_loads_bit_for_bit_and_is_smaller(base_and_finetuned, tmp_path):
    _, tuned, state = base_and_finetuned
    small = tmp_path / "small.pt"
    W.split_checkpoint(tuned, small, {"sg": "base"})
    assert small.stat().st_size < tuned.stat().st_size
    payload = W.read_checkpoint(small, W.read_sidecar(small))
    assert payload["format_version"] == W.SHARED_CHECKPOINT_VERSION and payload["step"] == 7
    assert not any(k.startswith("sg.") for k in payload["model"])
    _, loaded, _ = W.load_resolved(str(small))
    assert loaded.keys() == state.keys() and all(torch.equal(loaded[k], state[k]) for k in state)


def test_a_network_that_differs_is_not_shared(base_and_finetuned, tmp_path):
    _, tuned, _ = base_and_finetuned
    with pytest.raises(WeightsError, match="DG is not the one of weights 'base' bit for bit") as info:
        W.split_checkpoint(tuned, tmp_path / "x.pt", {"dg": "base"})
    assert "\n" not in str(info.value) and not (tmp_path / "x.pt").exists()


def test_a_replaced_or_missing_source_is_refused_in_one_line(base_and_finetuned, tmp_path, isolated_home, tiny_config, tiny_model):
    _, tuned, _ = base_and_finetuned
    small = tmp_path / "small.pt"
    W.split_checkpoint(tuned, small, {"sg": "base"})
    other = tmp_path / "other" / "base.pt"  # another file registered under the same name
    other.parent.mkdir()
    W.save_checkpoint(other, tiny_config, {k: v * 0 if v.is_floating_point() else v for k, v in tiny_model.state_dict().items()})
    _register(isolated_home, base=other)
    with pytest.raises(WeightsError, match=r"small\.pt: takes its SG from weights 'base' of sha256 .* but 'base' is now"):
        W.load_resolved(str(small))
    (isolated_home / "base.pt").unlink()
    with pytest.raises(WeightsError, match=r"small\.pt: takes its SG from weights 'base': weights 'base' not found") as info:
        W.load_resolved(str(small))
    assert "\n" not in str(info.value)


def test_depthmt_weights_share(base_and_finetuned, tmp_path):
    _, tuned, state = base_and_finetuned
    out = tmp_path / "shared.pt"
    result = CliRunner().invoke(main, ["weights", "share", str(tuned), "--from", "sg=base", "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert "takes SG from base" in result.output and W.read_sidecar(out) == W.sha256_file(out)
    assert all(torch.equal(W.load_resolved(str(out))[1][k], v) for k, v in state.items())
    again = CliRunner().invoke(main, ["weights", "share", str(tuned), "--from", "sg=base", "-o", str(out)])
    assert again.exit_code != 0 and "already exists" in again.output
    bad = CliRunner().invoke(main, ["weights", "share", str(tuned), "--from", "head=base", "-o", str(tmp_path / "y.pt")])
    assert bad.exit_code == 2 and "NETWORK=NAME" in bad.output and not (tmp_path / "y.pt").exists()
