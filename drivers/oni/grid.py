"""Depth onto the colour grid when the two streams were recorded at sizes an integer factor apart."""

from __future__ import annotations

import numpy as np

__all__ = ["depth_step", "resample_depth", "describe_step"]


def depth_step(color_size: tuple[int, int], depth_size: tuple[int, int]) -> tuple[str, int] | None:
    """``("down", k)`` when depth is ``k`` times the colour size, ``("up", k)`` when colour is
    ``k`` times the depth size (``k >= 2``, both axes), else ``None``."""
    for step, big, small in (("down", depth_size, color_size), ("up", color_size, depth_size)):
        k = big[0] // small[0] if small[0] else 0
        if k > 1 and big == (k * small[0], k * small[1]):
            return step, k
    return None


def resample_depth(depth: np.ndarray, step: str, k: int) -> np.ndarray:
    """Depth on the colour grid, nearest neighbour: ``"down"`` keeps the first pixel of each
    ``k × k`` block (``depth[k v, k u]``), ``"up"`` repeats each pixel ``k × k``; no value is invented."""
    if step == "down":
        return np.ascontiguousarray(depth[::k, ::k])
    return np.repeat(np.repeat(depth, k, axis=0), k, axis=1)


def describe_step(color_size: tuple[int, int], depth_size: tuple[int, int], step: str, k: int) -> str:
    how = f"the first depth pixel of each {k}x{k} block" if step == "down" else f"each depth pixel repeated {k}x{k}"
    return (f"depth is {depth_size[0]}x{depth_size[1]} but colour is {color_size[0]}x{color_size[1]}: "
            f"depth is resampled onto the colour grid (nearest: {how})")
