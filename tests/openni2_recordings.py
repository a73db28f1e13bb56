"""Test helper: recordings made by OpenNI2's own Recorder from the ``Dummy`` device.

``record_with_openni2(path, frames=N, lossy=...)`` writes a *raw* recording
(exactly what OpenNI2's Recorder produces: not repaired, not verified) with
exactly ``N`` colour and ``N`` depth frames, 320×240 @ 30, in a subprocess
(OpenNI2 can crash at interpreter exit after a device was opened). Lossless
uses the Recorder's PNG-like 16zT depth and uncompressed colour; lossy uses
JPEG colour. Such raw ``Dummy`` recordings lack the cropping property, so
OpenNI2's player drops all their frames until ``drivers.oni.repair.ensure_playable``
has been run on them.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

_ONE_STREAM_SCRIPT = r"""
import json, os, sys, time
from drivers.openni2_lib import load_openni2
args = json.loads(sys.argv[1])
o = load_openni2()
device = o.Device(args["uri"].encode())
stream = device.create_color_stream() if args["stream"] == "color" else device.create_depth_stream()
rec = o.Recorder(args["path"].encode())
rec.attach(stream, args["lossy"])
rec.start()
time.sleep(0.1)
stream.start()
n = 0
while n < args["frames"]:
    if o.wait_for_any_stream([stream], 2.0) is None:
        break
    stream.read_frame().close()
    n += 1
rec.stop()
stream.stop()
time.sleep(0.1)
rec.close()
stream.close()
sys.stdout.write(json.dumps({args["stream"]: n}) + "\n")
sys.stdout.flush()
os._exit(0)
"""

_SCRIPT = r"""
import json, os, sys
from drivers.recorder import record_oni
args = json.loads(sys.argv[1])
try:
    result = record_oni(args["path"], uri=args["uri"], frames=args["frames"], lossy=args["lossy"],
                        overwrite=True, repair=False, verify=False)
    out = {"color": result.color_frames, "depth": result.depth_frames}
    code = 0
except Exception as exc:
    out = {"error": f"{type(exc).__name__}: {exc}"}
    code = 1
sys.stdout.write(json.dumps(out) + "\n")
sys.stdout.flush()
os._exit(code)
"""


def record_with_openni2(path: str | os.PathLike[str], *, frames: int, lossy: bool,
                        uri: str = "Dummy", attempts: int = 3) -> Path:
    """Record ``frames`` colour+depth frames from ``uri`` to ``path`` with OpenNI2's Recorder; return the path.

    The per-stream counts are checked with OpenNI2's player; a run that
    caught one frame too many (a stream stopped late on a loaded machine) is
    retried, up to ``attempts`` times, then :class:`RuntimeError`.
    """
    path = Path(path)
    last = ""
    for _ in range(attempts):
        proc = subprocess.run([sys.executable, "-c", _SCRIPT,
                               json.dumps({"path": str(path), "uri": uri, "frames": int(frames),
                                           "lossy": bool(lossy)})],
                              capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
        lines = proc.stdout.strip().splitlines()
        last = lines[-1] if lines else proc.stderr.strip()[-500:]
        try:
            out = json.loads(last)
        except ValueError:
            continue
        if "error" in out:
            raise RuntimeError(f"recording {path} failed: {out['error']}")
        if out["color"] == frames and out["depth"] == frames:
            return path
    raise RuntimeError(f"recording {path} with exactly {frames} frames per stream failed: {last}")


def record_one_stream_with_openni2(path: str | os.PathLike[str], *, stream: str, frames: int,
                                   lossy: bool = False, uri: str = "Dummy") -> Path:
    """A raw OpenNI2 recording holding only the ``"color"`` or only the ``"depth"`` stream
    (at least ``frames`` frames), for the one-stream-missing cases."""
    path = Path(path)
    proc = subprocess.run([sys.executable, "-c", _ONE_STREAM_SCRIPT,
                           json.dumps({"path": str(path), "uri": uri, "frames": int(frames),
                                       "lossy": bool(lossy), "stream": stream})],
                          capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    if proc.returncode != 0 or not path.is_file():
        raise RuntimeError(f"one-stream recording {path} failed: {proc.stderr.strip()[-500:]}")
    return path


# -- what OpenNI2's Dummy device draws (Source/Drivers/DummyDevice), as a reference --------------
DUMMY_WIDTH, DUMMY_HEIGHT = 320, 240


def _dummy_centres(frame_id: int, start: tuple[int, int], step: tuple[int, int]) -> tuple[int, int]:
    """Disc centre in frame ``frame_id`` (1-based): it moves by ``step`` per frame and bounces off the edges."""
    x, y = start
    dx, dy = step
    for _ in range(frame_id - 1):
        x, y = x + dx, y + dy
        if x < abs(dx) or x > DUMMY_WIDTH - 1 - abs(dx):
            dx = -dx
        if y < abs(dy) or y > DUMMY_HEIGHT - 1 - abs(dy):
            dy = -dy
    return x, y


def _disc(cx: int, cy: int) -> tuple:
    y, x = np.mgrid[0:DUMMY_HEIGHT, 0:DUMMY_WIDTH]
    inside = ((x - cx) ** 2 + (y - cy) ** 2 < 70) & (abs(x - cx) <= 10) & (abs(y - cy) <= 10)
    return x, y, inside


def dummy_depth_at(cx: int, cy: int) -> "np.ndarray":
    """(240, 320) uint16: Dummy's depth picture, a disc of depth 1000 + 3(x − y) mm centred at
    (cx, cy), top row 2000 mm. (Its centre moves by (1, 1) per frame but is not tied to the
    frame index exactly, so tests locate it with :func:`match_dummy_depth`.)"""
    x, y, inside = _disc(cx, cy)
    depth = np.where(inside, 1000 + 3 * (x - y), 0).astype(np.uint16)
    depth[0, :] = 2000
    return depth


def match_dummy_depth(depth: "np.ndarray") -> tuple[int, int] | None:
    """The disc centre (cx, cy) for which ``depth`` equals :func:`dummy_depth_at` exactly, else None."""
    ys, xs = np.nonzero(depth[1:])
    if len(xs) == 0:
        return None
    cx0, cy0 = int(round(xs.mean())), int(round(ys.mean() + 1))
    for cy in range(cy0 - 4, cy0 + 5):
        for cx in range(cx0 - 4, cx0 + 5):
            if np.array_equal(depth, dummy_depth_at(cx, cy)):
                return cx, cy
    return None


def dummy_rgb_at(cx: int, cy: int) -> "np.ndarray":
    """(240, 320, 3) uint8: Dummy's colour picture, a disc coloured by position (r = 255x/320,
    g = 255y/240, b = 255(320−x)/320) centred at (cx, cy); pixel (0, 0) has blue 255."""
    x, y, inside = _disc(cx, cy)
    rgb = np.zeros((DUMMY_HEIGHT, DUMMY_WIDTH, 3), np.uint8)
    rgb[..., 0] = np.where(inside, (255 * (x / DUMMY_WIDTH)).astype(int) & 0xFF, 0)
    rgb[..., 1] = np.where(inside, (255 * (y / DUMMY_HEIGHT)).astype(int) & 0xFF, 0)
    rgb[..., 2] = np.where(inside, (255 * ((DUMMY_WIDTH - x) / DUMMY_WIDTH)).astype(int) & 0xFF, 0)
    rgb[0, 0, 2] = 255
    return rgb


def dummy_rgb(frame_id: int) -> "np.ndarray":
    """The colour picture of Dummy's frame ``frame_id`` (disc centre (160 − 3(f−1), 120 + (f−1)), bouncing).

    Dummy's picture runs on from the moment the stream is created, not from the
    first delivered frame, so tests use :func:`match_dummy_rgb` to find the
    picture's number (it advances with the frames).
    """
    return dummy_rgb_at(*_dummy_centres(frame_id, (160, 120), (-3, 1)))


def match_dummy_rgb(rgb: "np.ndarray", *, max_frame: int = 200, mean_error: float = 0.0) -> int | None:
    """The frame number f whose Dummy colour picture matches ``rgb``: exactly (``mean_error=0``),
    or with a mean absolute difference ≤ ``mean_error`` (for JPEG); None when no frame matches.
    Only f near the disc's centroid are tried (the centre moves by (−3, +1) per frame)."""
    mask = rgb.astype(np.int32).sum(axis=-1) > 60
    mask[0, 0] = False
    ys, _ = np.nonzero(mask)
    if len(ys) == 0:
        return None
    guess = int(round(ys.mean())) - 120 + 1
    best, best_error = None, np.inf
    for f in range(max(1, guess - 4), min(max_frame, guess + 5) + 1):
        diff = np.abs(rgb.astype(np.int16) - dummy_rgb(f).astype(np.int16))
        error = 0.0 if not diff.any() else float(diff.mean()) if mean_error > 0 else np.inf
        if error < best_error:
            best, best_error = f, error
    return best if best_error <= mean_error else None
