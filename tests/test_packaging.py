"""What the wheel ships: the manifest, the default's checkpoint and the files it takes networks from, no other weights."""

from __future__ import annotations

import fnmatch
from pathlib import Path

import pytest

from depthcli import manifest as M
from depthcli import weights as W

PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"
tomllib = pytest.importorskip("tomllib", reason="reading pyproject.toml needs Python 3.11's tomllib")


def shipped_weights(patterns: list[str], manifest: W.Manifest) -> set[str]:
    """The manifest entries' files that the package-data ``patterns`` (relative to depthcli/) put in the wheel."""
    files = {entry.file for entry in manifest.entries.values() if entry.file is not None}
    return {name for name in files if any(fnmatch.fnmatch(f"checkpoints/{name}", p) for p in patterns)}


@pytest.mark.skipif(not PYPROJECT.is_file(), reason="pyproject.toml is not part of an installed package")
def needed_files(name: str, manifest: W.Manifest) -> set[str]:
    """An entry's file and those of the entries it takes a network from (its ``"shared"`` section)."""
    entry = manifest.entries[name]
    payload = W.read_checkpoint(W.PACKAGE_CHECKPOINTS / entry.file, entry.sha256)
    return {entry.file} | {manifest.entries[source["weights"]].file for source in payload.get("shared", {}).values()}


@pytest.mark.skipif(not PYPROJECT.is_file(), reason="pyproject.toml is not part of an installed package")
def test_the_package_data_holds_the_default_checkpoint_and_no_other():
    patterns = tomllib.loads(PYPROJECT.read_text())["tool"]["setuptools"]["package-data"]["depthcli"]
    manifest = W.Manifest.parse(M.PACKAGE_MANIFEST.read_text(), "package")
    needed = needed_files(manifest.default, manifest)
    assert shipped_weights(patterns, manifest) == needed
    assert "weights_manifest.json" in patterns
    # every checkpoint pattern names a file the default needs: a renamed default cannot silently ship nothing
    assert all(fnmatch.filter([f"checkpoints/{f}" for f in needed], p) for p in patterns if p.startswith("checkpoints/"))
    assert shipped_weights(["weights_manifest.json", "checkpoints/*.pt"], manifest) != needed  # the old glob


def test_a_missing_entry_says_how_to_get_it(monkeypatch, tmp_path):
    from depthcli.errors import WeightsError

    monkeypatch.setattr(W, "PACKAGE_CHECKPOINTS", tmp_path / "installed")  # a wheel's folder: no such file
    manifest = W.Manifest.parse(M.PACKAGE_MANIFEST.read_text(), "package")
    other = next(name for name, entry in manifest.entries.items() if entry.file and name != manifest.default)
    with pytest.raises(WeightsError) as info:
        W.resolve(other, manifest)
    message = str(info.value)
    assert f"depthcli/checkpoints/{manifest.entries[other].file}" in message
    assert f"docs/model-card-{other}.md" in message and str(W.home_dir()) in message and "\n" not in message
