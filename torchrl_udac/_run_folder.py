"""One run per folder: an exclusive lock on a run folder, and setting an old run aside.

:func:`lock_run_folder` holds ``fcntl.flock`` on ``<folder>/run.lock`` for as long as its block
runs; the lock goes with the process (a killed run leaves no stale lock), and a second process
that asks for it gets :class:`RunFolderBusyError` naming the holder's process id, which the
holder writes into the file. :func:`set_aside` moves a finished or crashed run's files into
``<folder>/replaced-<n>/`` before a new run writes anything, so that the folder never mixes
files of two runs and nothing is deleted.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

__all__ = ["LOCK_NAME", "RunFolderBusyError", "lock_run_folder", "set_aside"]

LOCK_NAME = "run.lock"
_SET_ASIDE_PREFIX = "replaced-"


class RunFolderBusyError(RuntimeError):
    """Another process holds the run folder's lock."""


@contextlib.contextmanager
def lock_run_folder(folder: str | os.PathLike) -> Iterator[Path]:
    """Creates ``folder`` if needed and holds its exclusive lock for the block.

    Raises:
        RunFolderBusyError: another process (or another open of the lock in this one) holds it.

    Examples:
        >>> import tempfile
        >>> folder = tempfile.mkdtemp()
        >>> with lock_run_folder(folder):
        ...     with lock_run_folder(folder):
        ...         pass
        Traceback (most recent call last):
        ...
        torchrl_udac._run_folder.RunFolderBusyError: ...
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_NAME
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            raise RunFolderBusyError(
                f"{folder} is in use by another run (process {holder} holds {path}); wait for "
                "it to finish, stop it, or pass another --output-dir."
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        try:
            yield folder
        finally:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def set_aside(folder: str | os.PathLike) -> Path | None:
    """Moves everything in ``folder`` but its lock and earlier set-aside runs into a fresh
    ``folder/replaced-<n>`` (the smallest free ``n``); returns it, or ``None`` when there was
    nothing to move.

    Examples:
        >>> import tempfile
        >>> folder = Path(tempfile.mkdtemp())
        >>> _ = (folder / "results.json").write_text("{}")
        >>> set_aside(folder).name, sorted(p.name for p in folder.iterdir())
        ('replaced-1', ['replaced-1'])
    """
    folder = Path(folder)
    entries = [
        p
        for p in folder.iterdir()
        if p.name != LOCK_NAME and not p.name.startswith(_SET_ASIDE_PREFIX)
    ]
    if not entries:
        return None
    n = 1
    while (folder / f"{_SET_ASIDE_PREFIX}{n}").exists():
        n += 1
    target = folder / f"{_SET_ASIDE_PREFIX}{n}"
    target.mkdir()
    for entry in entries:
        os.replace(entry, target / entry.name)
    return target
