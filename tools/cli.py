"""The ``tabow`` command line: one sub-command per job, each a thin layer over the library."""

from __future__ import annotations

import argparse
import errno
import logging
import math
import os
import re
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import threadpoolctl
import zmq

from tabow.streamer import endpoints
from tabow.streamer.errors import FormatError, SettingError
from tabow.models.adjacency import ADJACENCIES
from tabow.streamer.layouts import LAYOUTS, reaches
from tabow.tools import arguments, bench, demo, keys, live, model_summary, protocols

if TYPE_CHECKING:
    from tabow.tools.evaluation import EvalConfig
    from tabow.tools.training import TrainConfig

# What each dataset's loader reads, named when a folder holds none of it.
DATASET_FILES = {"hdm05": "HDM_*.amc takes beside their HDM_<actor>.asf", "msr-action3d": "a*_s*_e*_skeleton3D.txt",
                 "msrc12": "*.csv or *.csv.xz streams with their .tagstream", "cmu-mocap6": "amc/*.amc",
                 "clips": "*.npz clips, in any subfolder", "c3d": "*.c3d, in any subfolder"}
# tabow eval --pyramid: the clip encodings cross-validated.
PYRAMID_GRIDS = {"off": (False,), "on": (True,), "cv": (False, True)}
# tabow eval: featurizer options joining every cross-validated feature variant, per dataset when the
# command line does not set them.  On MSR-Action3D the heading-frame block (8 PCA dimensions) with
# acceleration validated highest for ta-bow+dnp-dl on the training subjects' folds (AS mean 91.8 %,
# against 88.9 % without them); elsewhere they have not been validated, so they stay off.
DEFAULT_FRAME_OPTIONS = {"msr-action3d": {"heading_components": 8, "acceleration": True}}
# tabow eval --codebook-blocks: tools.evaluation.CODEBOOK_BLOCKS, spelt out so that building the parser
# does not import the evaluation code (a test holds the two equal).
CODEBOOK_BLOCKS = ("off", "feature", "derivative")
# tabow eval: the codebook-blocks grid per dataset when the command line does not set it.  On MSR-Action3D
# one codebook per feature block validated higher for ta-bow+dnp-dl on the training subjects' folds than
# one codebook (AS mean 92.3 against 91.8 %), and the grid lets each set choose (92.8 %); adding one
# codebook per derivative order to the grid validated higher again (93.0 %; it takes AS1 and AS2);
# elsewhere not validated.
DEFAULT_CODEBOOK_BLOCKS = {"msr-action3d": ("off", "feature", "derivative")}
FRAME_OPTIONS_OFF = {"heading_components": 0, "acceleration": False, "position_weight": 1.0}
# tabow eval --protocol: each dataset's protocols, checked before its clips are read.
EVAL_PROTOCOLS = {"hdm05": (*protocols.HDM05_PROTOCOLS, "replay"), "msr-action3d": protocols.MSR_PROTOCOLS,
                  "clips": ("cross-subject",), "c3d": ("cross-subject",)}
# What to add to ZeroMQ's own message for the socket errors a user's endpoint causes.
ENDPOINT_FORM = f" ({endpoints.ENDPOINT_FORM})"
# A bind's host must be this machine's: a name that is no interface here and resolves to none of its
# addresses is ENODEV ("No such device"), an address of another machine EADDRNOTAVAIL.
LOCAL_ADDRESS = "a bind takes 127.0.0.1, 0.0.0.0 for every interface, or an interface's name or address"
ENDPOINT_HINTS = {zmq.EINVAL: ENDPOINT_FORM, zmq.EPROTONOSUPPORT: ENDPOINT_FORM,
                  zmq.EADDRINUSE: " (another process holds it: stop that process, or give another endpoint)",
                  errno.ENODEV: f" (its host is no interface here and resolves to no address of this machine, "
                                f"if at all: {LOCAL_ADDRESS})",
                  zmq.EADDRNOTAVAIL: f" (not an address of this machine: {LOCAL_ADDRESS})"}


# Commands whose clean-up must run on SIGTERM (timeout, CI, docker stop) as on Ctrl-C: bench's modes start
# `tabow serve` processes, which a SIGTERM's default action left running with no parent.
CLEAN_UP_ON_TERM = {"bench"}


class Terminated(KeyboardInterrupt):
    """SIGTERM raised where Ctrl-C raises KeyboardInterrupt, so that the same clean-up runs."""


def _raise_terminated(*_: object) -> None:
    raise Terminated


def progress_printer(start: float) -> Callable[[str], None]:
    """A ``say`` for progress messages: each printed to stderr with the seconds since ``start``."""
    def say(message: str) -> None:
        print(f"[{time.perf_counter() - start:7.1f} s] {message}", file=sys.stderr, flush=True)
    return say


def dataset_dir(dataset: str, data: str | Path) -> Path:
    """The dataset's own folder: ``data`` itself, or ``data/<dataset>`` when ``data`` is a root of datasets."""
    data = Path(data)
    from tabow.streamer.datasets import DATASET_FOLDERS, protect_data_root

    nested = data / DATASET_FOLDERS.get(dataset, "")
    path = nested if dataset in DATASET_FOLDERS and nested.is_dir() else data
    if path is nested:
        protect_data_root(data)
    if not path.is_dir():
        raise SystemExit(f"tabow: data folder {path} " + ("is a file; --data takes the folder holding the dataset"
                                                          if path.exists() else "does not exist"))
    return path


def load_clips(dataset: str, data: str | Path, subjects: list[str] | None = None, up: str | None = None,
               listed_only: bool = True):
    """Labelled clips of a clip dataset, optionally only of some subjects (``up``: C3D files' up axis).

    MSR-Action3D's are the 557 sequences its protocols list, or with ``listed_only`` False every file there.
    """
    from tabow.streamer import datasets

    root = dataset_dir(dataset, data)
    _ignored_up(dataset, up)
    if dataset == "hdm05":
        clips = datasets.load_hdm05(root, actors=subjects, cache=True)
    elif dataset == "msr-action3d":
        clips = datasets.load_msr_action3d(root, cvpr12_list=listed_only)
    elif dataset == "clips":
        clips = datasets.load_clip_folder(root)
    elif dataset == "c3d":
        clips = datasets.load_c3d_folder(root, up)
    elif dataset == "cmu-mocap6":
        clips = datasets.load_cmu_mocap6(root, cache=True)
    elif dataset == "msrc12":
        from tabow.tools.msrc12_config import Msrc12Config

        spans = Msrc12Config()  # the gesture instances the evaluation trains on
        clips = [s.labelled_recording(spans.before_s, spans.after_s) for s in msrc12_streams(root, subjects)]
    else:
        raise SystemExit(f"tabow: unknown dataset {dataset!r}")
    every = clips
    if subjects and dataset not in ("hdm05", "msrc12"):
        clips = [c for c in clips if c.subject in set(subjects)]
    if clips and subjects and dataset != "msrc12":
        have = set(hdm05_actors(root)) if dataset == "hdm05" else {c.subject for c in every} - {""}
        unknown = sorted(set(subjects) - have)
        if unknown:
            # A mistyped subject would leave that subject's clips out without a word.
            who = "actor" if dataset == "hdm05" else "subject"
            raise SystemExit(f"tabow: no clips of {who} {', '.join(unknown)} in {root}; its {who}s are "
                             f"{', '.join(sorted(have))}")
    if not clips and subjects:
        have = hdm05_actors(root) if dataset == "hdm05" else sorted({c.subject for c in every} - {""})
        who = "actors" if dataset == "hdm05" else "subjects"
        if have:
            raise SystemExit(f"tabow: no clips of {who} {', '.join(subjects)} in {root}; its {who} are "
                             f"{', '.join(have)}")
        if every:
            raise SystemExit(f"tabow: no clips of {who} {', '.join(subjects)} in {root}: none of its "
                             f"{len(every)} clips names a subject")
    if not clips:
        raise SystemExit(f"tabow: no clips found in {root}: {dataset} reads {DATASET_FILES[dataset]}")
    return clips


def msrc12_streams(root: Path, subjects: list[str] | None) -> list:
    """MSRC-12's streams in ``root``, only those of ``subjects`` (persons ``p01`` …) when given, the others not
    read; SystemExit naming the folder's persons when none is left."""
    from tabow.streamer import datasets

    persons = None
    if subjects:
        bad = [s for s in subjects if not re.fullmatch(r"p\d+", s)]
        if bad:
            raise SystemExit(f"tabow: MSRC-12's subjects are its persons p01 … p30, not {', '.join(bad)}")
        persons = {int(s[1:]) for s in subjects}
    streams = datasets.load_msrc12(root, persons)
    if not streams:
        have = sorted({datasets.parse_msrc12_name(tags).person for tags, _ in datasets.msrc12_files(root)})
        raise SystemExit(f"tabow: no MSRC-12 streams in {root}" + (
            f" of persons {', '.join(subjects)}; its persons are {', '.join(f'p{p:02d}' for p in have)}"
            if have and subjects else ""))
    return streams


def hdm05_actors(root: Path) -> list[str]:
    """The actors of the HDM05 clips in ``root``, read from their file names."""
    from tabow.streamer import datasets

    return sorted({datasets.parse_hdm05_name(amc).actor for amc in root.glob("HDM_*.amc")})


def cmd_train(args: argparse.Namespace) -> int:
    from tabow.tools.cmu_eval import recording_training_set
    from tabow.tools.training import NullCalibrationError, train_bundle

    say = progress_printer(time.perf_counter())
    # Settings refused before the data is read: a training that would stop there costs minutes of reading.
    config = checked_train_config(args, train_defaults(args.dataset))
    refuse_output_in_clips(args, "the model written there would be read as one of its clips", "it")
    say(f"reading {args.dataset} from {args.data}")
    clips, _ = training_data(args.dataset, args.data, args.subjects, args.up)
    clips = in_layout(clips, args.layout, "train")
    # Continuous recordings train as CMU mocap6's evaluation trains its takes.
    clips, extra = recording_training_set(clips, config.window_lengths_s)
    # After the recordings' label segments are cut: their own label is '', their classes are the segments'.
    check_atoms(args.dnpdl_atoms, {c.label for c in [*clips, *extra]} - {""}, f"train {args.dataset}")
    if extra:
        say(f"{len(clips)} label segments and {len(extra)} windows across their changes")
    check_windows(args, config, clips)
    try:
        bundle = train_bundle(clips, config, progress=say, extra_windows=extra)
    except NullCalibrationError as exc:
        raise SystemExit(f"tabow train: {exc}; give more clips per class") from None
    except ValueError as exc:  # what training refuses before it starts: too few classes, an absent null class
        raise SystemExit(f"tabow train: {exc}") from None
    path = bundle.save(args.out)
    if (note := bundle.serving.uncalibrated_note(bundle.null_threshold)) is not None:
        print(f"tabow train: {note}", file=sys.stderr)
    timings = bundle.metadata["timings"]
    print(f"model: {path} ({len(bundle.classes)} classes, {len(bundle.library)} library clips, "
          f"w={bundle.n_words}, {bundle.classifier.dictionary.shape[1]} atoms); trained in {timings['total_s']:.1f} s: "
          + ", ".join(f"{k[:-2]} {v:.1f} s" for k, v in timings.items() if k != "total_s"))
    still = bundle.still_threshold
    null = model_summary.null_threshold_text(bundle.null_threshold, bundle.serving)
    print(f"no action below: {null}, stillness threshold "
          f"{'none' if still is None else f'{still:.3g} m'} of joint spread over {min(config.window_lengths_s):g} s"
          + (f"; no action also when it names {', '.join(bundle.null_classes)}" if bundle.null_classes else ""))
    if bundle.serving.to_json():
        print(f"served with {bundle.serving.describe()} (tabow serve's flags override them)")
    return 0


def check_atoms(atoms: int | None, classes: set[str], command: str) -> None:
    """``--dnpdl-atoms``: refused, before any training, when ``classes`` that many atoms each would overfill a
    DNP-DL dictionary (:data:`~tabow.models.dictionary.MAX_ATOMS`; a class of fewer windows takes fewer)."""
    from tabow.models.dictionary import MAX_ATOMS

    if atoms is not None and atoms * len(classes) > MAX_ATOMS:
        raise SystemExit(f"tabow {command}: --dnpdl-atoms {atoms} x {len(classes)} classes = "
                         f"{atoms * len(classes):,} atoms, over the {MAX_ATOMS:,} a DNP-DL dictionary may hold "
                         f"(its memory grows with their square); give at most {MAX_ATOMS // len(classes):,}")


def check_windows(args: argparse.Namespace, config: TrainConfig, clips: list) -> None:
    """``--windows`` no training clip fills: refused (a live stream would wait that long for a first decision,
    decided on windows no clip trained), and when they would also overfill serve's default window memory;
    a model overfilling it for its words is only warned of, serve's --max-window-mib serving it."""
    from tabow.engine.limits import ServerLimits, window_bytes

    windows = config.window_lengths_s
    longest = max(c.n_frames / c.fps for c in clips)
    named = f"--windows {' '.join(f'{w:g}' for w in windows)}"
    # Lengths in milliseconds read as seconds: a thousandth of them would have fit.
    hint = "; seconds, not milliseconds?" if 100 <= min(windows) <= 1000 * longest else ""
    if args.windows and min(windows) > longest:
        raise SystemExit(f"tabow train {args.dataset}: {named}: no training clip fills even the shortest window, "
                         f"{min(windows):g} s (the longest clip is {longest:.3g} s){hint}")
    need = window_bytes(config.n_words, windows, float(np.median([c.fps for c in clips])))
    limit = ServerLimits.max_window_bytes
    if need <= limit:
        return
    if max(windows) > longest:
        raise SystemExit(f"tabow train {args.dataset}: {named}: the model's windows would take {need / 2**20:.3g} "
                         f"MiB a stream, over tabow serve's default --max-window-mib {limit / 2**20:g}, and its "
                         f"longest is longer than every training clip ({longest:.3g} s){hint}")
    logging.getLogger(__name__).warning(
        "the model's windows (%s, %d words) take %.3g MiB a stream, over tabow serve's default --max-window-mib %g: "
        "serve it with --max-window-mib %d or more", named, config.n_words, need / 2**20, limit / 2**20,
        math.ceil(need / 2**20))


def in_layout(clips: list, layout: str | None, command: str) -> list:
    """``--layout``: the clips re-expressed in ``layout`` (None: as they are); a one-line refusal when no mapping
    leads there, or when the clips are in several layouts and none is given (naming those all of them reach)."""
    if layout is None:
        found = Counter(clip.layout for clip in clips)
        if len(found) > 1:
            common = [name for name in sorted(LAYOUTS) if all(reaches(source, name) for source in found)]
            raise SystemExit(f"tabow {command}: the clips are in several layouts ("
                             + ", ".join(f"{n} {name}" for name, n in sorted(found.items()))
                             + "); --layout L re-expresses them in one: "
                             + (", ".join(common) if common else "none is reached from all of them"))
        return clips
    try:
        return [clip.in_layout(layout) for clip in clips]
    except KeyError as exc:
        raise SystemExit(f"tabow {command}: {exc.args[0]}") from None


LAYOUT_HELP = ("the clips re-expressed in this layout (one a mapping reaches from theirs), the one a model then "
               "takes: coco-17 for `tabow camera` (the face points are the clips' head), or one layout for a "
               "folder that mixes them")


def _ignored_up(dataset: str, up: str | None) -> None:
    if up is not None and dataset != "c3d":
        logging.getLogger(__name__).warning("--up is a C3D folder's up axis; %s's files say their own: ignored",
                                            dataset)


def train_defaults(dataset: str) -> TrainConfig:
    """``tabow train``'s defaults for ``dataset``, known before its data is read.

    MSRC-12's are its evaluation's (:mod:`tabow.tools.msrc12_eval`): 1 s windows, 64 words, a 0.2 s velocity
    span and the stillness threshold the 5 % quantile of the gesture instances' spreads, the background between
    gestures a class whose decisions are no action, served as :data:`~tabow.tools.msrc12_eval.MSRC12_SERVING`
    says.  CMU mocap6's are its evaluation's (:mod:`tabow.tools.cmu_eval`): 0.5 and 1 s windows (every 0.1 s
    inside the segments), 128 words, the body block and the 0.2 s velocity span, and DNP-DL's input power 0.3,
    served as :data:`~tabow.tools.cmu_eval.SERVING` says.  HDM05's are :class:`TrainConfig`'s, served as
    :data:`~tabow.tools.protocols.HDM05_SERVING` says (as its replay protocol serves its model, beside a member
    of other frame features).  Elsewhere :class:`TrainConfig`'s.
    """
    from tabow.tools.training import TrainConfig

    if dataset == "cmu-mocap6":
        from tabow.tools.cmu_eval import default_train_config

        return default_train_config()
    if dataset == "hdm05":
        return TrainConfig(serving=protocols.HDM05_SERVING)
    if dataset != "msrc12":
        return TrainConfig()
    from tabow.tools import msrc12_eval
    from tabow.tools.msrc12_config import Msrc12Config

    config = Msrc12Config()
    train = msrc12_eval.msrc12_train_config(config, features=config.feature_candidates()[0])
    return replace(train, serving=msrc12_eval.MSRC12_SERVING)


def training_data(dataset: str, data: str | Path, subjects: list[str] | None,
                  up: str | None = None) -> tuple[list, TrainConfig]:
    """The clips ``tabow train`` trains on and the dataset's training defaults (:func:`train_defaults`; ``up``:
    C3D files' up axis).

    MSRC-12's are those its evaluation trains on (:mod:`tabow.tools.msrc12_eval`): each gesture instance
    around an action point, and the background between them.  CMU mocap6's are its evaluation's
    (:mod:`tabow.tools.cmu_eval`): the takes, whose label segments and windows across each change train.
    Elsewhere the clips are the dataset's; continuous recordings among them train as CMU's takes do.
    """
    if dataset in ("cmu-mocap6", "msrc12"):
        _ignored_up(dataset, up)
    if dataset != "msrc12":
        return load_clips(dataset, data, subjects, None if dataset == "cmu-mocap6" else up), train_defaults(dataset)
    from tabow.tools import msrc12_eval
    from tabow.tools.msrc12_config import Msrc12Config

    streams = msrc12_streams(dataset_dir(dataset, data), subjects)
    config = Msrc12Config()
    return msrc12_eval.msrc12_training_clips(streams, config, config.max_per_class[0]), train_defaults(dataset)


def train_config(args: argparse.Namespace, base: TrainConfig) -> TrainConfig:
    """``base`` with the ``tabow train`` options the command line gives."""
    given = {"n_words": args.words, "n_components": args.components, "adjacency": args.adjacency,
             "window_lengths_s": tuple(args.windows) if args.windows else None,
             "body_components": args.body_components, "velocity_span_s": args.velocity_span,
             "heading_components": args.heading_components, "acceleration": args.acceleration or None}
    dnpdl = {**base.dnpdl, **({} if args.dnpdl_atoms is None else {"n_atoms": args.dnpdl_atoms})}
    return replace(base, dnpdl=dnpdl, serving=live.serving_from_args(args).over(base.serving),
                   **{key: value for key, value in given.items() if value is not None})


def checked_train_config(args: argparse.Namespace, base: TrainConfig) -> TrainConfig:
    """:func:`train_config`, a setting it refuses a one-line ``SystemExit`` naming the flags."""
    windows = tuple(args.windows) if args.windows else base.window_lengths_s
    span = base.velocity_span_s if args.velocity_span is None else args.velocity_span
    check_velocity_spans(f"train {args.dataset}", (span,), windows, args.velocity_span is not None,
                         bool(args.windows))
    try:
        return train_config(args, base)
    except ValueError as exc:
        raise SystemExit(f"tabow train {args.dataset}: {exc}") from None


def check_velocity_spans(command: str, spans: tuple[float, ...], windows: tuple[float, ...], spans_given: bool,
                         windows_given: bool, span: str | None = None) -> None:
    """Refuse velocity spans longer than the shortest window (a bundle's loader refuses them), naming
    ``--velocity-span`` (or ``span``, a span no flag sets) and ``--windows``, and which are the defaults."""
    longest, shortest = max(spans), min(windows)
    if longest <= shortest:
        return
    named = span or f"--velocity-span {longest:g} s" + ("" if spans_given else " (the default here)")
    lengths = f"--windows {' '.join(f'{w:g}' for w in windows)}" + ("" if windows_given else ", the default here")
    raise SystemExit(f"tabow {command}: {named} is longer than the shortest window, {shortest:g} s ({lengths}): "
                     "the velocity would difference frames no window holds together; give "
                     + ("" if span else f"--velocity-span at most {shortest:g} or ") + "longer --windows")


def frame_options(args: argparse.Namespace) -> dict:
    """The featurizer options of ``tabow eval``: as given, else the dataset's defaults; those left off dropped."""
    given = {key: getattr(args, key) for key in FRAME_OPTIONS_OFF}
    defaults = DEFAULT_FRAME_OPTIONS.get(args.dataset, {})
    chosen = {key: defaults.get(key) if value is None else value for key, value in given.items()}
    return {key: value for key, value in chosen.items() if value is not None and value != FRAME_OPTIONS_OFF[key]}


def codebook_blocks(args: argparse.Namespace) -> tuple[str, ...]:
    """The codebook-blocks grid of ``tabow eval``: as given, else the dataset's default, else one codebook."""
    return tuple(args.codebook_blocks or DEFAULT_CODEBOOK_BLOCKS.get(args.dataset, ("off",)))


def eval_config(args: argparse.Namespace) -> EvalConfig:
    """The clip evaluation's configuration from ``tabow eval`` arguments: as given, else the dataset's defaults."""
    from tabow.tools import evaluation

    # MSR-Action3D's clips are about 40 frames: one codebook's histogram of so few frames is sparse, so it
    # always concatenates eight; elsewhere validation chooses between one and eight.
    short_clips = args.dataset == "msr-action3d"
    config = evaluation.EvalConfig(adjacency=args.adjacency, n_components=args.components,
                                   cv_by_subject=not args.cv_mixed_subjects, velocity=not args.pose_only,
                                   standardize=not args.no_standardize, dnpdl_input_power=args.dnpdl_power,
                                   mirror_train=args.mirror_train, speed_factors=tuple(args.speed_train),
                                   cv_folds=args.cv_folds, cv_repeats=args.cv_repeats, cv_refit=args.cv_refit,
                                   idf=args.idf, shared_choice=args.shared_choice, selection=args.selection,
                                   random_state=args.random_state,
                                   codebooks_grid=tuple(args.codebooks or ((8,) if short_clips else (1, 8))),
                                   pyramid_grid=PYRAMID_GRIDS[args.pyramid or ("cv" if short_clips else "off")])
    if args.body_components:
        config.body_components_grid = tuple(args.body_components)
    if args.velocity_span:
        config.velocity_span_grid = tuple(args.velocity_span)
    config.frame_options = frame_options(args)
    if args.dnpdl_taus:
        config.dnpdl_tau_grid = tuple(args.dnpdl_taus)
    if args.dnpdl_omegas:
        config.dnpdl_omega_grid = tuple(args.dnpdl_omegas)
    if args.dnpdl_atoms:
        config.dnpdl["n_atoms"] = args.dnpdl_atoms
    if args.words:
        config.word_grid = tuple(args.words)
    config.codebook_blocks_grid = codebook_blocks(args)
    if args.workers:
        config.workers = args.workers
    return config


# tabow eval's protocols: what eval_protocol says of a command line, and how a refusal names them.
CLIP_PROTOCOLS = frozenset({"hdm05", "hdm05-random", "msr-action3d", "clips", "c3d"})
STREAM_PROTOCOLS = frozenset({"msrc12", "cmu-mocap6", "stream", "hdm05-replay"})
_PROTOCOL_NAMES = {"hdm05": "hdm05 (cross-actor)", "hdm05-random": "hdm05 --protocol random",
                   "hdm05-replay": "hdm05 --protocol replay"}
_FEATURE_READERS = CLIP_PROTOCOLS | {"stream"}
_SERVED = {"msrc12", "stream", "model"}
# The protocols that read each option of tabow eval where they are not its group's (add_eval_parser); "model":
# any stream protocol given --model, which it serves as tabow serve would with serve's flags.
EVAL_FLAG_READERS = {
    "body_components": _FEATURE_READERS | {"msrc12", "cmu-mocap6"},
    "velocity_span": _FEATURE_READERS | {"msrc12", "cmu-mocap6"},
    "position_weight": CLIP_PROTOCOLS, "pose_only": CLIP_PROTOCOLS, "no_standardize": CLIP_PROTOCOLS,
    "dnpdl_atoms": CLIP_PROTOCOLS | {"msrc12", "stream"},
    "train_fraction": {"hdm05-random"}, "seeds": {"hdm05-random"}, "train_subjects": {"clips", "c3d"},
    "train": {"stream"}, "streams": {"stream"}, "allow_shared_recordings": {"stream"},
    "max_streams": {"msrc12", "stream"},
    "null_thresholds": _SERVED, "neighbor_veto": _SERVED, "concentration_powers": _SERVED, "code_iters": _SERVED,
    "window_length_power": {"stream", "model", "hdm05-replay"},
}
# What a stream protocol trains or chooses, which a --model run, trained already, does not read.
TRAINED_OPTIONS = frozenset({
    "components", "pose_only", "no_standardize", "body_components", "velocity_span", "heading_components",
    "acceleration", "position_weight", "dnpdl_taus", "dnpdl_omegas", "dnpdl_atoms", "dnpdl_power", "taus",
    "feature_ensemble", "max_per_class", "dev_streams", "dev_rotation", "end_action_margin", "folds", "train",
    "allow_shared_recordings"})


def eval_protocol(args: argparse.Namespace) -> str:
    """The protocol ``tabow eval`` runs: a dataset's name, or ``hdm05-random`` or ``hdm05-replay``."""
    if args.dataset == "hdm05" and args.protocol in ("random", "replay"):
        return f"hdm05-{args.protocol}"
    return args.dataset


def check_eval_flags(args: argparse.Namespace) -> None:
    """Refuse an option the protocol does not read: given, it would change nothing without a word."""
    protocol = eval_protocol(args)
    served = bool(getattr(args, "model", None)) and protocol in STREAM_PROTOCOLS
    for dest, (flag, readers, default) in getattr(args, "eval_flags", {}).items():
        if getattr(args, dest, default) == default:
            continue
        if served and dest in TRAINED_OPTIONS:
            raise SystemExit(f"tabow eval {args.dataset}: {flag} shapes what is trained or chosen, and --model "
                             f"{args.model} is trained already; given here it would change nothing")
        if protocol in readers or (served and "model" in readers):
            continue
        names = ", ".join(sorted(_PROTOCOL_NAMES.get(name, name) for name in readers - {"model"}))
        raise SystemExit(f"tabow eval {args.dataset}: {flag} is not read by this protocol, only by {names}"
                         + (" and any stream protocol with --model" if "model" in readers else "")
                         + "; given here it would change nothing")


def is_stream_protocol(args: argparse.Namespace) -> bool:
    """Whether ``tabow eval`` runs a stream protocol (:mod:`~tabow.tools.stream_commands`), not a clip one."""
    return args.dataset in ("msrc12", "cmu-mocap6", "stream") or (args.dataset == "hdm05" and args.protocol == "replay")


def check_eval_arguments(args: argparse.Namespace) -> None:
    """Refuse, before any data is read, a protocol the dataset lacks or a missing ``--data``."""
    known = EVAL_PROTOCOLS.get(args.dataset, ())
    if args.protocol is not None and args.protocol not in known:
        takes = f"one of {', '.join(known)}" if known else "no --protocol"
        raise SystemExit(f"tabow eval {args.dataset}: unknown protocol {args.protocol!r}; it takes {takes}")
    if args.layout and is_stream_protocol(args):
        raise SystemExit(f"tabow eval {args.dataset}: --layout is for the clip protocols; a stream protocol "
                         "measures a model trained with `tabow train … --layout` through --model")
    if args.data is None and args.dataset != "stream":
        raise SystemExit(f"tabow eval {args.dataset}: give --data DIR, the dataset's folder or a folder holding it")
    check_eval_flags(args)
    if args.dataset == "stream" and args.model:
        given = [flag for flag, value in (("--data", args.data), ("--random-state", args.random_state)) if value]
        if given:
            verb = "shape" if len(given) > 1 else "shapes"
            raise SystemExit(f"tabow eval stream: {' and '.join(given)} {verb} what is trained or drawn, and --model "
                             f"{args.model} is trained already; given here it would change nothing")
    check_eval_spans(args)
    if eval_protocol(args) == "msrc12":
        from tabow.streamer.msrc12 import GESTURE_NAMES
        from tabow.tools.msrc12_eval import BACKGROUND

        check_atoms(args.dnpdl_atoms, {*map(str, args.gestures or GESTURE_NAMES), BACKGROUND}, "eval msrc12")
    if args.methods:
        from tabow.tools.evaluation import METHODS

        unknown = [m for m in args.methods if m not in METHODS]
        if unknown:
            raise SystemExit(f"tabow eval: unknown methods {unknown}; known: {', '.join(METHODS)}")


def check_eval_spans(args: argparse.Namespace) -> None:
    """The stream protocols that train: refuse, before any fold starts, a velocity span candidate longer than
    the shortest window it would train with (:func:`check_velocity_spans`)."""
    from tabow.tools.training import TrainConfig

    protocol = eval_protocol(args)
    if args.model or protocol not in STREAM_PROTOCOLS:
        return
    windows = tuple(args.windows or ())
    if protocol == "msrc12":
        from tabow.tools.msrc12_config import Msrc12Config

        # Its bundles' 1 s windows (tools.msrc12_eval.msrc12_train_config).
        spans, windows = Msrc12Config().velocity_spans, windows or (1.0,)
    elif protocol == "cmu-mocap6":
        from tabow.tools.cmu_eval import TakeProtocol

        take = TakeProtocol()
        spans, windows = take.velocity_span_grid, windows or tuple(w for s in take.window_sets for w in s)
    elif protocol == "hdm05-replay":
        # Its member's frame features are the body block's with a 0.2 s span; --velocity-span is not read.
        member = protocols.HDM05_MEMBER_FEATURES["velocity_span_s"]
        check_velocity_spans(f"eval {args.dataset}", (member,), windows or TrainConfig().window_lengths_s, False,
                             bool(windows), f"the {member:g} s velocity span of its member model")
        return
    else:
        spans, windows = (TrainConfig().velocity_span_s,), windows or TrainConfig().window_lengths_s
    given = getattr(args, "velocity_span", None)
    check_velocity_spans(f"eval {args.dataset}", tuple(given or spans), windows, bool(given), bool(args.windows))


def cmd_eval(args: argparse.Namespace) -> int:
    from tabow.tools import evaluation, reports

    say = progress_printer(time.perf_counter())
    check_eval_arguments(args)
    if is_stream_protocol(args):
        from tabow.tools import stream_commands

        return stream_commands.main(args, say)
    clips = in_layout(load_clips(args.dataset, args.data, up=args.up), args.layout, "eval")
    check_atoms(args.dnpdl_atoms, {c.label for c in clips} - {""}, "eval")
    if args.dataset in ("clips", "c3d"):
        from tabow.tools.training import warn_of_copies, warn_of_near_labels

        clips = classifiable(clips)
        warn_of_near_labels({c.label for c in clips} - {""})
        warn_of_copies(clips)
    try:
        splits = clip_splits(args, clips)
    except ValueError as exc:  # the data does not split as the protocol says: too few subjects or classes
        raise SystemExit(f"tabow eval {args.dataset}: {exc}") from None
    config = eval_config(args)
    methods = list(dict.fromkeys(args.methods or evaluation.METHODS))  # a method named twice runs once
    recorded = evaluation.grouping_as_run(clips, splits, config)
    try:
        runs = evaluation.evaluate(clips, splits, methods, config, progress=say)
    except ValueError as exc:  # settings the data cannot take: more words than frames, more PCA dimensions than joints
        logging.getLogger(__name__).debug("evaluation refused", exc_info=True)
        raise SystemExit(f"tabow eval {args.dataset}: {exc} (tabow -vv eval … shows where)") from None
    rows = reports.aggregate(runs)
    print(reports.markdown_table(rows))
    protocol = args.protocol or ("cross-subject" if args.dataset in ("clips", "c3d") else splits[0].subset)
    if args.json:
        from dataclasses import asdict

        reports.write_json(args.json, args.dataset, protocol, rows, {**asdict(recorded), "layout": clips[0].layout})
        say(f"wrote {args.json}")
    if args.plots:
        for path in reports.write_plots(args.plots, runs, f"{args.dataset}-{protocol}"):
            say(f"wrote {path}")
    return 0


def classifiable(clips: list) -> list:
    """The clips of a user's folder with two usable frames or more, the others left out with a warning naming
    them, as ``tabow train`` leaves them out (a clip of no frame has nothing to classify)."""
    from tabow.models.frames import usable_frames
    from tabow.tools.training import some_of

    kept = [c for c in clips if usable_frames(c).sum() >= 2]
    if len(kept) < len(clips):
        left = [c.source or "?" for c in clips if usable_frames(c).sum() < 2]
        logging.getLogger(__name__).warning("%d clip(s) of fewer than two usable frames (marked valid, at most a "
                                            "quarter of their joints lost) left out: %s", len(left), some_of(left))
    return kept


def clip_splits(args: argparse.Namespace, clips: list) -> list["protocols.Split"]:
    """The splits of ``tabow eval``'s clip protocols; ValueError when the clips do not split so.

    ``clips`` and ``c3d`` folders split by ``--train-subjects``, and their clips must all be labelled.
    """
    if args.dataset == "hdm05":
        return protocols.hdm05_splits(clips, args.protocol or "cross-actor", args.train_fraction, args.seeds)
    if args.dataset == "msr-action3d":
        return protocols.msr_splits(clips, args.protocol or "as-cross-subject")
    if not args.train_subjects:
        subjects = sorted({c.subject for c in clips if c.subject})
        raise ValueError("give --train-subjects, the subjects whose clips train (the others' test); the clips' "
                         f"subjects: {', '.join(subjects) if subjects else 'none (no clip names one)'}")
    unlabelled = [c for c in clips if not c.label]
    if unlabelled:
        raise ValueError(f"{len(unlabelled)} of the {len(clips)} clips have no label (the first: "
                         f"{unlabelled[0].source or '?'}); it classifies labelled clips, and recordings with "
                         "frame_labels go to `tabow eval stream`")
    unknown = sorted(set(args.train_subjects) - {c.subject for c in clips})
    if unknown:
        # A mistyped subject would test the subject meant instead, without a word.
        have = ", ".join(sorted({c.subject for c in clips} - {""})) or "none"
        raise ValueError(f"no clip is of subject {', '.join(unknown)} (the clips' subjects: {have})")
    from tabow.tools.training import near_names

    # One performer under two spellings, one training and one testing, reads as a subject the model never saw.
    straddling = [group for group in near_names({c.subject for c in clips} - {""})
                  if 0 < len(set(group) & set(args.train_subjects)) < len(group)]
    if straddling:
        logging.getLogger(__name__).warning(
            "subjects that differ only in case or spacing are split between training and test: %s (one "
            "performer under two names is tested on their own training clips)",
            "; ".join(", ".join(map(repr, group)) for group in straddling))
    split = protocols.cross_subject(clips, args.train_subjects, "cross-subject")
    unseen = sorted({clips[i].label for i in split.test} - {clips[i].label for i in split.train})
    if unseen:
        logging.getLogger(__name__).warning("no training clip is of class %s: its test clips count as wrong",
                                            ", ".join(unseen))
    return [split]


def cmd_convert(args: argparse.Namespace) -> int:
    from tabow.streamer.clip import save_clip

    out = Path(args.out)
    refuse_output_in_clips(args, "the clips written there would be read again as the folder's own", "them")
    clips = load_clips(args.dataset, args.data, args.subjects, args.up, listed_only=False)
    replaced = 0
    for clip, name in zip(clips, converted_names(clips, dataset_dir(args.dataset, args.data))):
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        replaced += (out / name).exists()
        save_clip(out / name, clip)
    print(f"wrote {len(clips)} clips to {out}"
          + (f", replacing {replaced} files of the same names" if replaced else ""))
    return 0


def refuse_output_in_clips(args: argparse.Namespace, read_as: str, them: str) -> None:
    """Refuse ``--out`` inside a ``clips`` dataset's ``--data``: every ``.npz`` below that folder is read as one
    of its clips (other datasets read their own formats only)."""
    if args.dataset == "clips" and _inside(Path(args.out), dataset_dir(args.dataset, args.data)):
        raise SystemExit(f"tabow {args.command} clips: --out {args.out} is inside --data {args.data}, so {read_as} "
                         f"by every later run; write {them} elsewhere")


def _inside(path: Path, folder: Path) -> bool:
    """Whether ``path`` is ``folder`` or below it (links resolved)."""
    return path.resolve() == folder.resolve() or folder.resolve() in path.resolve().parents


COMPRESSION_SUFFIXES = (".xz", ".gz", ".bz2")


def clip_file_stem(name: str) -> str:
    """A data file's name without its format suffix and any compression suffix before it: ``P1_1_1_p01.csv.xz``
    gives ``P1_1_1_p01`` and ``take.v2.c3d`` gives ``take.v2``."""
    path = Path(name)
    if path.suffix.lower() in COMPRESSION_SUFFIXES:
        path = Path(path.stem)
    return path.stem or name


def converted_names(clips: list, root: Path) -> list[Path]:
    """Where ``tabow convert`` writes each clip, relative to its output folder, one distinct name per clip.

    A clip read from a file under ``root`` keeps that file's path below it, with ``.npz`` for its format (and
    compression) suffix, so two takes of one name in different subfolders stay two files; a recording's
    stream (source ``<file>.npz#<stream>``) is ``<file>.<stream>.npz``, a ``/`` in the stream's name a ``-``;
    any other is ``<label>_<subject>``.  A name taken already gets ``_2``, ``_3``, … before its ``.npz``.
    """
    # Absolute without following links: a folder of links to the dataset's files keeps their names.
    root = Path(os.path.normpath(root.absolute()))
    names, taken = [], set()
    for clip in clips:
        file, cut, stream = clip.source.partition(".npz#")
        source = Path(os.path.normpath(Path(file + (".npz" if cut else "")).absolute())) if file else None
        if source is not None and source.is_relative_to(root):
            base = source.relative_to(root)
            base = base.with_name(clip_file_stem(base.name) + (f".{stream.replace('/', '-')}" if stream else ""))
        else:
            base = Path(f"{clip.label or 'clip'}_{clip.subject or 'unknown'}")
        name, k = base.with_name(base.name + ".npz"), 1
        while name in taken:
            k += 1
            name = base.with_name(f"{base.name}_{k}.npz")
        taken.add(name)
        names.append(name)
    return names


C3D_DATASET_HELP = "c3d: every .c3d marker file under --data, as kinect-v1 clips (HDM05-named ones labelled)"


def add_up_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--up", choices=live.C3D_UP_AXES, type=str.upper,
                        help="c3d: the files' up axis (default: each file's POINT:Y_SCREEN, else +Z; a negative "
                             "axis with '=': --up=-Y)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tabow", description="Recognise actions in live 3-D skeleton streams and retrieve the nearest "
        "library clips (TA-BoW + DNP-DL). `tabow demo` runs the whole path on generated motion; "
        "`tabow COMMAND -h` says what each command takes.")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-v info, -vv debug)")
    sub = parser.add_subparsers(dest="command", required=True)
    add_train_parser(sub)
    add_eval_parser(sub)
    add_convert_parser(sub)
    live.add_parsers(sub)
    keys.add_parsers(sub)
    demo.add_parser(sub)
    model_summary.add_parser(sub)
    bench.add_parser(sub)
    # -v after the command's name too (`tabow serve -v`); SUPPRESS leaves a -v before it standing.
    for command in sub.choices.values():
        command.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                             help="more logging (-v info, -vv debug)")
    return parser


def add_train_parser(sub) -> None:
    p = sub.add_parser("train", help="train a model bundle from a dataset")
    p.add_argument("dataset", choices=["hdm05", "msr-action3d", "msrc12", "cmu-mocap6", "clips", "c3d"],
                   help=C3D_DATASET_HELP)
    p.add_argument("--data", required=True, help="the dataset's folder (or a folder holding it)")
    p.add_argument("--subjects", nargs="+", help="train only on these subjects/actors (msrc12: persons p01 …)")
    p.add_argument("--out", required=True, type=arguments.output_file(".npz", kind="model"),
                   help="model bundle to write (.npz; an existing model there is replaced)")
    add_up_argument(p)
    p.add_argument("--layout", choices=sorted(LAYOUTS), help=f"train on {LAYOUT_HELP}")
    p.add_argument("--words", type=arguments.positive_int, help="codebook size w (default 128; msrc12: 64)")
    p.add_argument("--components", type=arguments.positive_int, help="LPP dimension d (default 20)")
    p.add_argument("--adjacency", choices=ADJACENCIES, help="TA-BoW adjacency (default run)")
    p.add_argument("--windows", type=arguments.positive_number, nargs="+",
                   help="window lengths in seconds (default 1 2 3; msrc12: 1; cmu-mocap6: 0.5 1)")
    p.add_argument("--body-components", type=arguments.whole_number,
                   help="body-frame joint positions reduced by PCA to this many dimensions (default 0: off; "
                        "cmu-mocap6: 8)")
    p.add_argument("--velocity-span", type=arguments.non_negative_number,
                   help="seconds the velocity features difference over (default 0: consecutive frames; msrc12 and "
                        "cmu-mocap6: 0.2)")
    p.add_argument("--heading-components", type=arguments.whole_number,
                   help="joint positions in the heading frame (world vertical kept) reduced by PCA to this many "
                        "dimensions (default 0: off)")
    p.add_argument("--acceleration", action="store_true",
                   help="add each frame block's second derivative over the velocity span")
    p.add_argument("--dnpdl-atoms", type=arguments.dnpdl_atoms,
                   help="DNP-DL atoms per class, at most each class's training windows (default: min(class size, "
                        "20))")
    live.add_serving_arguments(p.add_argument_group(
        "serving settings", "written into the bundle: how tabow serve and tabow eval --model run it unless "
                            "their own flags say otherwise"), "the protocol's for msrc12, cmu-mocap6 and hdm05")
    p.set_defaults(func=cmd_train)


def add_eval_parser(sub) -> None:
    """``tabow eval``: one parser for every protocol, its options grouped by the protocols that read them."""
    p = sub.add_parser("eval", help="evaluate on a dataset's protocol")
    p.add_argument("dataset", choices=["hdm05", "msr-action3d", "clips", "c3d", "msrc12", "cmu-mocap6", "stream"],
                   help=C3D_DATASET_HELP)
    p.add_argument("--data", help="the dataset's folder (or a folder holding it)")
    add_up_argument(p)
    p.add_argument("--protocol", help="hdm05: cross-actor | random | replay (test clips through the live engine); "
                                      "msr-action3d: as-cross-subject | cross-subject")
    p.add_argument("--layout", choices=sorted(LAYOUTS),
                   help=f"clip protocols: train and test on {LAYOUT_HELP}")
    p.add_argument("--json", type=arguments.output_file(kind="report"), help="write the results as JSON here")
    p.add_argument("--plots", type=arguments.output_folder, help="write PNG plots into this folder")
    p.add_argument("--random-state", type=arguments.seed, default=0,
                   help="the seed of the validation folds (clip evaluations), the featurizer's LPP sample, the "
                        "codebooks, DNP-DL's initialisation and (stream protocols) the training-instance draw (0)")
    p.add_argument("--workers", type=arguments.positive_int,
                   help="processes: the stream protocols' folds, the clip protocols' k-means fits and validation "
                        "candidates (2; the figures do not depend on it)")
    p.add_argument("--words", type=arguments.positive_int, nargs="+", help="codebook sizes to cross-validate over")
    p.add_argument("--adjacency", choices=ADJACENCIES, default="run", help="TA-BoW adjacency (default run)")
    groups = [
        (_add_eval_features, "frame features", "the clip protocols' and stream's (--train); msrc12 and cmu-mocap6 "
                                               "take --body-components and --velocity-span as their candidates",
         CLIP_PROTOCOLS | {"stream"}),
        (_add_eval_clips, "clip protocols", "hdm05, msr-action3d, clips, c3d: the splits, the clip encodings and "
                                            "their validation", CLIP_PROTOCOLS),
        (_add_eval_dnpdl, "DNP-DL", "the clip protocols' (--dnpdl-atoms msrc12's and stream's too)", CLIP_PROTOCOLS),
        (_add_eval_streams, "stream protocols", "msrc12, cmu-mocap6, stream and hdm05 --protocol replay: training, "
                                                "the engine and a pretrained model", STREAM_PROTOCOLS),
        (_add_eval_msrc12, "msrc12", "the persons and streams, and the candidates each fold chooses on its "
                                     "development persons", {"msrc12"}),
        (_add_eval_cmu, "cmu-mocap6", None, {"cmu-mocap6"}),
    ]
    readers = {}
    for add, title, description, group_readers in groups:
        group = p.add_argument_group(title, description)
        add(group)
        for action in group._group_actions:  # argparse keeps no public list of a group's options
            readers[action.dest] = (action.option_strings[0],
                                    frozenset(EVAL_FLAG_READERS.get(action.dest, group_readers)), action.default)
    p.set_defaults(func=cmd_eval, eval_flags=readers)


def _add_eval_features(g) -> None:
    g.add_argument("--components", type=arguments.positive_int, default=20, help="LPP dimension d")
    g.add_argument("--pose-only", action="store_true", help="frame features without the velocity term (the paper's)")
    g.add_argument("--no-standardize", action="store_true", help="k-means on unscaled frame features")
    g.add_argument("--body-components", type=arguments.whole_number, nargs="+",
                   help="body-frame joint positions reduced by PCA to this many dimensions (0: off), "
                        "cross-validated with --velocity-span (default: 0 8; cmu-mocap6: 8, chosen per take on "
                        "inner folds; msrc12: 0 8, chosen per fold on development persons)")
    g.add_argument("--velocity-span", type=arguments.non_negative_number, nargs="+",
                   help="seconds the velocity features difference over (0: consecutive frames), "
                        "cross-validated with --body-components (default: 0 0.2; cmu-mocap6 and msrc12: 0.2, "
                        "candidates chosen per take or fold)")
    g.add_argument("--heading-components", type=arguments.whole_number,
                   help="add joint positions in the heading frame (world vertical kept), reduced by PCA to this "
                        "many dimensions, in every feature variant (0: off; default: 8 on msr-action3d, else off)")
    g.add_argument("--acceleration", action=argparse.BooleanOptionalAction,
                   help="add each frame block's second derivative (the moving-pose descriptor's acceleration; "
                        "default: on for msr-action3d, else off)")
    g.add_argument("--position-weight", type=arguments.non_negative_number,
                   help="factor on the body and heading blocks after standardisation (default 1)")


def _add_eval_clips(g) -> None:
    g.add_argument("--train-fraction", type=arguments.train_fraction, nargs="+",
                   help="hdm05 random: fractions of each class for training")
    g.add_argument("--seeds", type=arguments.positive_int, default=5,
                   help="hdm05 random: number of random splits per fraction")
    g.add_argument("--train-subjects", nargs="+", help="clips, c3d: subjects that train")
    g.add_argument("--methods", nargs="+", help="methods to run (default: all)")
    g.add_argument("--pyramid", choices=sorted(PYRAMID_GRIDS),
                   help="clip vectors of the whole clip (off), also of each half (on: a temporal pyramid, 3x the "
                        "dimensions) or either, chosen by cross-validation (cv; the default on msr-action3d, "
                        "else off)")
    g.add_argument("--codebooks", type=arguments.positive_int, nargs="+",
                   help="k-means codebooks of different seeds, their encodings concatenated; several values are "
                        "cross-validated (default: 8 on msr-action3d, whose 40-frame clips give sparse "
                        "histograms; 1 8 elsewhere)")
    g.add_argument("--codebook-blocks", nargs="+", choices=CODEBOOK_BLOCKS,
                   help="one codebook over the whole frame vector (off) or one of w words per "
                        "feature block (feature: distances, body, heading, each with its rates) or per derivative "
                        "order (derivative: positions, rates, accelerations), their encodings side by side; "
                        "several values are cross-validated (default: off feature derivative on msr-action3d, "
                        "else off).  Offline evaluation only (a model bundle holds one codebook)")
    g.add_argument("--idf", action="store_true",
                   help="weight each clip-vector dimension by its inverse document frequency over the training "
                        "clips")
    g.add_argument("--mirror-train", action="store_true",
                   help="add a left/right mirrored copy of every training clip")
    g.add_argument("--speed-train", type=arguments.speed_factor, nargs="+", default=(), metavar="FACTOR",
                   help="add a copy of every training clip performed FACTOR times as fast (e.g. 0.8 1.25; "
                        "copies train, never validate)")
    g.add_argument("--cv-folds", type=arguments.at_least_two, default=3,
                   help="validation folds inside the training split (grouped by subject: 5 on MSR is leave-one-out)")
    g.add_argument("--cv-repeats", type=arguments.positive_int, default=1,
                   help="distinct partitions into cv-folds whose folds all validate each candidate (1), at that "
                        "many times the validation fits")
    g.add_argument("--cv-mixed-subjects", action="store_true",
                   help="cross-validate with folds that share subjects (default: folds grouped by subject)")
    g.add_argument("--cv-refit", action="store_true",
                   help="fit the frame features and codebooks inside each validation fold on its training part "
                        "only, as the test split's never see the test subjects (features prepared cv-folds + 1 "
                        "times instead of once)")
    g.add_argument("--shared-choice", action="store_true",
                   help="choose each method's candidate once for all of the protocol's splits, by its validation "
                        "accuracy averaged over them, instead of per split")
    g.add_argument("--selection", choices=("accuracy", "accuracy-margin", "margin"), default="accuracy",
                   help="how validation chooses a method's candidate: the best accuracy, of equals the first in "
                        "grid order (accuracy) or the one whose validation clips the classifier separates most "
                        "(accuracy-margin: the mean margin of each clip's true class over the best other), or "
                        "the largest such margin (margin)")


def _add_eval_dnpdl(g) -> None:
    g.add_argument("--dnpdl-taus", type=arguments.positive_number, nargs="+",
                   help="DNP-DL tau values to cross-validate over (default: 0.001 0.01 0.03 0.1 0.3)")
    g.add_argument("--dnpdl-omegas", type=arguments.non_negative_number, nargs="+",
                   help="DNP-DL omega values (weight of the distance to the class mean code) to cross-validate "
                        "over (default: 0.05 0, the paper's and the class residual alone)")
    g.add_argument("--dnpdl-atoms", type=arguments.dnpdl_atoms,
                   help="DNP-DL atoms per class (default: min(class size, 20); msrc12: "
                                                   "that and 40, chosen per fold)")
    g.add_argument("--dnpdl-power", type=arguments.positive_number, default=0.5,
                   help="DNP-DL input map h**p (0.5: Hellinger; 1: the paper's raw histograms)")


def _add_eval_streams(g) -> None:
    g.add_argument("--train", help="stream: folder of training clips")
    g.add_argument("--streams", help="stream: folder of continuous recordings with frame_labels")
    g.add_argument("--allow-shared-recordings", action="store_true",
                   help="stream: go on when --train holds recordings of --streams (refused otherwise: the figures "
                        "would not be held out; the JSON names them)")
    g.add_argument("--model", help="stream protocols: use this bundle instead of training per fold, served as "
                                   "tabow serve serves it: --member, --null-thresholds, --neighbor-veto, "
                                   "--concentration-powers and --code-iters then take one value each, as serve's "
                                   "--member, --null-threshold, --neighbor-veto, --concentration-power, --code-iter")
    g.add_argument("--member", action="append", metavar="MODEL",
                   help="with --model: a further bundle of the same classes and layout; decisions average the "
                        "models' class scores (repeat for more)")
    g.add_argument("--max-streams", type=arguments.positive_int,
                   help="msrc12, stream: replay at most this many test streams")
    g.add_argument("--windows", type=arguments.positive_number, nargs="+", help="stream protocols: window lengths, s")
    g.add_argument("--decision-rate", type=arguments.decision_rate, metavar="HZ",
                   help="stream protocols: the engine's decisions per second in every replay (10, cmu-mocap6's "
                        "leave-one-take-out 30; serve's --decision-rate)")
    g.add_argument("--enter", type=arguments.positive_int,
                   help="stream protocols: decisions to adopt a label (2; cmu-mocap6: chosen per take among 1-6)")
    g.add_argument("--exit", type=arguments.positive_int,
                   help="stream protocols: decisions to drop a label (3; cmu-mocap6: chosen per take among 1-20)")
    g.add_argument("--window-length-power", type=arguments.window_length_power, metavar="A",
                   help="hdm05 --protocol replay, stream and --model: decide by the window of highest confidence "
                        "times its length to the power A (serve's --window-length-power; default: the model's, "
                        "hdm05's 2, else 0)")


def _add_eval_msrc12(g) -> None:
    g.add_argument("--tolerance", type=arguments.positive_number,
                   help="msrc12: detection tolerance around an action point, s (1.0)")
    g.add_argument("--folds", type=arguments.at_least_two, help="msrc12: leave-persons-out folds (5)")
    g.add_argument("--persons", type=arguments.positive_int, nargs="+", help="msrc12: only these persons")
    g.add_argument("--gestures", type=arguments.msrc12_gesture, nargs="+",
                   help="msrc12: only the streams of these gestures (1-12)")
    g.add_argument("--max-per-class", type=arguments.positive_int, nargs="+",
                   help="msrc12: candidate caps on training instances per class, chosen per fold (300)")
    g.add_argument("--null-thresholds", type=arguments.null_threshold, nargs="*",
                   help="msrc12: candidate null thresholds chosen per fold on training persons, for every "
                        "--taus candidate (default: 0.02-0.1 at tau 0.001, 0.1-0.5 at 0.01; none: calibrated); "
                        "stream, and any stream protocol with --model: one value, serve's --null-threshold")
    g.add_argument("--taus", type=arguments.positive_number, nargs="+",
                   help="msrc12: candidate DNP-DL tau of the decisions, chosen with the null threshold (0.001 0.01)")
    g.add_argument("--neighbor-veto", type=int, nargs="+", choices=(0, 1),
                   help="msrc12: candidates (0 off, 1 on) of rejecting a decision whose nearest library clip names "
                        "the other of its two best classes, chosen with the null threshold (0 1); stream and "
                        "--model: one value")
    g.add_argument("--concentration-powers", type=arguments.concentration_power, nargs="+",
                   help="msrc12: candidate powers of the code concentration in a decision's confidence (its "
                        "class scores' margin times the concentration to the power; 0: the margin alone), chosen "
                        "with the null threshold (1 0); stream and --model: one value")
    g.add_argument("--feature-ensemble", type=int, nargs="+", choices=(0, 1),
                   help="msrc12: candidates (0 one frame-feature variant, 1 all of them as an ensemble) chosen "
                        "with the null threshold (0 1)")
    g.add_argument("--code-iters", type=arguments.code_iter, nargs="+",
                   help="msrc12: candidate FISTA steps per decision, chosen with the null threshold (30); stream "
                        "and --model: one value")
    g.add_argument("--dev-streams", type=arguments.positive_int,
                   help="msrc12: streams replayed to choose the null threshold (100)")
    g.add_argument("--dev-rotation", action="store_true",
                   help="msrc12: every fold chooses on four of the next fold's test persons instead of the last "
                        "fifth of its training persons")
    g.add_argument("--end-action-margin", type=arguments.end_action_margin, metavar="M", default=argparse.SUPPRESS,
                   help="msrc12: after the choice, each gesture whose development F1 with its action events at its "
                        "segments' ends beats that at its confidence peaks by more than M takes them there "
                        "(none: every gesture at its peaks; default: none)")


def _add_eval_cmu(g) -> None:
    g.add_argument("--fps", type=arguments.positive_number, help="cmu-mocap6: downsample the takes to about this rate")
    g.add_argument("--max-frames", type=arguments.positive_int, help="cmu-mocap6: only the first frames of each take")
    g.add_argument("--takes", nargs="+", metavar="NAME",
                   help="cmu-mocap6: only these takes (e.g. 14_14 14_20: those a model trained with --subjects 13 "
                        "never saw)")


def add_convert_parser(sub) -> None:
    p = sub.add_parser("convert", help="write a dataset as the project's .npz clips")
    p.add_argument("dataset", choices=["hdm05", "msr-action3d", "msrc12", "cmu-mocap6", "clips", "c3d"],
                   help=C3D_DATASET_HELP)
    p.add_argument("--data", required=True, help="a folder holding the dataset's folder (or that folder itself)")
    p.add_argument("--subjects", nargs="+", help="convert only these subjects' or actors' clips")
    p.add_argument("--out", required=True, type=arguments.output_folder, help="output folder")
    add_up_argument(p)
    p.set_defaults(func=cmd_convert)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # Our matrices are small: multi-threaded BLAS only contends for the cores (100× slower seen on 2 cores).
    # SciPy's own OpenBLAS (the compiled solver's products go through it) is loaded first, so that
    # the limit reaches it as well as NumPy's.
    import scipy.linalg.cython_blas  # noqa: F401

    threadpoolctl.threadpool_limits(limits=1, user_api="blas")
    level = [logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)]
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    terms = args.command in CLEAN_UP_ON_TERM and threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_terminated) if terms else None
    try:
        return args.func(args) or 0
    except FormatError as exc:
        # Bad input (a model, key, clip or dataset file): the message names the file and what is wrong in it.
        print(f"tabow {args.command}: {exc}", file=sys.stderr)
        return 2
    except SettingError as exc:
        # A setting that cannot work (TABOW_CACHE inside the data): the message says what to change.
        print(f"tabow {args.command}: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # The reader of our output went away (`tabow inspect … | head`): nothing more to say, to anyone.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except zmq.ZMQError as exc:
        # A socket the command binds or connects: ZeroMQ names the endpoint and what is wrong with it.
        logging.getLogger(__name__).debug("socket error", exc_info=True)
        print(f"tabow {args.command}: {exc}{ENDPOINT_HINTS.get(exc.errno, '')}", file=sys.stderr)
        return 2
    except OSError as exc:
        # A file or folder the command reads or writes: missing, not a folder, no permission, a full disk.
        logging.getLogger(__name__).debug("file error", exc_info=True)
        print(f"tabow {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        # Ctrl-C in a command that does not stop on it by itself (serve, replay and record do, and say so), or
        # the SIGTERM of a command that cleans up on it: 128 + the signal's number, as a shell says it.
        terminated = isinstance(exc, Terminated)
        print(f"tabow {args.command}: {'terminated' if terminated else 'interrupted'}", file=sys.stderr)
        return 143 if terminated else 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def entry() -> int:
    """The ``tabow`` console script: :func:`main`, a refusal raised as ``SystemExit(message)`` exiting with
    status 2 as every other refusal of what the command was given does (Python's own exit for it is 1, the
    status of a command that ran and failed: no frame came, the device was lost)."""
    try:
        return main()
    except SystemExit as exc:
        if not isinstance(exc.code, str):
            raise
        print(exc.code, file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(entry())
