"""Frame timing: the prediction interval from the frames' timestamps."""

from __future__ import annotations

__all__ = ["FrameClock"]


class FrameClock:
    """Turns frame timestamps (µs) into prediction intervals (s) at a nominal ``fps``, gaps capped at
    ``max_dt_s``."""

    def __init__(self, fps: float, max_dt_s: float) -> None:
        self.fps = fps
        self.max_dt_s = max_dt_s
        self._last_ts: int | None = None
        self._n_frames = 0

    def dt(self, timestamp_us: int | None) -> float:
        """Interval to the frame at ``timestamp_us``: 0 for the first frame, the nominal 1/fps when
        the timestamp is missing or not increasing, else the difference, at most ``max_dt_s``."""
        nominal = 1.0 / self.fps
        if self._n_frames == 0:
            dt = 0.0
        elif timestamp_us is None or self._last_ts is None or timestamp_us <= self._last_ts:
            dt = nominal
        else:
            dt = min((timestamp_us - self._last_ts) * 1e-6, self.max_dt_s)
        if timestamp_us is not None and (self._last_ts is None or timestamp_us > self._last_ts):
            self._last_ts = int(timestamp_us)
        self._n_frames += 1
        return dt
