"""Shared fixtures: a tiny model checkpoint and an isolated $DEPTHMT_HOME for every test."""

from __future__ import annotations

import os
from pathlib import Path

# torch's OpenMP workers spin at every barrier by default; on shared cores (CI, a busy machine) a
# descheduled worker then costs a time slice per operation (measured on 2 cores at load average
# ~4: a 40-step tiny training took 44-73 s spinning, 3.7 s with PASSIVE). libgomp reads this
# when torch loads, so it is set before any test imports torch; subprocesses inherit it.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import pytest


@pytest.fixture(autouse=True)
def isolated_home(tmp_path_factory, monkeypatch) -> Path:
    """Never touch the user's cache: each test gets its own empty $DEPTHMT_HOME."""
    home = tmp_path_factory.mktemp("depthmt_home")
    monkeypatch.setenv("DEPTHMT_HOME", str(home))
    return home


@pytest.fixture(scope="session")
def tiny_config():
    from depthcli.config import PRESETS

    return PRESETS["tiny"]


@pytest.fixture(scope="session")
def tiny_model(tiny_config):
    import torch

    from depthcli.models import DepthModel

    torch.manual_seed(0)
    model = DepthModel(tiny_config)
    # give BatchNorm non-trivial statistics so that folding it is actually exercised
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, torch.nn.BatchNorm2d):
                module.running_mean.uniform_(-0.5, 0.5)
                module.running_var.uniform_(0.5, 2.0)
                module.weight.uniform_(0.5, 1.5)
                module.bias.uniform_(-0.2, 0.2)
    return model.eval()


@pytest.fixture(scope="session")
def tiny_weights(tmp_path_factory, tiny_model, tiny_config) -> Path:
    """A checkpoint file with its .sha256 side file, as `depthmt train` writes them."""
    from depthcli.weights import save_checkpoint

    path = tmp_path_factory.mktemp("weights") / "tiny.pt"
    save_checkpoint(path, tiny_config, tiny_model.state_dict(), meta={"note": "test"})
    return path


@pytest.fixture
def no_default_manifest(tmp_path, monkeypatch):
    """A package manifest without a default entry, as before any weights were shipped."""
    import json

    from depthcli import manifest as package

    manifest = json.loads(package.PACKAGE_MANIFEST.read_text())
    manifest["default"] = None
    path = tmp_path / "weights_manifest.json"
    path.write_text(json.dumps(manifest))
    monkeypatch.setattr(package, "PACKAGE_MANIFEST", path)
    return path
