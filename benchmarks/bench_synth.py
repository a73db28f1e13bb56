"""Milliseconds per synthetic frame (640x480): scene primitives + ray casting, sensor models, .oni encoding.

    .venv/bin/python benchmarks/bench_synth.py [--frames N]

Prints one row per scene: median and 90th percentile ms per frame of the clean
render (primitives, ray casting, marker discs, shadow; with motion blur all its
sub-exposure renders), the sensor models
(colour blur/noise, depth noise/shadow/holes), and encoding (JPEG colour,
16zT depth) as OniWriter stores them.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from drivers.oni.codecs import encode_color, encode_depth
from handtrack.synth.clip import SyntheticClip
from handtrack.synth.scene import CameraConfig, SceneConfig
from handtrack.synth.variety import randomize_scene

SCENES = {
    "flex_ext": SceneConfig(motion="flex_ext", seconds=4.5),
    "wrist": SceneConfig(motion="wrist", seconds=9.0),
    "grasp+occluder+clutter 9": SceneConfig(motion="grasp", seconds=6.5, occluder=True, n_clutter=9),
    "abd_add+dropout 0.2+leave_view": SceneConfig(motion="abd_add", seconds=4.5, dropout=0.2, leave_view=True),
    "opposition+variety (all new opts)": SceneConfig.from_options(
        motion="opposition", seconds=7.5, link_variation=0.08, marker_size_spread_mm=2.0, marker_offset_mm=3.0,
        skin_tone="brown", brightness=0.8, light_gradient=0.2, n_clutter=6, n_clutter_near=4, blue_sleeve=True,
        n_blue_patches=2, camera=CameraConfig(height_mm=560.0, tilt_deg=22.0, roll_deg=35.0)),
    "random, camera 450 mm": SceneConfig(motion="random", seconds=10.0, camera=CameraConfig(height_mm=450.0)),
    "tapping x2 + blur 5 samples": SceneConfig.from_options(motion="tapping", seconds=4.5, speed=2.0, exposure_ms=20.0,
                                               blur_samples=5),
    "randomize seed 0 (no blur)": randomize_scene(0),
    "randomize seed 1 (blur, 3 samples)": randomize_scene(1),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=30, help="frames per scene, spread over the clip")
    args = ap.parse_args()
    print(f"{'scene':36s} {'render ms':>10s} {'p90':>6s} {'sensor ms':>10s} {'encode ms':>10s} "
          f"{'total ms':>9s} {'KB/frame (jpeg+16zT)':>21s}")
    for name, cfg in SCENES.items():
        clip = SyntheticClip(cfg)
        ks = np.linspace(0, cfg.n_frames - 1, args.frames).astype(int)
        t_r, t_s, t_e, size = [], [], [], []
        for k in ks:
            t0 = time.perf_counter()
            res = clip.render_clean(k)
            clip._record_visibility(k, res)
            colour = res.colour
            if clip._blur_poses:              # motion blur: the extra sub-exposure renders (as clip.frame)
                colour = (colour + sum(clip.renderer.render(*clip._primitives(k, p)).colour
                                       for p in clip._blur_poses)) / (1 + len(clip._blur_poses))
            t1 = time.perf_counter()
            rng = np.random.default_rng(k)
            rgb = clip.sensor.rgb(colour, rng)
            depth = clip.sensor.depth(res.z_mm, rng)
            t2 = time.perf_counter()
            n = len(encode_color(rgb, "jpeg", 90)) + len(encode_depth(depth, "16zT", 10000))
            t3 = time.perf_counter()
            t_r.append(t1 - t0), t_s.append(t2 - t1), t_e.append(t3 - t2), size.append(n)
        ms = lambda v, q=50: 1e3 * float(np.percentile(v, q))  # noqa: E731
        total = 1e3 * float(np.median(np.array(t_r) + np.array(t_s) + np.array(t_e)))
        print(f"{name:36s} {ms(t_r):10.1f} {ms(t_r, 90):6.1f} {ms(t_s):10.1f} {ms(t_e):10.1f} "
              f"{total:9.1f} {np.mean(size) / 1e3:21.0f}")


if __name__ == "__main__":
    main()
