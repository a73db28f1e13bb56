"""Synthetic RGB-D recordings of a marker-wearing hand with known ground truth (``handtrack synth``).

scene (configuration, hand body) → motions (angles over time) → clip (poses → primitives,
truth) → renderer (ray-cast RGB-D + sensor models) → truth (files); variety (seeded held-out-style scenes, ``benchmark_suite()``). See docs/synthetic.md.
"""

from handtrack.errors import HandtrackError


class SynthError(HandtrackError):
    """A synthetic recording cannot be written (the message names the file and why)."""


__all__ = ["SynthError"]
