"""Type and range checks of a frozen config dataclass's fields, for configs read from JSON or flags.

A JSON file can hold anything: ``"steps": "two"``, ``"flip": "no"`` (a true string), a width of
``16.5``. :func:`check_fields` compares every field with its annotation (``int``, ``float``,
``bool``, ``str``, ``X | None``, ``tuple[int, int]``, ``tuple[str, ...]``) and with the ranges
the class declares, and raises one line naming the field. Call it first in ``__post_init__``;
it also normalises what JSON cannot say exactly (a list becomes a tuple, an int for a float
field becomes a float), so the instance holds the annotated types.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from dataclasses import dataclass
from typing import Any, Mapping


@dataclass(frozen=True)
class Range:
    """Allowed numbers: ``low <= v <= high`` (a bound of None is open); ``above=True`` excludes ``low``."""

    low: float | None = None
    high: float | None = None
    above: bool = False

    def holds(self, value: float) -> bool:
        if self.low is not None and (value <= self.low if self.above else value < self.low):
            return False
        return self.high is None or value <= self.high

    def __str__(self) -> str:
        if self.low is not None and self.high is not None:
            return f"in ({self.low:g}, {self.high:g}]" if self.above else f"in [{self.low:g}, {self.high:g}]"
        if self.low is not None:
            return f"> {self.low:g}" if self.above else f">= {self.low:g}"
        return f"<= {self.high:g}"


POSITIVE = Range(0, above=True)  #: > 0
NON_NEGATIVE = Range(0)  #: >= 0
AT_LEAST_ONE = Range(1)  #: >= 1
FRACTION = Range(0, 1)  #: in [0, 1]

_TYPE_WORDS = {bool: "true or false", int: "an integer", float: "a finite number", str: "a string"}


def check_fields(config: Any, ranges: Mapping[str, Range] | None = None,
                 error: type[Exception] = ValueError) -> None:
    """Check (and normalise) every field of the frozen dataclass instance ``config``.

    Args:
        ranges: field name -> :class:`Range` of the field's value (each element for a tuple).
        error: the exception class raised (the config's own user-facing error).

    Raises:
        ``error``: ``"<field> must be <what>, got <value>"`` for the first field that fails.
    """
    hints = _hints(type(config))
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        try:
            checked = _check(value, hints[field.name])
        except TypeError as exc:
            raise error(f"{field.name} must be {exc}, got {value!r}") from None
        limits = (ranges or {}).get(field.name)
        if limits is not None and checked is not None:
            numbers = checked if isinstance(checked, tuple) else (checked,)
            if not all(limits.holds(number) for number in numbers):
                raise error(f"{field.name} must be {limits}, got {_show(checked)}")
        if checked is not value:
            object.__setattr__(config, field.name, checked)


@functools.lru_cache(maxsize=None)
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)  # string annotations evaluated once per class


def _show(value: Any) -> str:
    return "x".join(map(str, value)) if isinstance(value, tuple) else repr(value)


def _check(value: Any, annotation: Any) -> Any:
    """``value`` as the ``annotation`` type; TypeError(what was expected) when it is not one."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        for option in options:
            try:
                return _check(value, option)
            except TypeError:
                continue
        raise TypeError(" or ".join(_describe(a) for a in options) + (" or null" if type(None) in args else ""))
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise TypeError(_describe(annotation))
        if len(args) == 2 and args[1] is Ellipsis:
            element_types = [args[0]] * len(value)
            if not value:
                raise TypeError(_describe(annotation))
        elif len(value) != len(args):
            raise TypeError(_describe(annotation))
        else:
            element_types = list(args)
        try:
            return tuple(_check(item, kind) for item, kind in zip(value, element_types))
        except TypeError:
            raise TypeError(_describe(annotation)) from None
    return _scalar(value, annotation)


def _scalar(value: Any, kind: Any) -> Any:
    if kind is bool:
        if isinstance(value, bool):
            return value
    elif kind is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif kind is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            return value if isinstance(value, float) else float(value)
    elif kind is str:
        if isinstance(value, str):
            return value
    elif isinstance(value, kind):
        return value
    raise TypeError(_describe(kind))


def _describe(annotation: Any) -> str:
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a non-empty list of {_plural(args[0])}"
        return f"a list of {len(args)} {_plural(args[0])}"
    return _TYPE_WORDS.get(annotation, getattr(annotation, "__name__", str(annotation)))


def _plural(kind: Any) -> str:
    return {bool: "booleans", int: "integers", float: "numbers", str: "strings"}.get(kind, "values")
