"""Write outputs atomically: to a temporary file beside the target, then rename.

A crash or an error half-way never leaves a half-written output behind, and an
existing file at the target survives until the new one is complete.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterator


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path in the target's directory; rename it onto ``target`` on success.

    On any exception the temporary file is removed and ``target`` is untouched.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{target.name}.", suffix=suffix if suffix is not None else ".tmp", dir=target.parent
    )
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # mkstemp creates 0600 files: give the output the usual permissions (0666 & ~umask)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_path, 0o666 & ~umask)
        os.replace(tmp_path, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def write_text_atomic(target: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``target`` atomically (UTF-8)."""
    with atomic_path(target) as tmp:
        tmp.write_text(text, encoding="utf-8")


class AtomicH5Writer:
    """Base of the HDF5 writers (recordings, pose files): the file is built under a
    temporary name beside ``path`` and renamed onto it by :meth:`close`; :meth:`abort`
    (or an exception inside a ``with`` block) discards it and leaves ``path`` untouched.

    Subclasses write into ``self._f`` (an open ``h5py.File``) and count frames in ``self._n``.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        import h5py

        self.path = Path(path)
        self._stack = contextlib.ExitStack()
        self._tmp = self._stack.enter_context(atomic_path(self.path, suffix=".h5.tmp"))
        self._f = h5py.File(self._tmp, "w")
        self._n = 0
        self._closed = False

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def __len__(self) -> int:
        return self._n

    def close(self) -> Path:
        """Finish the file and rename it onto the target; returns the target path."""
        if self._closed:
            return self.path
        self._closed = True
        self._f.close()
        self._stack.close()  # atomic rename
        return self.path

    def abort(self) -> None:
        """Discard everything written; the target is left untouched."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(Exception):
            self._f.close()
        self._stack.__exit__(RuntimeError, RuntimeError("aborted"), None)
