"""Contact sheet of what the synthetic renderer draws: ``python -m handtrack.synth.sheet OUT.png``.

A grid of frames of several motions and options, each as colour | depth
(depth colourised from the tile's 1st to 99th percentile ± 20 mm, near = red,
black = no reading), captioned.
"""

from __future__ import annotations

__all__ = ["TILES", "colourise_depth", "make_contact_sheet"]

import sys
from pathlib import Path

import cv2
import numpy as np

from handtrack.synth.clip import SyntheticClip
from handtrack.synth.scene import CameraConfig, SceneConfig
from handtrack.synth.variety import randomize_scene

# (caption, scene, time in s)
_VAR_HAND = SceneConfig.from_options(motion="flex_ext", seconds=4.5, seed=7, link_variation=0.1, finger_thickness=1.25,
                        marker_diameter_mm=9.5, marker_size_spread_mm=2.5, marker_offset_mm=3.0, skin_tone="olive",
                        camera=CameraConfig(height_mm=480.0))
TILES: tuple[tuple[str, SceneConfig, float], ...] = (
    ("calibration frame (flex_ext, t=0)", SceneConfig(motion="flex_ext", seconds=4.5, seed=1), 0.0),
    ("flex_ext: fist", SceneConfig(motion="flex_ext", seconds=4.5, seed=1), 2.1),
    ("grasp: holding the object, clutter 6", SceneConfig(motion="grasp", seconds=6.5, seed=4, n_clutter=6,
                                                         occluder=True), 3.3),
    ("opposition: thumb to middle, dark skin, tilt 20", SceneConfig.from_options(
        motion="opposition", seconds=7.5, seed=8, skin_tone="dark", camera=CameraConfig(height_mm=520.0,
                                                                                          tilt_deg=20.0)), 2.85),
    ("tapping x2, motion blur 20 ms", SceneConfig.from_options(motion="tapping", seconds=4.5, seed=9, speed=2.0,
                                                  exposure_ms=20.0, blur_samples=5,
                                                  camera=CameraConfig(height_mm=520.0)), 1.05),
    ("random motion (seed 4)", SceneConfig.from_options(motion="random", seconds=10.0, seed=4, skin_tone="tan"), 4.0),
    ("links +-10 %, thick fingers, markers 7-12 mm off-line", _VAR_HAND, 0.0),
    ("camera 850 mm, tilt 22, roll 40, off-centre", SceneConfig.from_options(
        motion="abd_add", seconds=4.5, seed=10, skin_tone="brown",
        camera=CameraConfig(height_mm=850.0, tilt_deg=22.0, roll_deg=40.0, aim_offset_mm=(60.0, -70.0))), 1.7),
    ("blue sleeve, patches, clutter near the hand", SceneConfig.from_options(
        motion="wrist", seconds=9.0, seed=11, n_clutter=8, n_clutter_near=6, blue_sleeve=True, n_blue_patches=2,
        skin_tone="medium"), 2.5),
    ("dim, warm white balance, vignetting, gradient", SceneConfig.from_options(
        motion="grasp", seconds=6.5, seed=12, brightness=0.7, white_balance=(1.15, 1.0, 0.85), vignetting=0.35,
        light_gradient=0.3, n_clutter=4), 1.6),
    ("--randomize --seed 1", randomize_scene(1), 1.5),
    ("--randomize --seed 5", randomize_scene(5), 1.2),
    ("left hand, scale 0.8, dropout 0.3", SceneConfig(motion="abd_add", seconds=4.5, seed=5, handedness="left",
                                                      hand_scale=0.8, dropout=0.3), 2.9),
    ("wrist: supination", SceneConfig(motion="wrist", seconds=9.0, seed=3), 7.4),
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
        valid = f.depth[f.depth > 0].astype(float)
        lo, hi = (np.percentile(valid, [1, 99]) + [-20.0, 20.0]) if valid.size else (450.0, 800.0)
        pair = np.hstack([f.rgb, colourise_depth(f.depth, lo, hi)])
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
    cv2.imwrite(str(path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return path


if __name__ == "__main__":  # pragma: no cover
    out = make_contact_sheet(sys.argv[1] if len(sys.argv) > 1 else "docs/contact_sheet.png")
    print(out)
