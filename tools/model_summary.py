"""``tabow inspect MODEL``: what a model bundle holds and how it will be served, without serving it (clip files
and recordings: :mod:`tabow.tools.data_summary`).

Someone wiring a camera to a model needs its input layout, classes, window
lengths, thresholds and serving settings before the first frame; someone
handed a bundle wants to know what it was trained on.  The file is read and
validated as ``tabow serve`` reads it (no scikit-learn), so a broken bundle
gets the same error here as there.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tabow.models.bundle_file import BundleParts, read_parts
from tabow.models.serving import ServingSettings
from tabow.streamer.errors import FormatError


def summary(path: str | Path) -> dict[str, Any]:
    """A JSON-serialisable account of the bundle at ``path``; raises ``BundleError`` as loading does."""
    parts: BundleParts = read_parts(Path(path))
    meta, frame, settings = parts.meta, parts.frame, parts.settings
    extra = meta.get("extra", {})
    data = extra.get("training_data", {})
    return {
        "path": str(path),
        "kind": "model",
        "format": f"{meta['format']} {meta['format_version']}",
        "input_layout": frame.input_layout,
        "classes": [str(c) for c in parts.classifier.classes],
        "null_classes": list(settings["null_classes"]),
        "window_lengths_s": list(settings["window_lengths_s"]),
        "adjacency": settings["adjacency"],
        "n_words": frame.n_words,
        "atoms": int(parts.classifier.dictionary.shape[1]),
        "library_clips": len(parts.library.labels),
        "frame_features": {"lpp_dimensions": int(frame.lpp_components.shape[1]),
                           "body_components": frame.body_components,
                           "heading_components": frame.heading_components,
                           "velocity": frame.velocity, "velocity_span_s": frame.velocity_span_s,
                           "acceleration": frame.acceleration},
        "fps": settings["fps"],
        "null_threshold": settings["null_threshold"],
        "still_threshold": settings["still_threshold"],
        "serving": settings["serving"].to_json(),
        "training": {"clips": data.get("clips"), "windows": data.get("windows"), "subjects": data.get("subjects"),
                     "total_s": extra.get("timings", {}).get("total_s")},
    }


def describe(info: dict[str, Any]) -> str:
    """The summary as a few lines for a person."""
    features = info["frame_features"]
    blocks = [f"LPP {features['lpp_dimensions']}"] + [f"{name} {features[f'{name}_components']}"
                                                      for name in ("body", "heading") if features[f"{name}_components"]]
    motion = ("velocity" + (f" over {features['velocity_span_s']:g} s" if features["velocity_span_s"] else "")
              + (" and acceleration" if features["acceleration"] else "")) if features["velocity"] else "no velocity"
    still = info["still_threshold"]
    training = info["training"]
    settings = ServingSettings.from_json(info["serving"]) if info["serving"] else None
    serving = settings.describe() if settings else "none (the engine's defaults)"
    lines = [
        f"{info['path']}: {info['format']}, input layout {info['input_layout']}",
        f"  {len(info['classes'])} classes: {', '.join(info['classes'])}"
        + (f" (no action when named: {', '.join(info['null_classes'])})" if info["null_classes"] else ""),
        f"  windows {' / '.join(f'{w:g}' for w in info['window_lengths_s'])} s, {info['adjacency']} adjacency, "
        f"{info['n_words']} words, {info['atoms']} atoms, {info['library_clips']} library clips",
        f"  frame features: {', '.join(blocks)}; {motion}; trained at {info['fps']:g} fps",
        f"  no action below: {null_threshold_text(info['null_threshold'], settings)}, stillness threshold "
        f"{'none' if still is None else f'{still:.3g} m'}",
        f"  serving settings: {serving}",
    ]
    if training["clips"] is not None:
        lines.append(f"  trained on {training['clips']} clips ({training['windows']} windows) of subjects "
                     f"{', '.join(training['subjects'] or []) or '(unnamed)'}"
                     + (f" in {training['total_s']:.1f} s" if training["total_s"] is not None else ""))
    return "\n".join(lines)


def null_threshold_text(calibrated: float | None, serving: ServingSettings | None) -> str:
    """The null threshold a server applies: the serving settings' when they carry one (the calibrated one then
    said beside it, unused), else the calibrated one."""
    served = None if serving is None else serving.null_threshold
    if served is None:
        return f"null threshold {_threshold(calibrated)}"
    if calibrated is None:
        return f"null threshold {_threshold(served)} (the serving settings')"
    return f"null threshold {_threshold(served)} (the serving settings'; calibrated {_threshold(calibrated)}, not used)"


def _threshold(value: float | None) -> str:
    return f"{value:.3g}" if value else "none"  # 0 and None both mean none


def inspected(path: str | Path) -> tuple[dict[str, Any], Callable[[dict[str, Any]], str]]:
    """The summary of a model bundle, clip file or recording at ``path``, and what describes it for a person;
    raises ``FormatError`` (``BundleError`` for a bundle) as loading the file does."""
    from tabow.streamer.errors import FormatError
    from tabow.streamer.npz import KIND_NAMES, npz_kind
    from tabow.tools import data_summary

    kind = npz_kind(path)
    if kind == "other":
        raise FormatError(KIND_NAMES[kind], path)
    if kind == "clip":
        return data_summary.clip_summary(path), data_summary.describe_clip
    if kind == "recording":
        return data_summary.recording_summary(path), data_summary.describe_recording
    return summary(path), describe


# What inspect says of a dataset's own file (.amc, .c3d, .csv, .tagstream, …), which it does not read.
DATA_FILE_HINT = ("; inspect reads tabow's .npz files: `tabow convert` writes a dataset's files as clips, and "
                  "`tabow replay FILE` streams one as it is")


def cmd_inspect(args: argparse.Namespace) -> int:
    status = 0
    for path in args.files:
        try:
            info, describer = inspected(path)
        except FormatError as exc:
            hint = DATA_FILE_HINT if Path(path).suffix.lower() != ".npz" and "not an .npz archive" in str(exc) else ""
            print(f"tabow inspect: {exc}{hint}", file=sys.stderr)
            status = 2
            continue
        print(json.dumps(info) if args.json else describer(info))
    return status


def add_parser(sub) -> None:
    p = sub.add_parser("inspect", help="say what a model bundle holds and how tabow serve will serve it, or what a "
                                       "clip file or recording holds")
    p.add_argument("files", nargs="+", metavar="FILE",
                   help="model bundles from tabow train, clip files, recordings from tabow record (.npz)")
    p.add_argument("--json", action="store_true", help="one JSON object per file instead of text")
    p.set_defaults(func=cmd_inspect)
