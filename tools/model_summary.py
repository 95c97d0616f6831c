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
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tabow.models.bundle_file import MAX_BUNDLE_BYTES, BundleParts, memory_sizes, read_parts
from tabow.models.serving import ServingSettings
from tabow.streamer.errors import FormatError


def summary(path: str | Path) -> dict[str, Any]:
    """A JSON-serialisable account of the bundle at ``path``; raises ``BundleError`` as loading does."""
    parts: BundleParts = read_parts(Path(path))
    meta, frame, settings = parts.meta, parts.frame, parts.settings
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
        "memory_bytes": sum(memory_sizes(parts.arrays).values()),
        "frame_features": {"lpp_dimensions": int(frame.lpp_components.shape[1]),
                           "body_components": frame.body_components,
                           "heading_components": frame.heading_components,
                           "velocity": frame.velocity, "velocity_span_s": frame.velocity_span_s,
                           "acceleration": frame.acceleration},
        "fps": settings["fps"],
        "null_threshold": settings["null_threshold"],
        "still_threshold": settings["still_threshold"],
        "serving": settings["serving"].to_json(),
        "training": training_summary(meta.get("extra", {})),
    }


def training_summary(extra: dict[str, Any]) -> dict[str, Any]:
    """What a bundle's training summary (its ``extra`` metadata, as ``tabow train`` writes it) says of the
    training: clips, windows, subjects and seconds, each None when absent or unreadable, and ``malformed``,
    what is wrong with the rest.

    No engine reads the summary, so loading does not check it beyond its being an object: a bundle whose
    summary some tool wrote wrongly still serves, and a reader of it gets this instead of a crash (a string
    of subjects, seconds as text, NaN, which JSON output cannot carry).
    """
    data, timings = extra.get("training_data", {}), extra.get("timings", {})
    malformed = [f"{name} is {value!r:.60}, not an object" for name, value in
                 (("training_data", data), ("timings", timings)) if not isinstance(value, dict)]
    data, timings = (value if isinstance(value, dict) else {} for value in (data, timings))

    def read(name: str, value: Any, ok: bool, want: str) -> Any:
        if value is not None and not ok:
            malformed.append(f"{name} is {value!r:.60}, not {want}")
        return value if value is not None and ok else None

    def whole(value: Any) -> bool:
        return isinstance(value, int) and not isinstance(value, bool) and value >= 0

    subjects = data.get("subjects")
    total = timings.get("total_s")
    return {"clips": read("training_data.clips", data.get("clips"), whole(data.get("clips")), "a count"),
            "windows": read("training_data.windows", data.get("windows"), whole(data.get("windows")), "a count"),
            "subjects": read("training_data.subjects", subjects, isinstance(subjects, list)
                             and all(isinstance(subject, str) for subject in subjects), "a list of names"),
            "total_s": read("timings.total_s", total, isinstance(total, (int, float)) and not isinstance(total, bool)
                            and math.isfinite(total) and total >= 0, "seconds"),
            "malformed": malformed}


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
        f"  {info['memory_bytes'] / 2**20:.3g} MiB of arrays and atom matrices once loaded (a bundle may take "
        f"{MAX_BUNDLE_BYTES / 2**20:g} MiB)",
    ]
    if training["clips"] is not None:
        lines.append(f"  trained on {training['clips']} clips"
                     + (f" ({training['windows']} windows)" if training["windows"] is not None else "")
                     + f" of subjects {', '.join(training['subjects'] or []) or '(unnamed)'}"
                     + (f" in {training['total_s']:.1f} s" if training["total_s"] is not None else ""))
    if training["malformed"]:
        lines.append(f"  training summary malformed: {'; '.join(training['malformed'])}")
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
        # allow_nan=False: NaN and Infinity are no JSON; every number of a summary is checked finite.
        print(json.dumps(info, allow_nan=False) if args.json else describer(info))
    return status


def add_parser(sub) -> None:
    p = sub.add_parser("inspect", help="say what a model bundle holds and how tabow serve will serve it, or what a "
                                       "clip file or recording holds")
    p.add_argument("files", nargs="+", metavar="FILE",
                   help="model bundles from tabow train, clip files, recordings from tabow record (.npz)")
    p.add_argument("--json", action="store_true", help="one JSON object per file instead of text")
    p.set_defaults(func=cmd_inspect)
