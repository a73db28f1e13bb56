"""handtrack: marker-based hand tracking for rehabilitation with an RGB-D sensor.

The package follows the data flow: frames (from :mod:`drivers`) → marker
detection → calibration → augmented UKF with robust association → joint
angles, ROM and wrist pose → HDF5 and reports. The contract for marker order,
frames, kinematics and files is documented in ``docs/conventions.md``.

From Python: ``handtrack.open_recording``, ``calibrate``, ``track``, ``read_track``
(:mod:`handtrack.api`, imported on first use so that ``import handtrack.model.rotations``
loads nothing above it).
"""

__all__ = ["__version__", "calibrate", "load_calibration", "open_recording", "read_track",
           "save_calibration", "track"]

__version__ = "0.1.0"

_API_NAMES = frozenset(__all__) - {"__version__"}


def __getattr__(name: str):
    """PEP 562: the notebook functions of :mod:`handtrack.api`, imported on first use."""
    if name in _API_NAMES:
        from handtrack import api  # the one import from the top layer (tests/test_layers.py)

        return getattr(api, name)
    raise AttributeError(f"module 'handtrack' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | _API_NAMES)
