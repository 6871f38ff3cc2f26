"""What the two run configs share: :class:`~depthcli.train.config.TrainConfig` (``depthmt train``)
and :class:`~depthcli.train.scan_config.ScanConfig` (``depthmt train-dg``).

Both are frozen dataclasses saved as JSON in their run folder; both refuse unknown keys (a typo
must not be ignored) and a missing ``out``, and name the file a bad field came from. No torch here.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, ClassVar

from ..errors import DataError


class RunConfig:
    """Mixin for a frozen dataclass of run options: JSON in and out, and the defaults the CLI shows."""

    #: what the messages call this config ("training", "train-dg")
    KIND: ClassVar[str] = "run"

    @classmethod
    def _upgrade(cls, data: dict[str, Any]) -> dict[str, Any]:
        """Fields of an older depthmt's config, read as today's (none by default)."""
        return dict(data)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types (tuples become lists); :meth:`from_dict` reads it back."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2) + "\n"

    @classmethod
    def from_dict(cls, data: dict[str, Any]):
        """Build from a dict (e.g. parsed JSON); lists become tuples in the field checks.

        Raises:
            DataError: an unknown key, no ``out``, or a value of the wrong type or range.
        """
        fields = cls._upgrade(data)
        known = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(fields) - set(known))
        if unknown:
            raise DataError(f"unknown {cls.KIND} config keys: {', '.join(unknown)} (known: {', '.join(known)})")
        if not fields.get("out"):
            raise DataError(f"{cls.KIND} config has no 'out' (the run folder); pass --out RUN_DIR")
        return cls(**fields)

    @classmethod
    def read(cls, path: str | Path, **overrides: Any):
        """Load a JSON file (a run folder's config, or one by hand); ``overrides`` win.

        Raises:
            DataError: unreadable file, not a JSON object, or a bad field (naming the file).
        """
        path = Path(path)
        try:
            fields = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise DataError(f"{path}: cannot read {cls.KIND} config JSON ({exc})") from None
        if not isinstance(fields, dict):
            raise DataError(f"{path}: {cls.KIND} config must be a JSON object of {cls.__name__} fields")
        try:
            return cls.from_dict({**fields, **overrides})
        except DataError as exc:
            raise DataError(f"{path}: {exc}") from None

    @classmethod
    def defaults(cls) -> dict[str, Any]:
        """Field name -> default value (``out`` has none): what the CLI shows and starts from."""
        return {f.name: f.default for f in dataclasses.fields(cls) if f.default is not dataclasses.MISSING}
