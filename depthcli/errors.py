"""Error types for expected failures.

Every expected failure (a bad file, missing weights, a wrong bit depth) is raised as a
`DepthmtError` subclass whose message is one readable line naming the file and the fix.
The CLI prints that line; anything else reaching the user is a bug.
"""

from __future__ import annotations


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
