"""The scratch copy of a dataset: a memory-mapped TensorDict in a fresh temporary folder whose
disk space is reserved up front, removed with the TensorDict, at exit, or (after a ``kill -9``)
by the next process that makes one."""

from __future__ import annotations

import errno
import os
import shutil
import socket
import tempfile
import weakref

from tensordict import TensorDict

__all__ = ["remove_stale_scratch", "scratch_copy"]

_SCRATCH_PREFIX = "udac-"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def _scratch_owner() -> str:
    """``<pid>@<host>@``: whose scratch copy a folder is (the host keeps machines that share a
    temporary folder apart)."""
    return f"{os.getpid()}@{socket.gethostname().replace('@', '_')}@"


def remove_stale_scratch(scratch_dir: str | os.PathLike | None = None) -> list[str]:
    """Removes the scratch copies (``udac-<pid>@<host>@...`` folders) that processes of this
    host no longer alive left in ``scratch_dir`` (default: the system temporary folder), e.g.
    after a ``kill -9``; returns the removed paths. Copies of live processes or of other hosts,
    and other files, are left alone.
    """
    parent = tempfile.gettempdir() if scratch_dir is None else os.fspath(scratch_dir)
    host = _scratch_owner().split("@")[1]
    removed = []
    try:
        names = os.listdir(parent)
    except OSError:
        return removed
    for name in names:
        parts = name[len(_SCRATCH_PREFIX) :].split("@", 2)
        if not name.startswith(_SCRATCH_PREFIX) or len(parts) != 3 or parts[1] != host:
            continue
        path = os.path.join(parent, name)
        if parts[0].isdigit() and not _pid_alive(int(parts[0])) and os.path.isdir(path):
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
    return removed


def _make_scratch(scratch_dir: str | os.PathLike | None, dataset_id: str) -> str:
    if scratch_dir is not None:
        os.makedirs(scratch_dir, exist_ok=True)
    remove_stale_scratch(scratch_dir)
    prefix = _SCRATCH_PREFIX + _scratch_owner() + dataset_id.replace("/", "_") + "-"
    return tempfile.mkdtemp(prefix=prefix, dir=scratch_dir)


def _scratch_full_error(folder: str, needed: int, free: int | None) -> OSError:
    have = "" if free is None else f", {free / 2**20:.1f} MiB free"
    return OSError(
        errno.ENOSPC,
        f"Not enough space for the dataset's scratch copy in {os.path.dirname(folder)} "
        f"({needed / 2**20:.1f} MiB needed{have}). Free some space, or point TMPDIR (or "
        "scratch_dir=) to a disk with room.",
    )


def _reserve(folder: str, needed: int) -> None:
    """Allocates the memory-mapped files' blocks now, so that a full disk is an error here
    rather than a SIGBUS at the first write into a page the disk cannot hold."""
    free = shutil.disk_usage(folder).free
    if free < needed:
        raise _scratch_full_error(folder, needed, free)
    for parent, _, files in os.walk(folder):
        for name in files:
            path = os.path.join(parent, name)
            size = os.path.getsize(path)
            if size == 0 or not hasattr(os, "posix_fallocate"):
                continue
            fd = os.open(path, os.O_RDWR)
            try:
                os.posix_fallocate(fd, 0, size)
            except OSError as err:
                if err.errno in (errno.ENOSPC, errno.EDQUOT):
                    raise _scratch_full_error(folder, needed, None) from err
                if err.errno not in (errno.EOPNOTSUPP, errno.EINVAL, errno.ENOSYS):
                    raise
            finally:
                os.close(fd)


def _scratch_copy(
    layout: TensorDict, scratch_dir: str | os.PathLike | None, dataset_id: str
) -> TensorDict:
    """A memory-mapped TensorDict like ``layout`` in a fresh scratch folder, its disk space
    reserved; the folder is removed with the TensorDict (or at once on an error)."""
    prefix = _make_scratch(scratch_dir, dataset_id)
    try:
        td = layout.memmap_like(prefix)
        _reserve(prefix, int(layout.bytes()))
    except OSError as err:
        shutil.rmtree(prefix, ignore_errors=True)
        if err.errno in (errno.ENOSPC, errno.EDQUOT) and "scratch copy" not in str(err):
            raise _scratch_full_error(prefix, int(layout.bytes()), None) from err
        raise
    except BaseException:
        shutil.rmtree(prefix, ignore_errors=True)
        raise
    weakref.finalize(td, shutil.rmtree, prefix, True)
    return td


scratch_copy = _scratch_copy
