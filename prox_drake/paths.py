"""Project-local locations and atomic file writing.

Heavy derived assets (the ANNY cache, SDF grids) live in ``<repo>/.cache`` (git-ignored),
or wherever ``PROX_DRAKE_CACHE`` points.  Every output file is written atomically: to a
temporary file in the same directory, then ``os.replace``d, so an interrupted run never
leaves a partial file behind and a rerun can trust that every file it sees is complete.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
_UMASK = os.umask(0)
os.umask(_UMASK)


def cache_dir(*parts: str) -> Path:
    """Return (and create) a folder inside the project cache.

    The root is ``$PROX_DRAKE_CACHE`` if set, else ``<repo>/.cache``.
    """
    root = Path(os.environ.get("PROX_DRAKE_CACHE", REPO_ROOT / ".cache"))
    path = root.joinpath(*parts)
    path.mkdir(parents=True, exist_ok=True)
    return path


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb") -> Iterator[io.IOBase]:
    """Open ``path`` for writing so that it appears only once completely written.

    Creates parent folders.  On an exception the temporary file is removed and the
    previous content of ``path`` (if any) is left untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600 files; give results normal permissions
    try:
        with os.fdopen(fd, mode) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def exclusive_lock(path: str | os.PathLike, what: str = "folder") -> Iterator[None]:
    """Hold ``fcntl.flock`` on ``path`` (created if missing) for the ``with`` block, or raise
    ``LockedError`` at once if another process holds it (non-blocking: a second run on the same
    output refuses instead of waiting or fitting the same frames twice).

    The kernel drops the lock when the holder dies, so a killed run never leaves it stale.  The
    file keeps the holder's pid, for the message.
    """
    import fcntl

    from prox_drake.errors import LockedError

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666 & ~_UMASK)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:  # BlockingIOError (held), or a filesystem without flock
        try:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
        finally:
            os.close(fd)
        raise LockedError(path.parent, f"{what} in use by another run (pid {holder}, lock file {path.name}); "
                                       "wait for it to finish or choose another --out") from None
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def atomic_save_npz(path: str | os.PathLike, **arrays: Any) -> None:
    """``np.savez_compressed`` written atomically (no pickles: object arrays are refused)."""
    for key, value in arrays.items():
        if np.asarray(value).dtype == object:
            raise TypeError(f"refusing to save object array {key!r} to {path}")
    with atomic_open(path, "wb") as handle:
        np.savez_compressed(handle, **arrays)


def atomic_save_npy(path: str | os.PathLike, array: np.ndarray) -> None:
    """``np.save`` written atomically."""
    with atomic_open(path, "wb") as handle:
        np.save(handle, np.asarray(array), allow_pickle=False)


def atomic_write_json(path: str | os.PathLike, obj: Any, indent: int | None = 2) -> None:
    """Write JSON atomically."""
    with atomic_open(path, "w") as handle:
        json.dump(obj, handle, indent=indent)
        handle.write("\n")


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write text atomically."""
    with atomic_open(path, "w") as handle:
        handle.write(text)
