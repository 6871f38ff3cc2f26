"""Error types for expected failures.

Every expected failure (a bad file, missing weights, a wrong bit depth) is raised as a
`DepthmtError` subclass whose message is one readable line naming the file and the fix.
The CLI prints that line; anything else reaching the user is a bug.
"""

from __future__ import annotations

import sys
from typing import Callable


class DepthmtError(Exception):
    """Base class of the package's expected, user-facing errors."""


class InputError(DepthmtError, ValueError):
    """An input file or array cannot be used (unreadable, wrong format, bad values)."""


class WeightsError(DepthmtError):
    """Weights cannot be found, fail their checksum, or are unsafe to load."""


class ManifestError(WeightsError):
    """`weights_manifest.json` is not valid JSON or misses a required field."""


class DataError(DepthmtError):
    """A dataset root is missing or does not have the expected layout."""


def main_reporting_errors(main: Callable[[], None]) -> None:
    """Run a script's ``main``; an expected failure prints its one line to stderr and exits with 2.

    For the scripts under ``benchmarks/``, which parse their own arguments: a missing weights
    file or dataset there says what is wrong as the ``depthmt`` commands do, without a traceback.
    """
    try:
        main()
    except DepthmtError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
