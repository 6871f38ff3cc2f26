"""The weights manifest: ``weights_manifest.json`` parsed and checked, and where user files live.

JSON in, frozen dataclasses out; nothing here reads a checkpoint (that is :mod:`depthcli.weights`).
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .config import ModelConfig
from .errors import ManifestError
from .legacy import filter_model_config

MANIFEST_VERSION = 1
MANIFEST_NAME = "weights_manifest.json"
PACKAGE_DIR = Path(__file__).resolve().parent
PACKAGE_MANIFEST = PACKAGE_DIR / MANIFEST_NAME
_SHA256_RE = re.compile(r"^[0-9a-f]{64}$")


def home_dir() -> Path:
    """``$DEPTHMT_HOME``, else the user cache dir (``$XDG_CACHE_HOME/depthmt``)."""
    env = os.environ.get("DEPTHMT_HOME")
    if env:
        return Path(env).expanduser()
    cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(cache) / "depthmt"


@dataclass(frozen=True)
class WeightsEntry:
    """One named entry of ``weights_manifest.json``.

    ``file`` is None for an architecture-only entry (documents a config, no weights exist).
    """

    name: str
    file: str | None
    sha256: str | None
    size: int | None
    urls: tuple[str, ...]
    config: ModelConfig
    trained_on: str
    metrics: dict[str, Any]
    license: str
    extra: dict[str, Any] = field(default_factory=dict)


_REQUIRED_FIELDS = ("file", "sha256", "size", "urls", "config", "trained_on", "metrics", "license")


def _parse_entry(name: str, raw: Any, where: str) -> WeightsEntry:
    def bad(what: str) -> ManifestError:
        return ManifestError(f"{where}: entry '{name}': {what}")

    if not isinstance(raw, dict):
        raise bad("must be a JSON object")
    for key in _REQUIRED_FIELDS:
        if key not in raw:
            raise bad(f"missing field '{key}'")
    file = raw["file"]
    if file is not None:
        if not isinstance(file, str) or not file or file != os.path.basename(file) or file in (".", ".."):
            raise bad(f"field 'file' must be a plain file name inside the weights folder, got {file!r}")
        if not isinstance(raw["sha256"], str) or not _SHA256_RE.match(raw["sha256"]):
            raise bad("field 'sha256' must be the full 64-character lowercase hex sha256 of the file")
        if not isinstance(raw["size"], int) or raw["size"] <= 0:
            raise bad("field 'size' must be the file size in bytes")
    if not isinstance(raw["urls"], list) or not all(isinstance(u, str) for u in raw["urls"]):
        raise bad("field 'urls' must be a list of strings (may be empty)")
    if not isinstance(raw["config"], dict):
        raise bad("field 'config' must be an object of model config fields")
    try:
        config = ModelConfig.from_dict(filter_model_config(raw["config"]))
    except (TypeError, ValueError) as exc:
        raise bad(f"field 'config': {exc}") from None
    if not isinstance(raw["metrics"], dict):
        raise bad("field 'metrics' must be an object")
    for key in ("trained_on", "license"):
        if not isinstance(raw[key], str):
            raise bad(f"field '{key}' must be a string")
    extra = {k: v for k, v in raw.items() if k not in _REQUIRED_FIELDS}
    return WeightsEntry(
        name=name,
        file=file,
        sha256=raw["sha256"] if file is not None else None,
        size=raw["size"] if file is not None else None,
        urls=tuple(raw["urls"]),
        config=config,
        trained_on=raw["trained_on"],
        metrics=raw["metrics"],
        license=raw["license"],
        extra=extra,
    )


@dataclass(frozen=True)
class Manifest:
    """Parsed manifest: named entries and the ``default`` alias."""

    default: str | None
    entries: dict[str, WeightsEntry]
    sources: tuple[Path, ...]

    @classmethod
    def parse(cls, text: str, where: str = MANIFEST_NAME) -> "Manifest":
        """Parse and validate manifest JSON text. Raises :class:`ManifestError` naming the field."""
        try:
            raw = json.loads(text)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ManifestError(f"{where}: not valid JSON ({exc})") from None
        if not isinstance(raw, dict):
            raise ManifestError(f"{where}: must be a JSON object")
        for key in ("format_version", "default", "weights"):
            if key not in raw:
                raise ManifestError(f"{where}: missing field '{key}'")
        if raw["format_version"] != MANIFEST_VERSION:
            raise ManifestError(
                f"{where}: format_version {raw['format_version']!r} is not supported (this depthmt reads "
                f"{MANIFEST_VERSION}); upgrade depthmt"
            )
        if not isinstance(raw["weights"], dict):
            raise ManifestError(f"{where}: field 'weights' must be an object of named entries")
        entries = {name: _parse_entry(name, value, where) for name, value in raw["weights"].items()}
        default = raw["default"]
        if default is not None and (not isinstance(default, str) or default not in entries):
            raise ManifestError(f"{where}: field 'default' names {default!r}, which is not an entry")
        return cls(default=default, entries=entries, sources=(Path(where),))

    @classmethod
    def load(cls, path: str | os.PathLike | None = None) -> "Manifest":
        """The package manifest, merged with ``$DEPTHMT_HOME/weights_manifest.json`` if present.

        Entries of the user manifest (e.g. weights a user trained and registered) are added
        to, and override, the package's; its ``default``, when set, wins.
        """
        if path is not None:
            return cls._read(Path(path))
        manifest = cls._read(PACKAGE_MANIFEST)
        user = home_dir() / MANIFEST_NAME
        if user.is_file():
            extra = cls._read(user)
            manifest = Manifest(
                default=extra.default or manifest.default,
                entries={**manifest.entries, **extra.entries},
                sources=manifest.sources + extra.sources,
            )
        return manifest

    @classmethod
    def _read(cls, path: Path) -> "Manifest":
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ManifestError(f"{path}: cannot be read ({exc.strerror or exc})") from None
        return cls.parse(text, str(path))

