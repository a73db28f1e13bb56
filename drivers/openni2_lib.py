"""Finding and loading libOpenNI2 for the ``primesense`` bindings.

The bindings' ``openni2.initialize(dir)`` loads ``dir/libOpenNI2.so`` and
OpenNI2 then looks for its drivers in ``dir/OpenNI2/Drivers``. Debian's
runtime package ships only ``libOpenNI2.so.0`` (the ``-dev`` package adds the
unversioned link), so when the directory holds only the versioned file we
build a private directory of symbolic links in the user's cache and load from
there. Search order: the explicit ``redist`` argument, ``$OPENNI2_REDIST``,
then the Debian/Ubuntu multiarch locations.
"""

from __future__ import annotations

__all__ = ["INSTALL_HINT", "candidate_dirs", "load_openni2", "locate"]

import hashlib
import os
import platform
from pathlib import Path

from drivers.errors import OpenNI2NotFoundError

INSTALL_HINT = (
    "OpenNI2 is not installed: on Debian/Ubuntu run 'sudo apt-get install libopenni2-0' "
    "(or set OPENNI2_REDIST to the folder holding libOpenNI2.so)"
)

_MULTIARCH = {"x86_64": "x86_64-linux-gnu", "aarch64": "aarch64-linux-gnu", "armv7l": "arm-linux-gnueabihf"}


def candidate_dirs(redist: str | os.PathLike[str] | None = None) -> list[Path]:
    """Folders searched for libOpenNI2, in order."""
    dirs: list[Path] = []
    if redist:
        dirs.append(Path(redist))
    env = os.environ.get("OPENNI2_REDIST")
    if env:
        dirs.append(Path(env))
    arch = _MULTIARCH.get(platform.machine())
    if arch:
        dirs.append(Path("/usr/lib") / arch)
    dirs += [Path("/usr/lib"), Path("/usr/local/lib")]
    return dirs


def _library_in(folder: Path) -> Path | None:
    for name in ("libOpenNI2.so", "libOpenNI2.so.0"):
        if (folder / name).is_file():
            return folder / name
    return None


def _drivers_dir(folder: Path) -> Path | None:
    drivers = folder / "OpenNI2" / "Drivers"
    return drivers if drivers.is_dir() else None


def locate(redist: str | os.PathLike[str] | None = None) -> Path:
    """Return a folder that ``openni2.initialize`` accepts.

    Raises :class:`OpenNI2NotFoundError` with install instructions when no
    library is found; an explicit ``redist`` that holds no library is an
    error of its own (it is never silently skipped).
    """
    if redist is not None and _library_in(Path(redist)) is None:
        raise OpenNI2NotFoundError(f"{redist}: no libOpenNI2.so or libOpenNI2.so.0 in this folder")
    for folder in candidate_dirs(redist):
        lib = _library_in(folder)
        if lib is None:
            continue
        drivers = _drivers_dir(folder)
        if drivers is None:
            raise OpenNI2NotFoundError(
                f"{folder}: libOpenNI2 found but its drivers folder OpenNI2/Drivers is missing")
        if lib.name == "libOpenNI2.so":
            return folder
        return _link_dir(lib, drivers.parent)
    raise OpenNI2NotFoundError(INSTALL_HINT)


def _link_dir(lib: Path, openni2_dir: Path) -> Path:
    """A cache folder with ``libOpenNI2.so`` and ``OpenNI2/`` linked to the real files."""
    real = lib.resolve()
    key = hashlib.sha1(str(real).encode()).hexdigest()[:12]
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "handtrack" / f"openni2-{key}"
    base.mkdir(parents=True, exist_ok=True)
    for name, target in (("libOpenNI2.so", real), ("OpenNI2", openni2_dir.resolve())):
        link = base / name
        if link.is_symlink() and Path(os.readlink(link)) == target:
            continue
        tmp = base / f".{name}.{os.getpid()}"
        if tmp.is_symlink() or tmp.exists():
            tmp.unlink()
        tmp.symlink_to(target)
        os.replace(tmp, link)
    return base


def load_openni2(redist: str | os.PathLike[str] | None = None):
    """Import the bindings and initialise OpenNI2 once; return the ``openni2`` module.

    Calling it again is cheap (the bindings keep the loaded library).
    """
    try:
        from primesense import openni2
    except ImportError as exc:  # pragma: no cover - a broken install
        raise OpenNI2NotFoundError(f"the Python bindings 'primesense' are missing ({exc}); "
                                   "reinstall handtrack") from exc
    if openni2.is_initialized():
        return openni2
    folder = locate(redist)
    try:
        openni2.initialize(str(folder))
    except Exception as exc:  # the bindings raise a generic InitializationError
        raise OpenNI2NotFoundError(f"{folder}: OpenNI2 could not be loaded ({exc})") from exc
    return openni2
