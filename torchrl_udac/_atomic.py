"""Atomic file writes: write to a temporary file beside the target, then rename over it.

A reader (or a crash) never sees a half-written file: the target holds either its previous
contents or the new ones. The new file gets the mode an ordinary ``open(path, "w")`` would
give it (``0o666`` less the umask), not the private mode of :func:`tempfile.mkstemp`.
Folders cannot be renamed over a non-empty one; :func:`exchange_paths` swaps two in one step
where the system can.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch

__all__ = [
    "atomic_save_figure",
    "atomic_torch_save",
    "atomic_write_text",
    "exchange_paths",
    "save_pyplot_figure",
    "temporary_beside",
]

_AT_FDCWD = -100
_RENAME_EXCHANGE = 2
#: The errors by which ``renameat2`` says the system or filesystem cannot exchange.
_NO_EXCHANGE = {errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP}


def _current_umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


@contextlib.contextmanager
def temporary_beside(
    path: str | os.PathLike, suffix: str = ".tmp", *, parents: bool = False
) -> Iterator[str]:
    """Yields a temporary path in the target's folder; renames it onto ``path`` on success.

    On any exception the temporary file is removed and ``path`` is left as it was.
    ``parents``: create the target's folder if it is missing (otherwise that is an error).
    """
    target = os.path.abspath(os.fspath(path))
    folder = os.path.dirname(target)
    if parents:
        os.makedirs(folder, exist_ok=True)
    elif not os.path.isdir(folder):
        raise FileNotFoundError(f"cannot write {target}: the folder {folder} does not exist.")
    handle, temporary = tempfile.mkstemp(
        prefix=f".{os.path.basename(target)}.", suffix=suffix, dir=folder
    )
    os.close(handle)
    try:
        os.chmod(temporary, 0o666 & ~_current_umask())
        yield temporary
        os.replace(temporary, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.remove(temporary)
        raise


def atomic_write_text(path: str | os.PathLike, text: str, *, parents: bool = False) -> Path:
    """Writes ``text`` (UTF-8) to ``path`` atomically."""
    with temporary_beside(path, ".tmp", parents=parents) as temporary:
        with open(temporary, "w", encoding="utf-8", newline="") as file:
            file.write(text)
    return Path(path)


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> Path:
    """``torch.save`` to a temporary file beside ``path`` (flushed to disk), then rename it.

    The target's folder is created if missing.
    """
    with temporary_beside(path, ".tmp", parents=True) as temporary:
        with open(temporary, "wb") as handle:
            torch.save(obj, handle)
            handle.flush()
            os.fsync(handle.fileno())
    return Path(path)


def atomic_save_figure(figure: Any, path: str | os.PathLike, **savefig_kwargs: Any) -> Path:
    """Saves a Matplotlib figure as PNG to ``path`` atomically."""
    with temporary_beside(path, ".png") as temporary:
        figure.savefig(temporary, format="png", **savefig_kwargs)
    return Path(path)


def save_pyplot_figure(figure: Any, path: str | os.PathLike, **savefig_kwargs: Any) -> Path:
    """Saves a ``matplotlib.pyplot`` figure as PNG to ``path`` atomically (its folder made
    first), then closes it, also when saving fails, so that pyplot does not keep it."""
    import matplotlib.pyplot as plt

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    try:
        return atomic_save_figure(figure, path, **savefig_kwargs)
    finally:
        plt.close(figure)


def exchange_paths(first: str | os.PathLike, second: str | os.PathLike) -> bool:
    """Swaps two existing paths (files or folders) in one atomic step.

    After it, ``first`` holds what ``second`` held and the other way round; no moment exists
    at which either name is missing. It uses Linux's ``renameat2`` with ``RENAME_EXCHANGE``
    and returns ``False``, changing nothing, where the system or the filesystem has no such
    exchange (the caller then needs another way); other failures raise :class:`OSError`.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except AttributeError:  # a C library older than glibc 2.28
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p]
    renameat2.restype = ctypes.c_int
    source, target = os.fsencode(first), os.fsencode(second)
    if renameat2(_AT_FDCWD, source, _AT_FDCWD, target, _RENAME_EXCHANGE) == 0:
        return True
    code = ctypes.get_errno()
    if code in _NO_EXCHANGE:
        return False
    raise OSError(
        code,
        f"cannot exchange {os.fsdecode(source)} and {os.fsdecode(target)}: {os.strerror(code)}",
    )
