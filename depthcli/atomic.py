"""Atomic file writes: a killed process never leaves a partial file, and nothing is clobbered unasked.

Bytes only; encoding images and depth maps is :mod:`depthcli.io`'s job.
"""

from __future__ import annotations

import os
import socket
import tempfile
from pathlib import Path

_TMP_SUFFIX = ".tmp"
#: assumed where the umask cannot be read (no ``/proc``): the usual default, giving 0o644 files
FALLBACK_UMASK = 0o022


def atomic_write(path: str | os.PathLike, data: bytes, overwrite: bool = False) -> bool:
    """Write ``data`` to ``path`` atomically.

    The bytes go to a temporary file in the same folder, which is then renamed into place
    (``overwrite=True``) or hard-linked there only if ``path`` does not exist yet
    (``overwrite=False``), so two processes never clobber each other's files and a killed
    process leaves at most a hidden ``.*.tmp`` file, never a partial output.

    Returns:
        True when written; False when ``path`` existed and ``overwrite`` is False.
    """
    path = Path(path)
    if not overwrite and path.exists():
        return False
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.{_tmp_tag()}.", suffix=_TMP_SUFFIX, dir=path.parent)
    try:
        os.fchmod(fd, new_file_mode())  # mkstemp makes 0600; outputs get what open() would give
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
    except BaseException:
        discard(tmp_name)
        raise
    return place(tmp_name, path, overwrite)


def temp_path(path: str | os.PathLike) -> Path:
    """A new empty hidden temporary file next to ``path`` that keeps its extension.

    For writers that need a file name rather than bytes and pick the container by the
    extension (OpenCV's ``VideoWriter``): write there, then :func:`place` it. A killed
    process leaves it for :func:`remove_stale_temps`, never a partial ``path``.
    """
    path = Path(path)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.{_tmp_tag()}.", suffix=_TMP_SUFFIX + path.suffix,
                                    dir=path.parent)
    try:
        os.fchmod(fd, new_file_mode())
    finally:
        os.close(fd)
    return Path(tmp_name)


def place(tmp: str | os.PathLike, path: str | os.PathLike, overwrite: bool = False) -> bool:
    """Move the finished temporary file ``tmp`` (same folder) to ``path``; ``tmp`` is gone afterwards.

    As :func:`atomic_write`: renamed over ``path`` with ``overwrite``, else hard-linked only if
    ``path`` does not exist yet.

    Returns:
        True when placed; False when ``path`` existed and ``overwrite`` is False.
    """
    path = Path(path)
    try:
        if overwrite:
            os.replace(tmp, path)
            return True
        try:
            os.link(tmp, path)
        except FileExistsError:
            return False
        except OSError:  # filesystems without hard links: best effort no-clobber
            if path.exists():
                return False
            os.replace(tmp, path)
        return True
    finally:
        discard(tmp)


def discard(tmp: str | os.PathLike) -> None:
    """Delete a temporary file if it is still there."""
    try:
        os.unlink(tmp)
    except FileNotFoundError:
        pass


def new_file_mode() -> int:
    """``0o666`` less the process umask: the mode a plain ``open(path, "w")`` would create.

    The umask is read from ``/proc/self/status`` (Linux). It is never read with ``os.umask``:
    that sets it, which races with other threads creating files. Where there is no ``/proc``
    (macOS, Windows), :data:`FALLBACK_UMASK` is assumed.
    """
    umask = FALLBACK_UMASK
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    umask = int(line.split()[1], 8)
                    break
    except (OSError, ValueError):
        pass
    return 0o666 & ~umask


def _tmp_tag() -> str:
    """Host and process id in temporary names, so stale files of dead processes can be found."""
    return f"depthmt-{socket.gethostname().replace('.', '_')}-{os.getpid()}"


def remove_stale_temps(folder: str | os.PathLike) -> int:
    """Delete temporary files that a killed depthmt process on this host left in ``folder``.

    Only files named by :func:`atomic_write` whose owning process no longer runs are removed,
    so a concurrent run's files in progress are never touched.

    Returns:
        The number of files removed.
    """
    host = socket.gethostname().replace(".", "_")
    removed = 0
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return 0
    for entry in entries:
        name = entry.name
        is_temp = name.endswith(_TMP_SUFFIX) or Path(name).stem.endswith(_TMP_SUFFIX)  # see temp_path
        if not (name.startswith(".") and is_temp and f".depthmt-{host}-" in name):
            continue
        try:
            pid = int(name.split(f".depthmt-{host}-", 1)[1].split(".", 1)[0])
        except (IndexError, ValueError):
            continue
        if pid == os.getpid() or _pid_alive(pid):
            continue
        try:
            os.unlink(entry.path)
            removed += 1
        except OSError:
            pass
    return removed


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
