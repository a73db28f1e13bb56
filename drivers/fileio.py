"""Writing files so that a crash leaves either the complete file or none.

Everything handtrack writes goes to a hidden temporary name in the target
folder first and is moved into place with :func:`publish` once complete.
"""

from __future__ import annotations

__all__ = ["default_file_mode", "publish"]

import contextlib
import os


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
