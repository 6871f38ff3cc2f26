"""Shared CLI plumbing: the stderr console and turning expected errors into one line + exit code."""

from __future__ import annotations

import contextlib
import functools
import os
import sys
import warnings
from pathlib import Path
from typing import Callable, NoReturn

import click
from click.core import ParameterSource
from rich.console import Console
from rich.text import Text

from ..errors import DepthmtError, InputError, WeightsError

EXIT_OK, EXIT_SOME_FAILED, EXIT_USAGE, EXIT_WEIGHTS = 0, 1, 2, 3

console = Console(stderr=True, highlight=False, soft_wrap=True)


def error_line(message: str) -> None:
    """Print one ``error: ...`` line on stderr (message printed verbatim, no markup)."""
    console.print(Text.assemble(("error: ", "bold red"), message))


def fail(message: str, code: int) -> NoReturn:
    error_line(message)
    sys.exit(code)


def check_output_file(path: Path, option: str) -> None:
    """Refuse, before any work, an output file that cannot be written: a folder, under a file, unwritable."""
    if path.is_dir():
        fail(f"{path}: is a folder; give {option} a file name", EXIT_USAGE)
    folder = next((p for p in path.parents if p.exists()), Path("."))
    if not folder.is_dir():
        fail(f"{path}: {folder} is not a folder; choose another {option}", EXIT_USAGE)
    if not os.access(folder, os.W_OK | os.X_OK):
        fail(f"{path}: {folder} is not writable; choose another {option}", EXIT_USAGE)


def handle_errors(fn):
    """Run a command body, mapping the package's expected errors to one line and an exit code."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        from ..batch import UsageError

        try:
            return fn(*args, **kwargs)
        except WeightsError as exc:
            fail(str(exc), EXIT_WEIGHTS)
        except (UsageError, InputError) as exc:
            fail(str(exc), EXIT_USAGE)
        except DepthmtError as exc:
            fail(str(exc), EXIT_USAGE)
        except KeyboardInterrupt:
            fail("interrupted; outputs written so far are complete, rerun to continue", 130)

    return wrapper


@contextlib.contextmanager
def warnings_as_lines(show: Callable[[str], None], *always: type[Warning]):
    """Within the block, every warning is shown as ``show(str(message))`` (one line, no source).

    ``always`` lists warning categories to show every time, not once per place. The previous
    ``warnings.showwarning`` and filters come back on exit, so a caller of the command (a test,
    a program using ``CliRunner``) keeps its own.
    """
    with warnings.catch_warnings():
        for category in always:
            warnings.simplefilter("always", category)
        warnings.showwarning = lambda message, *args, **kwargs: show(str(message))
        yield


def run_config(config_class, config_file: Path | None, out: Path | None, flags: dict, to_field: dict):
    """A run config (``TrainConfig`` / ``ScanConfig``): its defaults, then the ``--config`` file,
    then the flags the user actually typed (``to_field``: click parameter -> (field, conversion)).

    Raises:
        DataError: a bad file or field (the config's own checks).
    """
    ctx = click.get_current_context()
    overrides = {}
    for name, value in flags.items():
        if ctx.get_parameter_source(name) is ParameterSource.COMMANDLINE:
            field, convert = to_field.get(name, (name, lambda v: v))
            overrides[field] = convert(value)
    if out is not None:
        overrides["out"] = str(out)
    if config_file is not None:
        return config_class.read(config_file, **overrides)
    return config_class.from_dict(overrides)
