"""Digests of tracking results, to prove a refactoring changed nothing (prints a table).

Renders a fixed set of synthetic clips (cached in ``--cache``), calibrates each from its
frame-0 pixels and tracks it through the real CLI with several option sets; every dataset of
every output HDF5 is hashed (SHA-256 of its raw bytes, dtype and shape). ``--save F`` stores
the digests as JSON, ``--compare F`` prints which datasets differ from a saved run (exit 1 if
any). Run with another checkout on ``PYTHONPATH`` (``--python``) to digest that version.

    .venv/bin/python benchmarks/track_digest.py --save /tmp/before.json
    .venv/bin/python benchmarks/track_digest.py --compare /tmp/before.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CLIPS: dict[str, list[str]] = {
    "flex_clutter": ["--motion", "flex_ext", "--clutter", "6", "--dropout", "0.15", "--seconds", "4", "--lossy"],
    "grasp_occluder": ["--motion", "grasp", "--occluder", "--clutter-near", "4", "--seconds", "4"],
    "wrist_leave": ["--motion", "wrist", "--leave-view", "--seconds", "6", "--lossy"],
    "held_out_7": ["--randomize", "--seed", "7", "--seconds", "4", "--lossy"],
    "tapping_fast": ["--motion", "tapping", "--speed", "2", "--dropout", "0.2", "--seconds", "4", "--lossy"],
}
VARIANTS: dict[str, list[str]] = {
    "default": [],
    "smooth": ["--smooth"],
    "map": ["--association", "map"],
    "2d": ["--no-depth"],
}


def run(python: str, args: list[str], env: dict[str, str]) -> None:
    proc = subprocess.run([python, "-m", "handtrack", *args], env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        sys.exit(f"handtrack {' '.join(args)} failed:\n{proc.stderr}")


def digest(path: Path) -> dict[str, str]:
    out: dict[str, str] = {}

    def visit(name: str, obj) -> None:
        if isinstance(obj, h5py.Dataset):
            a = np.ascontiguousarray(obj[()])
            h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
            h.update(a.tobytes())
            out[name] = h.hexdigest()[:16]

    with h5py.File(path, "r", swmr=True) as f:
        f.visititems(visit)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "handtrack-digest-clips")
    ap.add_argument("--python", default=sys.executable)
    ap.add_argument("--pythonpath", help="checkout to import handtrack from (default: this one)")
    ap.add_argument("--save", type=Path)
    ap.add_argument("--compare", type=Path)
    args = ap.parse_args()
    env = dict(os.environ)
    env["PYTHONPATH"] = args.pythonpath or str(ROOT)
    args.cache.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict[str, str]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        jobs = [("sample", Path(env["PYTHONPATH"]) / "recordings" / "sample_grasp.oni", None)]
        for name, opts in CLIPS.items():
            clip = args.cache / f"{name}.oni"
            if not clip.exists():
                run(args.python, ["synth", "-o", str(clip), *opts, "--force"], env)
            cal = work / f"{name}.calibration.json"
            run(args.python, ["calibrate", "--replay", str(clip), "--points",
                              str(args.cache / f"{name}.points.csv"), "-o", str(cal)], env)
            jobs.append((name, clip, cal))
        for name, clip, cal in jobs:
            for variant, opts in VARIANTS.items():
                out = work / f"{name}.{variant}.h5"
                cal_opt = [] if cal is None else ["--calibration", str(cal)]
                run(args.python, ["track", "--replay", str(clip), *cal_opt, "-o", str(out), "--quiet", *opts], env)
                results[f"{name}/{variant}"] = digest(out)
                print(f"{name:<16} {variant:<8} {len(results[f'{name}/{variant}']):3d} datasets "
                      f"{hashlib.sha256(json.dumps(results[f'{name}/{variant}'], sort_keys=True).encode()).hexdigest()[:16]}",
                      flush=True)
    if args.save:
        args.save.write_text(json.dumps(results, indent=1, sort_keys=True))
    if args.compare:
        before = json.loads(args.compare.read_text())
        bad = 0
        for run_name in sorted(set(before) | set(results)):
            a, b = before.get(run_name, {}), results.get(run_name, {})
            diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
            if diff:
                bad += 1
                print(f"DIFFERS {run_name}: {', '.join(diff)}")
        print(f"{len(results)} runs compared: {len(results) - bad} identical, {bad} differ")
        sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
