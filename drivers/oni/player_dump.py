"""Read every frame of an ``.oni`` file through OpenNI2's own player (a cross-check tool).

Each stream is read on its own freshly opened playback device, in manual
stepping mode (speed ``-1.0``): with a single stream open the player never
hands a frame to the other stream, so the sequence is exactly what the player
decodes, frame by frame. Run it in a subprocess (OpenNI2 may crash at exit)::

    python -m drivers.oni.player_dump FILE.oni OUT.npz

``OUT.npz`` holds ``color`` (N,H,W,3) uint8, ``depth`` (M,H,W) uint16,
``color_ts``/``depth_ts`` (µs), ``color_frame``/``depth_frame`` (frame
numbers), ``color_count``/``depth_count`` (the player's frame counts) and
``color_hfov``/``color_vfov`` (NaN when the player reports no FOV). A colour
stream that is not RGB888 gives ``color_raw`` (N, bytes) uint8 padded with
zeros, ``color_raw_size`` and ``color_format`` (OpenNI pixel format) instead.
"""

from __future__ import annotations

__all__ = ["dump", "player_frames"]

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RGB888 = 200  # ONI_PIXEL_FORMAT_RGB888


def _read_stream(openni2, path: str, kind: str, limit: int | None) -> dict[str, np.ndarray]:
    dev = openni2.Device.open_file(path.encode())
    out: dict[str, np.ndarray] = {}
    try:
        pb = dev.playback
        pb.set_speed(-1.0)
        pb.set_repeat_enabled(False)
        stream = dev.create_color_stream() if kind == "color" else dev.create_depth_stream()
        count = pb.get_number_of_frames(stream)
        n = count if limit is None else min(count, limit)
        try:
            hfov, vfov = stream.get_horizontal_fov(), stream.get_vertical_fov()
        except Exception:  # the player reports no FOV unless the file has xnFOV
            hfov = vfov = float("nan")
        stream.start()
        frames, stamps, numbers = [], [], []
        for _ in range(n):
            frame = stream.read_frame()
            h, w = frame.height, frame.width
            buf = np.frombuffer(bytes(frame.get_buffer_as_uint8()), dtype=np.uint8)
            fmt = int(frame.videoMode.pixelFormat)
            if kind == "color" and fmt != RGB888:
                frames.append(buf[: frame.dataSize].copy())   # the player's bytes as they are
            elif kind == "color":
                frames.append(buf[: h * w * 3].reshape(h, w, 3).copy())
            else:
                frames.append(buf[: h * w * 2].view("<u2").reshape(h, w).copy())
            stamps.append(frame.timestamp)
            numbers.append(frame.frameIndex)
        stream.stop()
        time.sleep(0.1)
        stream.close()
        if frames and frames[0].ndim == 1:      # not RGB888: raw bytes, padded to one length
            size = max(f.size for f in frames)
            out[f"{kind}_raw"] = np.stack([np.pad(f, (0, size - f.size)) for f in frames])
            out[f"{kind}_raw_size"] = np.array([f.size for f in frames])
            out[f"{kind}_format"] = np.array(fmt)
            frames = []
        out[kind] = np.stack(frames) if frames else np.zeros((0, 1, 1, 3) if kind == "color" else (0, 1, 1))
        out[f"{kind}_ts"] = np.array(stamps, dtype=np.int64)
        out[f"{kind}_frame"] = np.array(numbers, dtype=np.int64)
        out[f"{kind}_count"] = np.array(count)
        out[f"{kind}_hfov"] = np.array(hfov)
        out[f"{kind}_vfov"] = np.array(vfov)
    finally:
        dev.close()
    return out


def dump(path: str, out_path: str, limit: int | None = None, streams: tuple[str, ...] = ("color", "depth")) -> None:
    from drivers.openni2_lib import load_openni2
    openni2 = load_openni2()
    result: dict[str, np.ndarray] = {}
    for kind in streams:
        result.update(_read_stream(openni2, path, kind, limit))
    np.savez(out_path, **result)


def player_frames(path: str | os.PathLike[str], *, limit: int | None = None, timeout: float = 120.0,
                  streams: tuple[str, ...] = ("color", "depth")) -> dict[str, np.ndarray]:
    """Run :func:`dump` in a subprocess and return its arrays (raises ``RuntimeError`` on failure)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "frames.npz"
        cmd = [sys.executable, "-m", "drivers.oni.player_dump", str(path), str(out), ",".join(streams)]
        if limit is not None:
            cmd.append(str(limit))
        repo = str(Path(__file__).resolve().parents[2])
        env = dict(os.environ, PYTHONPATH=repo + os.pathsep + os.environ.get("PYTHONPATH", ""))
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env,
                              stdin=subprocess.DEVNULL)
        if not out.exists():
            raise RuntimeError(f"OpenNI2 player dump of {path} failed (exit {proc.returncode}): "
                               f"{proc.stderr.strip()[-2000:]}")
        with np.load(out) as data:
            return {k: data[k] for k in data.files}


if __name__ == "__main__":  # pragma: no cover - exercised through player_frames
    args = sys.argv[1:]
    kinds = tuple(args[2].split(",")) if len(args) > 2 else ("color", "depth")
    lim = int(args[3]) if len(args) > 3 else None
    dump(args[0], args[1], lim, kinds)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)
