"""Scene variety: seeded "held-out style" scenes (``handtrack synth --randomize``) and named benchmark sets.

The tracker is judged on recordings made by another renderer with other hands,
motions and clutter, so benchmarks must not iterate one narrow distribution.
:func:`randomize_scene` samples every variety option of :class:`SceneConfig`
from a seed (hand proportions, markers, skin, camera placement, light,
distractors, motion and speed); :func:`benchmark_suite` returns named sets of
scenes that a benchmark iterates over.
"""

from __future__ import annotations

__all__ = ["benchmark_suite", "randomize_scene"]

from dataclasses import replace

import numpy as np

from handtrack.synth.motions import default_seconds
from handtrack.synth.scene import (HELD_OUT_MOTION_NAMES, MOTION_NAMES, SKIN_TONES, CameraConfig, ImagingConfig,
                                   SceneConfig, SceneVariety)


def randomize_scene(seed: int, motion: str | None = None, seconds: float | None = None) -> SceneConfig:
    """A scene with every variety option drawn from ``seed`` (same seed, same scene).

    Ranges (uniform unless stated): hand scale 0.8–1.2, 30 % left hands, link lengths and
    palm proportions ±3–10 % (std), finger thickness ×0.85–1.2; markers 8.5–10.5 mm ± up to
    1.5 mm each (all within 7–12 mm), stuck 1–4 mm off the joint line; one of :data:`SKIN_TONES`;
    camera 450–900 mm above the table, tilted 0–24° from perpendicular, rolled ±45° about the
    optical axis, aimed up to 60 mm off the hand; brightness ×0.7–1.3, white balance R, B
    ×0.88–1.12, vignetting 10–35 %, illumination gradient 0–30 %; 0–12 blue clutter bits/balls plus
    0–6 next to the hand, a blue sleeve (35 %), 0–2 large blue patches; dropout 0–15 %, an
    occluder (30 %), speed ×0.7–2.5, motion blur (30 %, 8–25 ms; it triples the render time), leaving the view
    (10 %). ``motion`` None = any of :data:`~handtrack.synth.scene.HELD_OUT_MOTION_NAMES`; ``seconds`` None = one cycle.
    """
    rng = np.random.default_rng([int(seed), 2718])
    drawn = str(rng.choice(HELD_OUT_MOTION_NAMES))            # always drawn: the rest of the scene ignores ``motion``
    motion = motion if motion is not None else drawn
    d = float(rng.uniform(8.5, 10.5))
    spread = float(min(rng.uniform(0.5, 1.5), d - 7.0, 12.0 - d))
    wb = (float(rng.uniform(0.88, 1.12)), 1.0, float(rng.uniform(0.88, 1.12)))
    blur = bool(rng.random() < 0.3)
    camera = CameraConfig(height_mm=float(rng.uniform(450.0, 900.0)), tilt_deg=float(rng.uniform(0.0, 24.0)),
                          roll_deg=float(rng.uniform(-45.0, 45.0)),
                          aim_offset_mm=(float(rng.uniform(-60.0, 60.0)), float(rng.uniform(-60.0, 60.0))))
    # (drawn in this order: the same clips as when the options were one flat list)
    core = dict(hand_scale=float(rng.uniform(0.8, 1.2)), handedness="left" if rng.random() < 0.3 else "right",
                speed=float(rng.uniform(0.7, 2.5)), n_clutter=int(rng.integers(0, 13)),
                dropout=float(rng.uniform(0.0, 0.15)), occluder=bool(rng.random() < 0.3),
                leave_view=bool(rng.random() < 0.1))
    exposure_ms = float(rng.uniform(8.0, 25.0)) if blur else 0.0
    subject = dict(link_variation=float(rng.uniform(0.03, 0.10)), finger_thickness=float(rng.uniform(0.85, 1.2)),
                   marker_diameter_mm=d, marker_size_spread_mm=spread, marker_offset_mm=float(rng.uniform(1.0, 4.0)),
                   skin_tone=str(rng.choice(list(SKIN_TONES))))
    imaging = ImagingConfig(exposure_ms=exposure_ms, brightness=float(rng.uniform(0.7, 1.3)), white_balance=wb,
                            vignetting=float(rng.uniform(0.10, 0.35)), light_gradient=float(rng.uniform(0.0, 0.3)))
    variety = SceneVariety(**subject, n_clutter_near=int(rng.integers(0, 7)), blue_sleeve=bool(rng.random() < 0.35),
                           n_blue_patches=int(rng.integers(0, 3)))
    return SceneConfig(motion=motion, seconds=float(seconds) if seconds is not None else default_seconds(motion),
                       seed=int(seed), camera=camera, imaging=imaging, variety=variety, **core)


def benchmark_suite(seconds: float | None = 4.0, seed: int = 0, n_held_out: int = 8) -> dict[str, dict[str, SceneConfig]]:
    """Named scene sets for benchmarks: ``{suite: {clip name: SceneConfig}}``.

    - ``clean``: every motion of :data:`~handtrack.synth.scene.HELD_OUT_MOTION_NAMES`, default scene;
    - ``hard``: the four original motions with clutter 8, dropout 15 %, an occluder, speed ×1.5
      (``bench_tracker_accuracy``'s "hard" variant);
    - ``stress``: one variety factor at a time on ``flex_ext`` (``skin_dark``, ``camera_tilt_roll``,
      ``marker_variation``, ``hand_variation``, ``blue_distractors``, ``light``, ``fast_blur``) and the
      three new motions under mixed stress;
    - ``held_out``: ``n_held_out`` :func:`randomize_scene` draws (seeds ``seed`` … ``seed + n − 1``).

    ``seconds`` None = one cycle of each motion; the seed of every clip is ``seed``.
    """
    def sec(m: str) -> float:
        return float(seconds) if seconds is not None else default_seconds(m)

    clean = {m: SceneConfig(motion=m, seconds=sec(m), seed=seed) for m in HELD_OUT_MOTION_NAMES}
    hard = {m: SceneConfig(motion=m, seconds=sec(m), seed=seed, n_clutter=8, dropout=0.15, occluder=True, speed=1.5)
            for m in MOTION_NAMES}
    base = SceneConfig(motion="flex_ext", seconds=sec("flex_ext"), seed=seed)
    stress = {
        "skin_dark": base.replace(skin_tone="dark"),
        "camera_tilt_roll": replace(base, camera=CameraConfig(height_mm=800.0, tilt_deg=22.0, roll_deg=35.0,
                                                              aim_offset_mm=(40.0, -50.0))),
        "marker_variation": base.replace(marker_diameter_mm=9.5, marker_size_spread_mm=2.5, marker_offset_mm=3.0),
        "hand_variation": base.replace(link_variation=0.1, finger_thickness=1.25, hand_scale=0.85),
        "blue_distractors": base.replace(n_clutter=10, n_clutter_near=6, blue_sleeve=True, n_blue_patches=2),
        "light": base.replace(brightness=0.7, white_balance=(1.12, 1.0, 0.88), vignetting=0.35, light_gradient=0.3),
        "fast_blur": base.replace(speed=4.0, exposure_ms=20.0, blur_samples=5),
    }
    mixed = dict(n_clutter=6, n_clutter_near=3, marker_offset_mm=2.0, link_variation=0.06, skin_tone="tan",
                 camera=CameraConfig(height_mm=700.0, tilt_deg=15.0, roll_deg=-25.0))
    for m in ("opposition", "tapping", "random"):
        stress[f"{m}_mixed"] = SceneConfig.from_options(motion=m, seconds=sec(m), seed=seed, **mixed)
    held_out = {f"held_out_{seed + i}": randomize_scene(seed + i, seconds=seconds) for i in range(n_held_out)}
    return {"clean": clean, "hard": hard, "stress": stress, "held_out": held_out}
