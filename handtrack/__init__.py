"""handtrack: marker-based hand tracking for rehabilitation with an RGB-D sensor.

The package follows the data flow: frames (from :mod:`drivers`) → marker
detection → calibration → augmented UKF with robust association → joint
angles, ROM and wrist pose → HDF5 and reports. The contract for marker order,
frames, kinematics and files is documented in ``docs/conventions.md``.
"""

__all__ = ["__version__"]

__version__ = "0.1.0"
