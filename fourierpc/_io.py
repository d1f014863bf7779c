"""Atomic writes, in one place: a file or a folder appears complete under its name, or not at all.

Everything fourierpc writes that a user could lose (checkpointed results, reports, converted recordings,
demonstration files, figures) goes through these helpers: the content is written to a temporary sibling
in the same folder (same file system) and renamed onto the target with ``os.replace`` only when writing
finished, so a crash or an interrupt never leaves a half-written file under the target name; the temporary
file is removed on failure.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

__all__ = ["atomic_folder", "atomic_path", "atomic_write_text", "folder_lock"]


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str = ".part") -> Iterator[Path]:
    """A temporary path beside ``path``, renamed onto it when the ``with`` block ends without an exception.

    Args:
        path: The destination file; missing parent folders are created.
        suffix: Suffix of the temporary name (``.<name>.<pid>.<random><suffix>``).

    Yields:
        The temporary path to write (it does not exist yet).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex}{suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        if tmp.is_dir():
            shutil.rmtree(tmp, ignore_errors=True)
        elif os.path.lexists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically, flushed to disk before the rename.

    The file gets the default permissions (the umask), unlike ``mkstemp``'s 0600.

    Args:
        path: Destination; missing parent folders are created.
        text: Content.

    Returns:
        The destination path.
    """
    with atomic_path(path, ".tmp") as tmp:
        with open(tmp, "x", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
    return Path(path)


@contextlib.contextmanager
def atomic_folder(path: str | os.PathLike[str], overwrite: bool = False) -> Iterator[Path]:
    """A temporary folder beside ``path``, renamed onto it when the ``with`` block ends without an exception.

    Args:
        path: The destination folder.
        overwrite: Replace an existing ``path`` (only once the new folder is complete).

    Yields:
        The temporary folder (empty) to fill.

    Raises:
        FileExistsError: If ``path`` exists and ``overwrite`` is false.
    """
    dst = Path(path)
    if dst.exists() and not overwrite:
        raise FileExistsError(f"{dst}: already exists (pass overwrite=True / --overwrite to replace it)")
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dst.name}.tmp-", dir=dst.parent))
    try:
        yield tmp
        if dst.exists():
            shutil.rmtree(dst)
        os.replace(tmp, dst)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


@contextlib.contextmanager
def folder_lock(path: str | os.PathLike[str], on_wait: Callable[[Path], None] | None = None) -> Iterator[bool]:
    """Hold an exclusive lock on ``path`` across processes while the ``with`` block runs.

    The lock is an ``fcntl.flock`` on ``.<name>.lock`` beside ``path`` (the file is created and kept, never
    removed, so that every process locks the same file). The operating system releases the lock when its
    holder exits, even when killed, so a crash leaves no stale lock. Where ``fcntl`` is missing (Windows)
    the block runs unlocked.

    Args:
        path: The file or folder to guard (it need not exist).
        on_wait: Called with the lock file's path once, before blocking, when another process holds the lock.

    Yields:
        Whether the lock had to be waited for (another process held it).
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not on POSIX
        yield False
        return
    dst = Path(path)
    dst.parent.mkdir(parents=True, exist_ok=True)
    lock = dst.parent / f".{dst.name}.lock"
    with open(lock, "a") as handle:
        waited = False
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            waited = True
            if on_wait is not None:
                on_wait(lock)
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX)
        try:
            yield waited
        finally:
            fcntl.flock(handle.fileno(), fcntl.LOCK_UN)
