"""Atomic file writing, the one implementation every writer in geal uses.

A file is written to a temporary sibling and moved over the destination with ``os.replace``, so a
reader (or a run killed halfway) sees either the old file or the complete new one, never a
truncated one. The temporary file gets the permissions an ordinary ``open`` would give (0666 minus
the umask), since ``tempfile.mkstemp`` alone would leave every dataset, checkpoint and picture 0600.
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Callable


def _current_umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


@contextlib.contextmanager
def _temporary_sibling(path: Path):
    """Yields the name of a fresh temporary file next to ``path``; replaces ``path`` with it on success."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        os.chmod(tmp_name, 0o666 & ~_current_umask())
        yield tmp_name
        os.replace(tmp_name, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp_name)
        raise


@contextlib.contextmanager
def atomic_write(path, mode: str = "w", durable: bool = False, **open_kwargs):
    """Open a temporary file next to ``path``; on success it replaces ``path`` in one step.

    Args:
        path: destination file; its folder is created if missing.
        mode: "w" (text) or "wb" (binary).
        durable: also fsync before the rename (survives power loss; costs milliseconds per file,
            too slow for thousands of PIAD files).
        **open_kwargs: passed to ``open`` (encoding, newline, ...).
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write: mode must be 'w' or 'wb', got {mode!r}")
    with _temporary_sibling(Path(path)) as tmp_name:
        with open(tmp_name, mode, **open_kwargs) as handle:
            yield handle
            if durable:
                handle.flush()
                os.fsync(handle.fileno())


def atomic_write_text(path, text: str, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_write`): the benchmarks' tables and JSON."""
    with atomic_write(path, "w", encoding=encoding) as handle:
        handle.write(text)


def atomic_save(path, write: Callable[[str], object]) -> Path:
    """Atomic version of a library's own writer that wants a file name (``torch.save``,
    ``Figure.savefig``): ``write(tmp_name)`` fills the temporary file, which then replaces ``path``.

    Returns:
        ``path`` as a Path.
    """
    path = Path(path)
    with _temporary_sibling(path) as tmp_name:
        write(tmp_name)
    return path
