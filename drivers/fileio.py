"""Writing files so that a crash leaves either the complete file or none.

Everything handtrack writes goes to a hidden temporary name in the target
folder first (:func:`atomic_path`) and is moved into place with :func:`publish` once complete.
"""

from __future__ import annotations

__all__ = ["default_file_mode", "publish", "atomic_path"]

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterator


def default_file_mode() -> int:
    """The permissions a newly created file gets under the current umask (``0o666 & ~umask``)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def publish(tmp: str | os.PathLike[str], path: str | os.PathLike[str]) -> None:
    """Give ``tmp`` ordinary permissions (``mkstemp`` makes 0600) and rename it to ``path`` atomically."""
    with contextlib.suppress(OSError):
        os.chmod(tmp, default_file_mode())
    os.replace(tmp, path)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], *, prefix: str | None = None, suffix: str = ".tmp",
                mode: int | None = None) -> Iterator[Path]:
    """Yield an exclusive temporary file beside ``path`` (created empty); when the block succeeds it
    is renamed to ``path`` (with :func:`publish`, or given ``mode`` first if not None), and when the
    block fails it is removed.

    The temporary name is ``<prefix><random><suffix>`` in ``path``'s folder (default prefix
    ``.<name>.``), so the rename never crosses a file system.
    """
    path = Path(path)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}." if prefix is None else prefix, suffix=suffix,
                                    dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        if mode is None:
            publish(tmp, path)
        else:
            os.chmod(tmp, mode)
            os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
