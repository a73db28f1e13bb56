"""``handtrack info FILE.oni``: what a recording holds, before you track it."""

from __future__ import annotations

__all__ = ["command"]

import json
import math
import os
import warnings
from typing import Any

import click

from drivers.errors import OniFormatError

_PIXEL_FORMATS = {100: "DEPTH_1_MM", 101: "DEPTH_100_UM", 200: "RGB888", 201: "YUV422", 202: "GRAY8",
                  203: "GRAY16", 204: "JPEG", 205: "YUYV"}
_KIND_LABEL = {"color": "colour", "depth": "depth", "ir": "infrared"}


def _size_text(n_bytes: int) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n_bytes >= scale:
            return f"{n_bytes / scale:.1f} {unit}"
    return f"{n_bytes} B"


def _describe(path: str) -> dict[str, Any]:
    """Everything ``info`` reports, from the pure-Python reader (never decodes a frame)."""
    from drivers.oni.reader import OniFileReader, bare_message
    from drivers.oni.repair import plan_repairs

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = OniFileReader(path)
    try:
        intr = reader.intrinsics
        streams = []
        for kind, s in reader.streams.items():
            streams.append({
                "kind": kind, "name": s.name, "width": s.width, "height": s.height, "fps": s.fps,
                "pixel_format": _PIXEL_FORMATS.get(s.pixel_format, str(s.pixel_format)),
                "codec": s.codec, "frames": s.frame_count,
                "first_timestamp_us": s.first_timestamp_us, "last_timestamp_us": s.last_timestamp_us,
                "duration_s": s.duration_s})
        registration = None
        for s in reader.streams.values():
            if "RegistrationType" in s.properties:
                registration = int(s.properties["RegistrationType"])
        info: dict[str, Any] = {
            "file": path, "size_bytes": reader.file_size, "format_version": reader.version,
            "player": "python", "streams": streams, "frame_pairs": reader.frame_count,
            "fps": reader.fps, "width": reader.width, "height": reader.height,
            "duration_s": max((s["duration_s"] for s in streams), default=0.0),
            "intrinsics": {"fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy,
                           "hfov_rad": intr.hfov_rad, "vfov_rad": intr.vfov_rad, "source": intr.source},
            "registration_type": registration,
            "max_depth_mm": reader.max_depth_mm, "zpd_mm": reader.zpd_mm, "zpps_mm": reader.zpps_mm,
            "codecs": dict(reader.codecs), "complete": reader.complete,
            "warnings": list(reader.warnings),
            "damage": bare_message(reader.damage) if reader.damage is not None else None,
        }
    finally:
        reader.close()
    info["openni2_playable"] = True
    info["openni2_missing"] = []
    if info["complete"]:
        try:
            _, _, inserts, messages = plan_repairs(path)
            if inserts:
                info["openni2_playable"] = False
                info["openni2_missing"] = messages
        except OniFormatError:
            pass
    return info


def _openni2_view(path: str, info: dict[str, Any]) -> None:
    """Replace counts, mode and intrinsics with what OpenNI2's own player reports."""
    from drivers.oni_replay import OniReplay

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        replay = OniReplay(path)
        try:
            info["player"] = "openni2"
            info["width"], info["height"], info["fps"] = replay.width, replay.height, replay.fps
            info["openni2_frame_counts"] = {"color": replay.stream_frame_counts[0],
                                            "depth": replay.stream_frame_counts[1]}
            info["frame_pairs"] = replay.frame_count
            intr = replay.intrinsics
            info["intrinsics"] = {"fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy,
                                  "hfov_rad": intr.hfov_rad, "vfov_rad": intr.vfov_rad, "source": intr.source}
        finally:
            replay.close()
    for w in caught:
        text = str(w.message)
        text = text[len(path) + 2:] if text.startswith(f"{path}: ") else text
        if "field of view" in text and any("field of view" in t for t in info["warnings"]):
            continue  # already said by the file's own properties
        info["warnings"].append(text)


def _print(info: dict[str, Any]) -> None:
    echo = click.echo
    echo(f"File:          {info['file']} ({_size_text(info['size_bytes'])}, .oni format {info['format_version']})")
    reader = ("OpenNI2's own player" if info["player"] == "openni2"
              else "handtrack's .oni reader (pure Python)")
    echo(f"Read with:     {reader}")
    echo("Streams:")
    counts = info.get("openni2_frame_counts", {})
    for s in info["streams"]:
        frames = counts.get(s["kind"], s["frames"])
        span = ""
        if s["first_timestamp_us"] is not None:
            span = f", timestamps {s['first_timestamp_us'] / 1e6:.3f}-{s['last_timestamp_us'] / 1e6:.3f} s"
        echo(f"  {_KIND_LABEL.get(s['kind'], s['kind']):<7} '{s['name']}': {s['width']}x{s['height']} @ "
             f"{s['fps']:g} fps, {s['pixel_format']}, codec {s['codec']}, {frames} frames{span}")
    echo(f"Frames:        {info['frame_pairs']} colour+depth pairs")
    echo(f"Duration:      {info['duration_s']:.2f} s")
    intr = info["intrinsics"]
    source = intr["source"]
    where = ("recorded in the file" if source == "recording"
             else f"NOT recorded in the file; documented default of {source.split(':', 1)[-1]}"
             if source.startswith("default") else source)
    echo(f"Field of view: {intr['hfov_rad']:.4f} x {intr['vfov_rad']:.4f} rad "
         f"({math.degrees(intr['hfov_rad']):.1f} x {math.degrees(intr['vfov_rad']):.1f} deg), {where}")
    echo(f"Intrinsics:    fx={intr['fx']:.2f} fy={intr['fy']:.2f} cx={intr['cx']:.1f} cy={intr['cy']:.1f} px")
    if info["registration_type"] is not None:
        echo(f"Registration:  recorded registration type {info['registration_type']}; "
             "depth is taken as registered to colour")
    else:
        echo("Registration:  not recorded; a replayed .oni is assumed to hold depth registered to colour")
    depth_bits = []
    if info["max_depth_mm"] is not None:
        depth_bits.append(f"max depth {info['max_depth_mm']} mm")
    if info["zpd_mm"] is not None:
        depth_bits.append(f"zero-plane distance {info['zpd_mm']:g} mm")
    if info["zpps_mm"] is not None:
        depth_bits.append(f"zero-plane pixel size {info['zpps_mm']:.6g} mm")
    if depth_bits:
        echo("Depth sensor:  " + ", ".join(depth_bits))
    echo("Codecs:        " + ", ".join(f"{_KIND_LABEL.get(k, k)} {v}" for k, v in info["codecs"].items()))
    if not info["openni2_playable"]:
        echo("OpenNI2:       its player would drop every frame: " + "; ".join(info["openni2_missing"])
             + " (drivers.oni.repair.ensure_playable adds it)")
    for w in info["warnings"]:
        echo(f"Note:          {w}")


@click.command("info")
@click.argument("recording", metavar="FILE.oni", type=click.Path(dir_okay=True, path_type=str))
@click.option("--player", type=click.Choice(["python", "openni2"]), default="python", show_default=True,
              help="Who reads the file: handtrack's own reader, or OpenNI2's player (needs libOpenNI2).")
@click.option("--json", "as_json", is_flag=True, help="Print the information as one JSON object.")
def command(recording: str, player: str, as_json: bool) -> None:
    """Show what a recording (.oni file) holds.

    Prints the streams (colour and depth: resolution, frames per second,
    pixel format, codec, number of frames), the recording's duration, the
    camera's field of view and the intrinsics derived from it (and whether
    they were recorded or are a documented default), depth registration and
    the depth sensor's parameters when recorded.

    Exits with status 1 and one 'Error:' line when the file is missing, is
    not an .oni recording, or is truncated or damaged (the information about
    the readable part is printed first).
    """
    if not os.path.exists(recording):
        raise OniFormatError("no such file", path=recording)
    if os.path.isdir(recording):
        raise OniFormatError("is a folder, not an .oni recording", path=recording)
    info = _describe(recording)
    if player == "openni2":
        _openni2_view(recording, info)
    if as_json:
        click.echo(json.dumps(info, indent=2))
    else:
        _print(info)
    if info["damage"] is not None:
        raise OniFormatError(f"damaged or truncated recording ({info['damage']}); only the "
                             f"{info['frame_pairs']} frame pairs before the damage are readable", path=recording)
