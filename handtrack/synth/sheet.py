"""Contact sheet of what the synthetic renderer draws: ``python -m handtrack.synth.sheet OUT.png``.

A grid of frames of several motions and options, each as colour | depth
(depth colourised 450–800 mm, black = no reading), captioned.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

from handtrack.synth.clip import SyntheticClip
from handtrack.synth.scene import SceneConfig

# (caption, scene, time in s)
TILES: tuple[tuple[str, SceneConfig, float], ...] = (
    ("calibration frame (flex_ext, t=0)", SceneConfig(motion="flex_ext", seconds=4.5, seed=1), 0.0),
    ("flex_ext: fist", SceneConfig(motion="flex_ext", seconds=4.5, seed=1), 2.1),
    ("abd_add: spread, clutter 9", SceneConfig(motion="abd_add", seconds=4.5, seed=2, n_clutter=9), 1.7),
    ("wrist: extension", SceneConfig(motion="wrist", seconds=9.0, seed=3), 2.5),
    ("wrist: supination", SceneConfig(motion="wrist", seconds=9.0, seed=3), 7.4),
    ("grasp: reach, occluder, clutter 6", SceneConfig(motion="grasp", seconds=6.5, seed=4, n_clutter=6,
                                                      occluder=True), 1.6),
    ("grasp: holding the object", SceneConfig(motion="grasp", seconds=6.5, seed=4, n_clutter=6,
                                              occluder=True), 3.3),
    ("left hand, scale 0.8, dropout 0.3", SceneConfig(motion="abd_add", seconds=4.5, seed=5, handedness="left",
                                                      hand_scale=0.8, dropout=0.3), 2.9),
    ("leave_view, bar occluder", SceneConfig(motion="flex_ext", seconds=4.0, seed=6, leave_view=True,
                                             occluder=True), 1.9),
)


def colourise_depth(depth: np.ndarray, lo_mm: float = 450.0, hi_mm: float = 800.0) -> np.ndarray:
    """uint16 mm → RGB uint8 (near = red, far = blue, 0 = black)."""
    x = np.clip((depth.astype(np.float32) - lo_mm) / (hi_mm - lo_mm), 0, 1)
    bgr = cv2.applyColorMap((255 * (1 - x)).astype(np.uint8), cv2.COLORMAP_JET)
    bgr[depth == 0] = 0
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def make_contact_sheet(path: str | Path, tiles=TILES, columns: int = 3, scale: float = 0.4) -> Path:
    """Render ``tiles`` and write the sheet (PNG) to ``path``."""
    cells = []
    cache: dict[int, SyntheticClip] = {}
    for caption, config, t in tiles:
        clip = cache.setdefault(id(config), SyntheticClip(config))
        k = min(int(round(t * config.fps)), config.n_frames - 1)
        f = clip.frame(k)
        pair = np.hstack([f.rgb, colourise_depth(f.depth)])
        pair = cv2.resize(pair, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        bar = np.full((22, pair.shape[1], 3), 255, np.uint8)
        vis = int(clip.truth.visible[k].sum())
        cv2.putText(bar, f"{caption}   [{vis}/21 visible]", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (0, 0, 0), 1, cv2.LINE_AA)
        cells.append(np.vstack([bar, pair]))
    while len(cells) % columns:
        cells.append(np.full_like(cells[0], 255))
    rows = [np.hstack([np.pad(c, ((2, 2), (2, 2), (0, 0)), constant_values=255) for c in cells[i:i + columns]])
            for i in range(0, len(cells), columns)]
    sheet = np.vstack(rows)
    path = Path(path)
    cv2.imwrite(str(path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    return path


if __name__ == "__main__":  # pragma: no cover
    out = make_contact_sheet(sys.argv[1] if len(sys.argv) > 1 else "docs/contact_sheet.png")
    print(out)
