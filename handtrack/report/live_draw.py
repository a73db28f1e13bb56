"""What one live-view frame shows: blobs ringed, the skeleton when tracking, the depth colour map, warnings.

Pure functions on numpy images (the live server, :mod:`handtrack.report.live`, calls them on its own
thread). Warnings are plain sentences a therapist can act on; their thresholds are the constants below.
"""

from __future__ import annotations

__all__ = ["DARK_MEAN_LEVEL", "EDGE_MARGIN_SHARE", "DEPTH_MISSING_SHARE", "SATURATED_SHARE", "LiveMarkers",
           "depth_colormap", "draw_color", "frame_warnings", "live_markers"]

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from drivers.base import Intrinsics
from handtrack.detect.detector import Detections
from handtrack.model.camera import marker_depths_mm
from handtrack.model.conventions import MARKER_NAMES, N_MARKERS
from handtrack.tracking.estimate import STATUS_NAMES, STATUS_PREDICTED, STATUS_REACQUIRING, STATUS_RESET
from handtrack.report.overlay import draw_frame, inferred_segments, marker_pixels

DARK_MEAN_LEVEL = 40.0        # mean grey level (0-255) below which the picture is "too dark"
SATURATED_SHARE = 0.5         # share of blobs whose centre pixel has a channel at 255
EDGE_MARGIN_SHARE = 0.04      # a blob closer than this share of the width/height to the border is "near the edge"
DEPTH_MISSING_SHARE = 0.3     # share of blobs without a depth reading
_RING_BGR = (0, 220, 255)
_HAND_LOST = (STATUS_PREDICTED, STATUS_REACQUIRING, STATUS_RESET)   # no marker holds the estimate


@dataclass(frozen=True)
class LiveMarkers:
    """Markers of one frame: ``seen`` of ``expected``; ``missing`` names (empty when not tracking:
    without tracking a blob is not a named marker)."""

    seen: int
    expected: int
    missing: tuple[str, ...]
    labelled: bool


def live_markers(detections: Detections, estimate: Any | None) -> LiveMarkers:
    """From the tracker's association when tracking, else the blob count."""
    if estimate is None:
        return LiveMarkers(len(detections), N_MARKERS, (), False)
    observed = np.all(np.isfinite(np.asarray(estimate.markers_observed_px, dtype=float)), axis=1)
    missing = tuple(MARKER_NAMES[i] for i in np.flatnonzero(~observed))
    return LiveMarkers(int(observed.sum()), N_MARKERS, missing, True)


def draw_color(rgb: np.ndarray, detections: Detections, estimate: Any | None,
               intrinsics: Intrinsics | None) -> np.ndarray:
    """BGR image: every blob ringed; with an estimate the skeleton of :func:`draw_frame` (solid green
    measured, dashed magenta inferred from ``evidence``)."""
    bgr = np.ascontiguousarray(rgb[..., ::-1])
    for (u, v), area in zip(detections.centroids_px, detections.areas_px):
        r = int(max(6.0, np.sqrt(area / np.pi) + 4.0))
        cv2.circle(bgr, (int(round(u)), int(round(v))), r, _RING_BGR, 1, lineType=cv2.LINE_AA)
    if estimate is not None and intrinsics is not None:
        model_px = marker_pixels(estimate.markers_position_mm, intrinsics)
        inferred = inferred_segments(estimate.evidence) if estimate.evidence is not None else None
        draw_frame(bgr, model_px, np.asarray(estimate.markers_observed_px, dtype=float), None,
                   f"frame {estimate.frame_index}", inferred)
    return bgr


def depth_colormap(depth_mm: np.ndarray, near_mm: float = 300.0, far_mm: float = 1500.0) -> np.ndarray:
    """BGR turbo colour map of ``depth_mm`` (near red → far blue over [near_mm, far_mm]); no reading black."""
    d = depth_mm.astype(np.float32)
    scaled = np.clip((far_mm - d) / (far_mm - near_mm) * 255.0, 0, 255).astype(np.uint8)
    bgr = cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO)
    bgr[depth_mm == 0] = 0
    return bgr


def frame_warnings(rgb: np.ndarray, depth_mm: np.ndarray | None, detections: Detections,
                   estimate: Any | None) -> list[str]:
    """The warnings of one frame, in plain words (empty list: nothing to say)."""
    out: list[str] = []
    h, w = rgb.shape[:2]
    if estimate is not None and int(estimate.status) in _HAND_LOST:
        out.append(f"Hand lost: the skeleton is {STATUS_NAMES[int(estimate.status)]}, not measured")
    elif estimate is None and len(detections) < N_MARKERS // 2:
        out.append(f"Hand not found: {len(detections)} of {N_MARKERS} markers seen")
    if float(rgb[::4, ::4].mean()) < DARK_MEAN_LEVEL:
        out.append("Too dark: add light or move closer to the window")
    if len(detections):
        uv = detections.centroids_px
        ij = np.clip(np.round(uv).astype(int), 0, [w - 1, h - 1])
        if np.mean(rgb[ij[:, 1], ij[:, 0]].max(axis=1) >= 255) > SATURATED_SHARE:
            out.append("Markers saturated: too much light on the hand")
        mu, mv = EDGE_MARGIN_SHARE * w, EDGE_MARGIN_SHARE * h
        if np.any((uv[:, 0] < mu) | (uv[:, 0] > w - 1 - mu) | (uv[:, 1] < mv) | (uv[:, 1] > h - 1 - mv)):
            out.append("Hand near the edge of the view")
        if depth_mm is not None and depth_mm.shape == rgb.shape[:2]:
            z = marker_depths_mm(depth_mm, uv)
            if np.mean(~np.isfinite(z)) > DEPTH_MISSING_SHARE:
                out.append("Depth missing on the hand: too close, too far, or a shiny surface")
    if depth_mm is None:
        out.append("No depth frame yet")
    return out
