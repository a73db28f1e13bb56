"""Milliseconds per synthetic frame (640x480): scene primitives + ray casting, sensor models, .oni encoding.

    .venv/bin/python benchmarks/bench_synth.py [--frames N]

Prints one row per scene: median and 90th percentile ms per frame of the clean
render (primitives, ray casting, marker discs, shadow), the sensor models
(colour blur/noise, depth noise/shadow/holes), and encoding (JPEG colour,
16zT depth) as OniWriter stores them.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from drivers.oni.codecs import encode_color, encode_depth
from handtrack.synth.clip import SyntheticClip
from handtrack.synth.scene import SceneConfig

SCENES = {
    "flex_ext": SceneConfig(motion="flex_ext", seconds=4.5),
    "wrist": SceneConfig(motion="wrist", seconds=9.0),
    "grasp+occluder+clutter 9": SceneConfig(motion="grasp", seconds=6.5, occluder=True, n_clutter=9),
    "abd_add+dropout 0.2+leave_view": SceneConfig(motion="abd_add", seconds=4.5, dropout=0.2, leave_view=True),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=30, help="frames per scene, spread over the clip")
    args = ap.parse_args()
    print(f"{'scene':34s} {'render ms':>10s} {'p90':>6s} {'sensor ms':>10s} {'encode ms':>10s} "
          f"{'total ms':>9s} {'KB/frame (jpeg+16zT)':>21s}")
    for name, cfg in SCENES.items():
        clip = SyntheticClip(cfg)
        ks = np.linspace(0, cfg.n_frames - 1, args.frames).astype(int)
        t_r, t_s, t_e, size = [], [], [], []
        for k in ks:
            t0 = time.perf_counter()
            res = clip.render_clean(k)
            clip._record_visibility(k, res)
            t1 = time.perf_counter()
            rng = np.random.default_rng(k)
            rgb = clip.sensor.rgb(res.colour, rng)
            depth = clip.sensor.depth(res.z_mm, rng)
            t2 = time.perf_counter()
            n = len(encode_color(rgb, "jpeg", 90)) + len(encode_depth(depth, "16zT", 10000))
            t3 = time.perf_counter()
            t_r.append(t1 - t0), t_s.append(t2 - t1), t_e.append(t3 - t2), size.append(n)
        ms = lambda v, q=50: 1e3 * float(np.percentile(v, q))  # noqa: E731
        total = 1e3 * float(np.median(np.array(t_r) + np.array(t_s) + np.array(t_e)))
        print(f"{name:34s} {ms(t_r):10.1f} {ms(t_r, 90):6.1f} {ms(t_s):10.1f} {ms(t_e):10.1f} "
              f"{total:9.1f} {np.mean(size) / 1e3:21.0f}")


if __name__ == "__main__":
    main()
