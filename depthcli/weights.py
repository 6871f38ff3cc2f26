"""Weights as data: the manifest, resolving a name to a verified file, and checkpoint files.

The only module that reads or writes checkpoint files or hashes them.

A checkpoint is a plain dict saved with ``torch.save`` and loaded with
``torch.load(weights_only=True)`` (no pickled Python objects are ever executed)::

    {"format": "depthmt-checkpoint", "format_version": 1,
     "config": {...ModelConfig fields...},       # the model rebuilds itself from this
     "model": {name: tensor},                    # DepthModel state dict
     "step": int, "optimizers": {...}, "meta": {...}}   # training state, optional

A file may leave out a network that another manifest entry's file holds bit for bit (format 2):
``"shared": {"sg": {"weights": "small-snap", "sha256": ...}}`` names that entry and the sha256
of the file it was split from; :func:`load_resolved` puts the network back from there (verified
like any file). So no weights are stored twice; :func:`split_checkpoint` writes such files.

Resolving ``weights`` (a manifest name or a path), in order:

1. an explicit path to a file;
2. ``$DEPTHMT_HOME/<file>`` (default ``$XDG_CACHE_HOME/depthmt``, i.e. ``~/.cache/depthmt``);
3. ``<package>/checkpoints/<file>`` (a wheel holds the default's file; a clone every entry's);
4. download from the entry's ``urls`` into ``$DEPTHMT_HOME`` (temporary file, sha256 check,
   atomic rename).

Every file is checked against its sha256 before use: from the manifest entry, or for an
explicit path from its ``<file>.sha256`` side file (written by :func:`save_checkpoint`) or a
manifest entry with the same file name.
"""

from __future__ import annotations

import hashlib
import io as _io
import os
import pickle
import tempfile
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from . import manifest as _manifest
from .atomic import atomic_write, new_file_mode
from .config import ModelConfig
from .errors import WeightsError
from .legacy import LegacyError, filter_checkpoint
from .manifest import (
    _SHA256_RE,
    MANIFEST_NAME,
    PACKAGE_DIR,
    Manifest,
    WeightsEntry,
    home_dir,
)

__all__ = [
    "MANIFEST_NAME",
    "Manifest",
    "WeightsEntry",
    "home_dir",
    "load_resolved",
    "read_checkpoint",
    "resolve",
    "save_checkpoint",
    "save_output_checkpoint",
    "sha256_file",
    "split_checkpoint",
    "verify_file",
]

CHECKPOINT_FORMAT = "depthmt-checkpoint"
CHECKPOINT_VERSION = 1
#: files that take a network from another entry's file (``"shared"``); an older depthmt refuses them in one line
SHARED_CHECKPOINT_VERSION = 2
PACKAGE_CHECKPOINTS = PACKAGE_DIR / "checkpoints"
#: the networks a checkpoint may take from another manifest entry's file instead of holding them
NETWORKS = ("sg", "dg")
_CHUNK = 1 << 20

ProgressFn = Callable[[int, int | None], None]


# ----------------------------------------------------------------------------- hashing


def sha256_file(path: str | os.PathLike) -> str:
    """Hex sha256 of a file, read in 1 MiB chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(_CHUNK), b""):
            digest.update(chunk)
    return digest.hexdigest()


def verify_file(path: Path, sha256: str, size: int | None = None) -> None:
    """Raise :class:`WeightsError` unless ``path`` has the given size and sha256."""
    try:
        actual_size = path.stat().st_size
    except OSError as exc:
        raise WeightsError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if size is not None and actual_size != size:
        raise WeightsError(
            f"{path}: is {actual_size} bytes but {size} were expected (truncated or a different file); "
            "delete it and download or copy it again"
        )
    actual = sha256_file(path)
    if actual != sha256:
        raise WeightsError(
            f"{path}: sha256 mismatch: expected {sha256}, got {actual}; the file is corrupt or was "
            "replaced: delete it and download or copy it again"
        )


def sidecar_path(path: Path) -> Path:
    return path.with_name(path.name + ".sha256")


def _sidecar_hashes(path: Path) -> list[str]:
    """Every sha256 listed in ``<path>.sha256`` (sha256sum format: one ``<hash>  <name>`` per line)."""
    try:
        lines = sidecar_path(path).read_text().splitlines()
    except (OSError, UnicodeDecodeError):
        return []
    tokens = [line.split()[0].lower() for line in lines if line.split()]
    return [token for token in tokens if _SHA256_RE.match(token)]


def read_sidecar(path: Path) -> str | None:
    """The sha256 recorded next to ``path`` in ``<path>.sha256``, if any.

    A side file lists two hashes only while :func:`save_checkpoint` replaces the file (or after
    it was killed doing so): then the one that matches the file on disk is its hash.
    """
    hashes = _sidecar_hashes(path)
    if len(hashes) <= 1:
        return hashes[0] if hashes else None
    try:
        actual = sha256_file(path)
    except OSError:
        return hashes[0]
    return actual if actual in hashes else hashes[0]


def write_sidecar(path: Path, sha256: str, *also: str) -> None:
    """Write ``<path>.sha256`` for ``sha256`` (and, while a file is replaced, the hashes in ``also``)."""
    lines = "".join(f"{digest}  {path.name}\n" for digest in dict.fromkeys((sha256, *also)))
    atomic_write(sidecar_path(path), lines.encode(), overwrite=True)


# ----------------------------------------------------------------------------- resolving


@dataclass(frozen=True)
class ResolvedWeights:
    """A verified weights file."""

    path: Path
    sha256: str
    entry: WeightsEntry | None


def _looks_like_path(weights: str) -> bool:
    return os.sep in weights or "/" in weights or weights.endswith((".pt", ".pth")) or Path(weights).exists()


def locate(entry: WeightsEntry) -> Path | None:
    """Where ``entry``'s file is present locally (home first, then the package), or None."""
    if entry.file is None:
        return None
    for folder in (home_dir(), PACKAGE_CHECKPOINTS):
        candidate = folder / entry.file
        if candidate.is_file():
            return candidate
    return None


def resolve(
    weights: str | os.PathLike | None = None,
    manifest: Manifest | None = None,
    progress: ProgressFn | None = None,
    allow_download: bool = True,
) -> ResolvedWeights:
    """Turn a manifest name, a path or None (the default) into a verified local file.

    Raises:
        WeightsError: unknown name, missing file (with where it was expected and how to get
            it), checksum mismatch, or no known checksum for an explicit path.
    """
    manifest = manifest or Manifest.load()
    if weights is None:
        if manifest.default is None:
            raise WeightsError(
                "no default weights are registered in weights_manifest.json yet: train a model with "
                "`depthmt train` and pass it with --weights PATH (or weights=PATH in Python)"
            )
        weights = manifest.default
    weights = str(weights)

    if weights not in manifest.entries and _looks_like_path(weights):
        return _resolve_path(Path(weights).expanduser(), manifest)

    entry = manifest.entries.get(weights)
    if entry is None:
        known = ", ".join(sorted(manifest.entries)) or "none"
        raise WeightsError(f"unknown weights '{weights}': not a file and not in the manifest (known: {known})")
    if entry.file is None:
        raise WeightsError(
            f"weights '{entry.name}' document an architecture only; no trained file exists. Train it with "
            f"`depthmt train --config-preset {entry.name} ...` and pass the result with --weights PATH"
        )
    local = locate(entry)
    if local is not None:
        verify_file(local, entry.sha256, entry.size)
        return ResolvedWeights(local, entry.sha256, entry)
    if allow_download and entry.urls:
        target = home_dir() / entry.file
        download(entry.urls, target, entry.sha256, entry.size, progress)
        return ResolvedWeights(target, entry.sha256, entry)
    raise WeightsError(
        f"weights '{entry.name}' not found: expected {entry.file} in {home_dir()} ($DEPTHMT_HOME) or in "
        f"{PACKAGE_CHECKPOINTS}; {how_to_get(entry)}"
    )


def how_to_get(entry: WeightsEntry) -> str:
    """What to do when ``entry``'s file is missing, one clause: download it; for a package entry (the
    wheel ships the default's file only) copy it from a clone or rebuild it by its model card; else train it."""
    if entry.urls:
        return f"download it from {' or '.join(entry.urls)} and place it in {home_dir()}"
    if entry.file in {e.file for e in Manifest._read(_manifest.PACKAGE_MANIFEST).entries.values()}:
        return (f"the installed package ships the default weights only: copy depthcli/checkpoints/{entry.file} "
                f"from the depthmt repository into {home_dir()}, or rebuild it with the recipe in its model card "
                f"(docs/model-card-{entry.name}.md)")
    return f"train it with `depthmt train` (or `depthmt train-dg`) and place it in {home_dir()}"


def _resolve_path(path: Path, manifest: Manifest) -> ResolvedWeights:
    if not path.is_file():
        raise WeightsError(f"{path}: weights file not found")
    expected = read_sidecar(path)
    entry = None
    if expected is None:
        entry = next((e for e in manifest.entries.values() if e.file == path.name), None)
        expected = entry.sha256 if entry is not None else None
    if expected is None:
        raise WeightsError(
            f"{path}: no sha256 known for this file (no {path.name}.sha256 beside it and no manifest entry); "
            f"if you trust it, record its hash with `depthmt weights trust {path}`"
        )
    verify_file(path, expected, entry.size if entry else None)
    return ResolvedWeights(path, expected, entry)


def download(urls: tuple[str, ...] | list[str], target: Path, sha256: str, size: int | None,
             progress: ProgressFn | None = None, timeout_s: float = 30.0) -> None:
    """Download to a temporary file beside ``target``, verify, then rename into place.

    An interrupted or failed download leaves no file behind; the next attempt starts clean.
    """
    target.parent.mkdir(parents=True, exist_ok=True)
    errors = []
    for url in urls:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
        try:
            os.fchmod(fd, new_file_mode())
            digest = hashlib.sha256()
            done = 0
            with os.fdopen(fd, "wb") as out, urllib.request.urlopen(url, timeout=timeout_s) as response:
                total = response.length if response.length is not None else size
                for chunk in iter(lambda: response.read(_CHUNK), b""):
                    out.write(chunk)
                    digest.update(chunk)
                    done += len(chunk)
                    if progress:
                        progress(done, total)
            if size is not None and done != size:
                raise WeightsError(f"{url}: download ended after {done} of {size} bytes")
            if digest.hexdigest() != sha256:
                raise WeightsError(f"{url}: sha256 mismatch: expected {sha256}, got {digest.hexdigest()}")
            os.replace(tmp, target)
            return
        except (OSError, WeightsError) as exc:
            errors.append(f"{url}: {exc}" if not isinstance(exc, WeightsError) else str(exc))
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    raise WeightsError(f"could not download {target.name}: " + "; ".join(errors))


# ----------------------------------------------------------------------------- checkpoints


def save_checkpoint(path: str | os.PathLike, config: ModelConfig, model_state: dict, *,
                    step: int | None = None, optimizers: dict | None = None,
                    meta: dict | None = None, **training_state: Any) -> str:
    """Write a checkpoint atomically (temp file + rename) and its ``.sha256`` side file.

    The two files cannot be replaced in one step, so the side file first lists the new hash
    and the old file's, then the file is renamed into place, then the side file lists the new
    hash alone: a process killed at any point leaves a file whose hash the side file holds.

    Returns:
        The file's sha256.
    """
    path = Path(path)
    payload: dict[str, Any] = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_VERSION,
        "config": config.to_dict(),
        "model": {k: v.detach().cpu() for k, v in model_state.items()},
    }
    if step is not None:
        payload["step"] = int(step)
    if optimizers is not None:
        payload["optimizers"] = optimizers
    if meta is not None:
        payload["meta"] = meta
    payload.update(training_state)
    import torch

    buffer = _io.BytesIO()
    torch.save(payload, buffer)
    data = buffer.getvalue()
    sha256 = hashlib.sha256(data).hexdigest()
    write_sidecar(path, sha256, *_sidecar_hashes(path))
    atomic_write(path, data, overwrite=True)
    write_sidecar(path, sha256)
    return sha256


def save_output_checkpoint(path: str | os.PathLike, config: ModelConfig, model_state: dict, **kwargs: Any) -> str:
    """:func:`save_checkpoint` to a file a user named (``--out``): a place that cannot be written is
    one :class:`WeightsError` line, not an ``OSError``."""
    try:
        return save_checkpoint(path, config, model_state, **kwargs)
    except OSError as exc:
        raise WeightsError(f"{path}: cannot be written ({exc.strerror or exc}); choose another --out") from None


def read_checkpoint(path: str | os.PathLike, sha256: str | None) -> dict[str, Any]:
    """Read a checkpoint with ``torch.load(weights_only=True)``, after checking its sha256; an older
    depthmt's checkpoint comes back as this one builds it (:func:`depthcli.legacy.filter_checkpoint`).

    Args:
        sha256: expected hash; None only for files this process wrote itself (e.g. resuming
            from its own run folder, whose side file is checked by the caller).

    Raises:
        WeightsError: hash mismatch, pickled Python objects, not a depthmt checkpoint or a removed design.
    """
    import torch

    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise WeightsError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if sha256 is not None and hashlib.sha256(data).hexdigest() != sha256:
        raise WeightsError(
            f"{path}: sha256 mismatch: expected {sha256}, got {hashlib.sha256(data).hexdigest()}; "
            "the file is corrupt or was replaced"
        )
    try:
        payload = torch.load(_io.BytesIO(data), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raise WeightsError(
            f"{path}: refused: the file holds pickled Python objects, which could run code; "
            "depthmt checkpoints hold tensors and plain data only (nothing in it was executed)"
        ) from None
    except Exception as exc:  # truncated zip, not a torch file, ...
        raise WeightsError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {str(exc)[:120]})") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise WeightsError(f"{path}: not a depthmt checkpoint (no 'format': '{CHECKPOINT_FORMAT}' key)")
    if payload.get("format_version") not in (CHECKPOINT_VERSION, SHARED_CHECKPOINT_VERSION):
        raise WeightsError(f"{path}: checkpoint format_version {payload.get('format_version')!r} is not supported")
    if not isinstance(payload.get("config"), dict) or not isinstance(payload.get("model"), dict):
        raise WeightsError(f"{path}: checkpoint lacks its 'config' or 'model' section")
    _check_shared(path, payload)
    try:
        return filter_checkpoint(payload)  # an older depthmt's checkpoint, as this one builds it
    except LegacyError as exc:
        raise WeightsError(f"{path}: {exc}") from None


def _check_shared(path: Path, payload: dict[str, Any]) -> None:
    """A ``"shared"`` section names, per network it leaves out, an entry and a sha256, and only then."""
    shared = payload.get("shared", {})
    version = SHARED_CHECKPOINT_VERSION if shared else CHECKPOINT_VERSION
    ok = payload["format_version"] == version and isinstance(shared, dict) and all(
        network in NETWORKS and isinstance(source, dict) and isinstance(source.get("weights"), str)
        and isinstance(source.get("sha256"), str) and _SHA256_RE.match(source["sha256"])
        and not any(key.startswith(network + ".") for key in payload["model"])
        for network, source in shared.items())
    if not ok:
        raise WeightsError(f"{path}: bad 'shared' section: each network it leaves out ({', '.join(NETWORKS)}) needs "
                           "the 'weights' entry and 'sha256' it is taken from, in a format_version 2 file")


def with_shared_networks(path: Path, payload: dict[str, Any], manifest: Manifest | None = None,
                         progress: ProgressFn | None = None) -> dict[str, Any]:
    """``payload``'s model state with each network it takes from another entry's file put back.

    Raises:
        WeightsError: that entry is unknown or missing, its file is not the one this was split
            from (another sha256), or it does not hold the network itself.
    """
    state = dict(payload["model"])
    for network, source in payload.get("shared", {}).items():
        name, sha256 = source["weights"], source["sha256"]
        try:
            origin = resolve(name, manifest, progress)
        except WeightsError as exc:
            raise WeightsError(f"{path}: takes its {network.upper()} from weights '{name}': {exc}") from None
        if origin.sha256 != sha256:
            raise WeightsError(
                f"{path}: takes its {network.upper()} from weights '{name}' of sha256 {sha256}, but '{name}' is now "
                f"{origin.sha256}; use the depthmt release this file came with, or a full checkpoint")
        held = read_checkpoint(origin.path, origin.sha256)
        if network in held.get("shared", {}):
            raise WeightsError(f"{path}: weights '{name}' take their {network.upper()} from another file too; "
                               "a file shares only what its source holds itself")
        state.update({k: v for k, v in held["model"].items() if k.startswith(network + ".")})
    return state


def split_checkpoint(path: str | os.PathLike, out: str | os.PathLike, shared: dict[str, str],
                     manifest: Manifest | None = None) -> str:
    """Write ``path``'s checkpoint to ``out`` without the networks that ``shared`` (network -> entry
    name) says another entry's file holds; refused unless that file holds them bit for bit.

    Returns:
        ``out``'s sha256 (its side file is written too).
    """
    import torch

    path, manifest = Path(path), manifest or Manifest.load()
    payload = read_checkpoint(path, _resolve_path(path, manifest).sha256)
    if payload.get("shared"):
        raise WeightsError(f"{path}: already shares {', '.join(payload['shared'])}; split a full checkpoint")
    model, sources = dict(payload["model"]), {}
    for network, name in shared.items():
        if network not in NETWORKS:
            raise WeightsError(f"network '{network}': not one of {', '.join(NETWORKS)}")
        origin = resolve(name, manifest)
        held = read_checkpoint(origin.path, origin.sha256)
        if network in held.get("shared", {}):
            raise WeightsError(f"weights '{name}' take their {network.upper()} from another file; share from that one")
        theirs = held["model"]
        mine = {k: v for k, v in model.items() if k.startswith(network + ".")}
        same = bool(mine) and mine.keys() == {k for k in theirs if k.startswith(network + ".")} and all(
            v.dtype == theirs[k].dtype and v.shape == theirs[k].shape and torch.equal(v, theirs[k])
            for k, v in mine.items())
        if not same:
            raise WeightsError(f"{path}: its {network.upper()} is not the one of weights '{name}' bit for bit; "
                               "nothing to share")
        model = {k: v for k, v in model.items() if k not in mine}
        sources[network] = {"weights": name, "sha256": origin.sha256}
    extra = {k: v for k, v in payload.items() if k not in ("format", "format_version", "config", "model")}
    config = ModelConfig.from_dict(payload["config"])
    return save_output_checkpoint(out, config, model, format_version=SHARED_CHECKPOINT_VERSION,
                                  **{**extra, "shared": sources})


def load_resolved(weights: str | os.PathLike | None = None, progress: ProgressFn | None = None
                  ) -> tuple[ModelConfig, dict, ResolvedWeights]:
    """Resolve, verify and read weights: ``(config, model state dict, where from)``; a network the
    file takes from another entry's file is read from there (:func:`with_shared_networks`)."""
    manifest = Manifest.load()
    resolved = resolve(weights, manifest, progress=progress)
    payload = read_checkpoint(resolved.path, resolved.sha256)
    try:
        config = ModelConfig.from_dict(payload["config"])
    except (TypeError, ValueError) as exc:
        raise WeightsError(f"{resolved.path}: bad model config in checkpoint: {exc}") from None
    return config, with_shared_networks(resolved.path, payload, manifest, progress), resolved
