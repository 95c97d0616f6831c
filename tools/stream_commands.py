"""``tabow eval msrc12 | cmu-mocap6 | stream | hdm05 --protocol replay``: the stream protocols' command lines.

Each protocol's runner reads the dataset, trains and replays as its module says (:mod:`~tabow.tools.msrc12_eval`,
:mod:`~tabow.tools.cmu_eval`, :mod:`~tabow.tools.stream_eval`) and returns its result row; :func:`main` prints
the table and writes the JSON and plots.  ``--model`` measures a pretrained bundle instead, served as ``tabow
serve`` would serve it (:func:`served_model`).
"""

from __future__ import annotations

import hashlib
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from tabow.engine.recognizer import member_mismatch
from tabow.models.serving import ServingSettings, served
from tabow.streamer.clip import Clip
from tabow.streamer.layouts import reaches

from . import cmu_eval, msrc12_eval
from .model_summary import training_summary
from .msrc12_config import Msrc12Config
from .reports import write_json
from .stream_eval import (FrameRun, StreamEvalConfig, clip_replay_row, cut, downsample, frame_row, markdown_table,
                          plot_frame_runs, run_frames)
from .training import NullCalibrationError, TrainConfig, some_of, train_bundle

logger = logging.getLogger(__name__)


def config_from_args(args: Any) -> StreamEvalConfig:
    """The protocol parameters given on the command line (defaults where absent): for ``tabow eval msrc12`` an
    :class:`Msrc12Config`, whose folds choose among the candidates its flags give."""
    msrc12 = getattr(args, "dataset", None) == "msrc12"
    config = (Msrc12Config if msrc12 else StreamEvalConfig)(adjacency=getattr(args, "adjacency", "run") or "run")
    for name, attribute in (("workers", "workers"), ("enter", "enter"), ("exit", "exit"),
                            ("decision_rate_hz", "decision_rate"), ("seed", "random_state")):
        value = getattr(args, attribute, None)
        if value is not None:
            setattr(config, name, value)
    if getattr(args, "words", None):
        config.n_words = int(args.words[0])
    if getattr(args, "windows", None):
        config.window_lengths_s = tuple(float(w) for w in args.windows)
    return _msrc12_candidates(args, config) if msrc12 else config


def _msrc12_candidates(args: Any, config: Msrc12Config) -> Msrc12Config:
    """``config`` with the MSRC-12 folds' tolerance, folds and candidates the command line gives."""
    for name, attribute in (("tolerance_s", "tolerance"), ("folds", "folds"), ("dev_streams", "dev_streams")):
        value = getattr(args, attribute, None)
        if value is not None:
            setattr(config, name, value)
    if getattr(args, "dev_rotation", False):
        config.dev_rotation = True
    if hasattr(args, "end_action_margin"):
        config.end_action_margin = args.end_action_margin
    if getattr(args, "null_thresholds", None) is not None:
        # Thresholds given on the command line are every τ's and concentration power's candidates.
        config.null_thresholds = tuple(args.null_thresholds)
        config.tau_null_thresholds, config.power_null_thresholds = {}, {}
    candidates = (("taus", "taus", float), ("neighbor_vetoes", "neighbor_veto", bool),
                  ("concentration_powers", "concentration_powers", float),
                  ("feature_ensembles", "feature_ensemble", bool), ("code_iters", "code_iters", int),
                  ("max_per_class", "max_per_class", int), ("body_components", "body_components", int),
                  ("velocity_spans", "velocity_span", float))
    for name, attribute, kind in candidates:
        if getattr(args, attribute, None):
            setattr(config, name, tuple(kind(v) for v in getattr(args, attribute)))
    if getattr(args, "dnpdl_atoms", None):
        config.dnpdl_atoms = (args.dnpdl_atoms,)
    return config


def _load_bundle(path: str):
    from tabow.models.bundle import ModelBundle

    return ModelBundle.load(path)


@dataclass(frozen=True)
class ServedModel:
    """A pretrained model with the engine options ``tabow serve`` would run it with.

    Attributes
    ----------
    bundle : ModelBundle
        With the null threshold it is served with.
    options : dict
        Keyword arguments of :class:`~tabow.engine.recognizer.Engine` besides ``config``'s (``members``
        always, the others when set).
    config : StreamEvalConfig
        The protocol's, with the decision rate and hysteresis it is served with.
    record : dict
        What it was served with, for the result row's ``served``.
    """

    bundle: Any
    options: dict[str, Any]
    config: StreamEvalConfig
    record: dict[str, Any]


def check_served_classes(model: str, classes: Sequence[str], labels: set[str], say: Callable[[str], None]) -> None:
    """Refuse a model that names none of the data's labels (its figures would all read 0, saying nothing), and
    say which labels it cannot name (each counts against it)."""
    known = set(classes)
    if not labels:
        raise SystemExit("tabow eval: the data labels no frame with an action (its frame labels are all empty, no "
                         "action): there is nothing to score")
    if not labels & known:
        raise SystemExit(f"tabow eval: the model {model} names none of the data's classes (the model's: "
                         f"{', '.join(sorted(known))}; the data's: {', '.join(sorted(labels))})")
    if labels - known:
        say(f"the model {model} cannot name {', '.join(sorted(labels - known))}: they count as missed")


def check_served_layouts(model: str, layout: str, layouts: set[str]) -> None:
    """Refuse a model no mapping reaches from the data's layouts: every frame would be refused, every figure 0."""
    unreached = sorted(name for name in layouts if not reaches(name, layout))
    if unreached:
        raise SystemExit(f"tabow eval: the model {model} takes {layout} skeletons, to which the data's "
                         f"{', '.join(unreached)} do not map (`tabow train … --layout` re-expresses its clips)")


def served_model(args: Any, config: StreamEvalConfig, labels: set[str] | None = None,
                 say: Callable[[str], None] = logger.warning, layouts: set[str] = frozenset(),
                 subjects: set[str] = frozenset()) -> ServedModel:
    """The bundle of ``--model`` served as ``tabow serve`` would serve it; with ``labels``, the data's, checked
    against them first (:func:`check_served_classes`, which tells ``say`` the labels it cannot name).
    ``subjects``, the data's, that the bundle was trained on are warned of and recorded
    (``tested_on_training_subjects``): figures on them are not held out.

    ``--member`` adds ensemble members (serve's ``--member``); ``--null-thresholds T`` replaces the bundle's
    threshold (0: never reject; serve's ``--null-threshold``); ``--neighbor-veto 0|1``,
    ``--concentration-powers P`` and ``--code-iters N`` are serve's ``--neighbor-veto``,
    ``--concentration-power`` and ``--code-iter``.  Each takes one value here: with no fold, there is
    nothing to choose between several.  ``--decision-rate``, ``--enter`` and ``--exit`` are serve's.  An
    option the command line does not give is the bundle's serving setting, as in ``tabow serve``, else
    ``config``'s (decision rate and hysteresis) or the engine's default.
    """
    trained = [flag for flag, name in (("--words", "words"), ("--windows", "windows"), ("--train", "train"))
               if getattr(args, name, None)]
    if trained:
        raise SystemExit(f"tabow eval {args.dataset}: {', '.join(trained)} shape what is trained, and --model "
                         f"{args.model} is trained already")
    bundle = _load_bundle(args.model)
    seen = sorted(set(training_summary(bundle.metadata)["subjects"] or ()) & set(subjects) - {""})
    if seen:
        logger.warning("the model %s was trained on %s, which this evaluation tests: its figures there are not "
                       "held out (train it with --subjects the others)", args.model, ", ".join(seen))
    if labels is not None:
        check_served_classes(args.model, bundle.classes, labels, say)
    check_served_layouts(args.model, bundle.input_layout, layouts)
    bundle, options, config = _as_served(args, bundle, config)
    members = list(getattr(args, "member", None) or ())
    options["members"] = [_load_bundle(path) for path in members]
    for path, member in zip(members, options["members"]):
        if (mismatch := member_mismatch(bundle, member, args.model)) is not None:
            raise SystemExit(f"tabow eval {args.dataset}: --member {path} {mismatch}")
    record = {"model": args.model, "members": members, "null_threshold": bundle.null_threshold,
              **config.engine_options(), **{k: v for k, v in options.items() if k != "members"},
              "tested_on_training_subjects": seen}
    return ServedModel(bundle, options, config, record)


def _as_served(args: Any, bundle: Any, config: StreamEvalConfig) -> tuple[Any, dict[str, Any], StreamEvalConfig]:
    """``bundle`` with the threshold, the engine options and the config (decision rate and hysteresis) serve's
    flags among the command line's give it (``--null-thresholds``, ``--neighbor-veto``, ``--code-iters``,
    ``--concentration-powers``: one value each; ``--window-length-power``), over the bundle's serving settings."""
    threshold = _one_value(args, "null_thresholds", "--null-thresholds")
    veto = _one_value(args, "neighbor_veto", "--neighbor-veto")
    settings = ServingSettings(
        decision_rate_hz=getattr(args, "decision_rate", None), enter=getattr(args, "enter", None),
        exit=getattr(args, "exit", None), code_iter=_one_value(args, "code_iters", "--code-iters"),
        neighbor_veto=None if veto is None else bool(veto),
        concentration_power=_one_value(args, "concentration_powers", "--concentration-powers"),
        null_threshold=None if threshold is None else float(threshold),
        window_length_power=getattr(args, "window_length_power", None)).over(bundle.serving)
    if (note := settings.uncalibrated_note(bundle.null_threshold, "--null-thresholds")) is not None:
        logger.warning("%s", note)
    engine = settings.engine_options()
    config = replace(config, **{key: engine.pop(key) for key in ("decision_rate_hz", "enter", "exit")
                                if key in engine})
    return settings.apply(bundle), engine, config


def _one_value(args: Any, attribute: str, flag: str) -> Any:
    """The one value of candidate flag ``flag`` (None when not given), where one model is trained or served."""
    values = getattr(args, attribute, None)
    if not values:
        return None
    if len(values) > 1:
        raise SystemExit(f"tabow eval {args.dataset}: {flag} takes one value here, the one model's (got "
                         f"{len(values)}: {' '.join(str(v) for v in values)}); several are candidates only when "
                         "folds choose")
    return values[0]


def _run_msrc12(args: Any, config: Msrc12Config, say: Callable[[str], None]):
    """``tabow eval msrc12``: (protocol name, result row, runs) of the folds, or of ``--model`` served."""
    from tabow.streamer.datasets import load_msrc12

    from .cli import dataset_dir

    root = dataset_dir("msrc12", args.data)
    persons = msrc12_persons(root, args.persons, args.gestures)
    if args.model:
        streams = load_msrc12(root, persons=persons, gestures=args.gestures)[:args.max_streams]
        served = served_model(args, config, {s.clip.label for s in streams}, say, {s.clip.layout for s in streams},
                              {s.clip.subject for s in streams})
        runs = msrc12_eval.msrc12_replay(served.bundle, streams, served.config, **served.options)
        return "pretrained-model", {**msrc12_eval.point_row(runs, config.tolerance_s), "served": served.record}, runs
    if len(persons) < 2:
        found = f"person {persons[0]}" if persons else "no person (no P<a>_<b>_<gesture>_p<person>.tagstream)"
        raise SystemExit(f"tabow eval msrc12: leave-persons-out needs at least two persons; {root} has {found}")
    # Each fold chooses its null threshold on one of its training persons and trains on the others.
    trained_on = min(len(persons) - len(test) for test in msrc12_eval.person_folds(persons, config.folds))
    if trained_on < 2:
        raise SystemExit(f"tabow eval msrc12: a fold trains on {trained_on} person(s) of {len(persons)} in "
                         f"{min(config.folds, len(persons))} folds and needs two (one to choose the null threshold "
                         f"on); " + ("give at least three --persons" if len(persons) < 3 else
                                     f"give more --folds (at most {len(persons)})"))
    say(f"MSRC-12: {len(persons)} persons in {min(config.folds, len(persons))} leave-persons-out folds, "
        f"tolerance ±{config.tolerance_s} s")
    row, runs = msrc12_eval.evaluate_msrc12(str(root), persons, config, args.max_streams, say, args.gestures)
    return f"leave-persons-out-{min(config.folds, len(persons))}-folds", row, runs


def msrc12_persons(root: Path, persons: Sequence[int] | None, gestures: Sequence[int] | None) -> list[int]:
    """``persons`` (default: every person with a stream in ``root``), each with a stream of ``gestures`` (any
    gesture when None); SystemExit naming those without one and the persons with one, before any training."""
    from tabow.streamer.datasets import msrc12_files, parse_msrc12_name

    present = sorted({parse_msrc12_name(tags).person for tags, _ in msrc12_files(root, gestures=gestures)})
    if not persons:
        return present
    absent = sorted(set(persons) - set(present))
    if absent:
        which = f" of gesture(s) {', '.join(map(str, gestures))}" if gestures else ""
        have = f"the persons with one are {', '.join(map(str, present))}" if present else "no person has one"
        raise SystemExit(f"tabow eval msrc12: --persons {', '.join(map(str, absent))}: no stream{which} in {root}; "
                         f"{have}")
    return list(persons)


def _run_cmu(args: Any, config: StreamEvalConfig, say: Callable[[str], None]):
    from tabow.streamer.datasets import load_cmu_mocap6

    from .cli import dataset_dir

    takes = [downsample(t, args.fps) for t in load_cmu_mocap6(dataset_dir("cmu-mocap6", args.data), cache=True)]
    if args.takes:
        names = {Path(t.source).stem: t for t in takes}
        unknown = sorted(set(args.takes) - set(names))
        if unknown:
            raise SystemExit(f"tabow eval cmu-mocap6: no take {', '.join(unknown)}; the takes are {', '.join(names)}")
        takes = [names[name] for name in args.takes]
        if len(takes) < 3 and not args.model:
            raise SystemExit(f"tabow eval cmu-mocap6: leave-one-take-out needs at least 3 takes, --takes gave "
                             f"{len(takes)}; with --model a trained model is measured on any number")
    if args.max_frames:
        takes = [cut_stream(t, args.max_frames) for t in takes]
    if args.model:
        return "pretrained-model", *_served_frame_result(args, takes, config, say)
    if getattr(args, "decision_rate", None) is None:
        config = replace(config, decision_rate_hz=cmu_eval.DECISION_RATE_HZ)
    protocol = cmu_eval.TakeProtocol()
    if args.windows:
        protocol = replace(protocol, window_sets=(tuple(float(w) for w in args.windows),))
    if args.words:
        protocol = replace(protocol, word_grid=tuple(int(w) for w in args.words))
    if getattr(args, "body_components", None):
        protocol = replace(protocol, body_components_grid=tuple(int(b) for b in args.body_components))
    if getattr(args, "velocity_span", None):
        protocol = replace(protocol, velocity_span_grid=tuple(float(v) for v in args.velocity_span))
    fixed = {name: int(getattr(args, name)) for name in ("enter", "exit") if getattr(args, name, None) is not None}
    row, runs = cmu_eval.evaluate(takes, config, protocol, say, fixed)
    return "leave-one-take-out", row, runs


# The protocol's own training fields, which say nothing of a model given (--model) or trained otherwise.
TRAINING_FIELDS = ("n_words", "window_lengths_s", "train")


def report_config(config: StreamEvalConfig, row: dict[str, Any]) -> dict[str, Any]:
    """The JSON report's ``config``: the protocol's, but where a model was served (``row["served"]``) or trained
    as ``tabow train`` trains (``row["trained"]``, decided as ``row["decided_with"]`` says) without its training
    fields, and with the decision rate and hysteresis the model was served with, so it never contradicts
    them."""
    out = asdict(config)
    if "served" in row or "trained" in row:
        for key in TRAINING_FIELDS:
            out.pop(key, None)
    served = row.get("served", {})
    out.update({key: served[key] for key in ("decision_rate_hz", "enter", "exit") if key in served})
    return out


def cut_stream(clip: Clip, n_frames: int) -> Clip:
    """The first ``n_frames`` of a labelled recording, its frame labels kept."""
    labels = None if clip.frame_labels is None else clip.frame_labels[:n_frames]
    return replace(cut(clip, 0, n_frames, clip.label), frame_labels=labels, source=clip.source)


def _frame_result(runs: list[FrameRun], config: StreamEvalConfig):
    return frame_row(runs, config.iou), runs


def stream_labels(streams: Sequence[Clip]) -> set[str]:
    """The action labels of recordings' frames ('' is no action, not a label)."""
    return {str(label) for stream in streams for label in set(stream.frame_labels)} - {""}


def _served_frame_result(args: Any, streams: Sequence[Clip], config: StreamEvalConfig, say: Callable[[str], None]):
    """The per-frame row and runs of ``--model`` served as :func:`served_model` says."""
    served = served_model(args, config, stream_labels(streams), say, {s.layout for s in streams},
                          {s.subject for s in streams})
    row, runs = _frame_result(run_frames(served.bundle, streams, served.config, say, **served.options), config)
    return {**row, "served": served.record}, runs


def _run_streams(args: Any, config: StreamEvalConfig, say: Callable[[str], None]):
    from tabow.streamer.datasets import load_clip_folder

    from .cli import check_atoms, in_layout

    if not args.streams or not (args.train or args.model):
        lacking = [flag for flag, given in (("--streams", args.streams), ("--train (or --model)",
                                                                          args.train or args.model)) if not given]
        raise SystemExit(f"tabow eval stream: give {' and '.join(lacking)}: the recordings to evaluate on "
                         "and what to train on (or a model)")
    for flag, folder in (("--streams", args.streams), ("--train", args.train)):
        if folder and not Path(folder).is_dir():
            raise SystemExit(f"tabow eval stream: {flag} {folder} is not a folder")
    streams = _labelled_streams(load_clip_folder(args.streams), args.streams)[:args.max_streams]
    if args.model:
        say(f"replaying {len(streams)} streams")
        return "held-out-streams", *_served_frame_result(args, streams, config, say)
    train_config = stream_train_config(args, config)
    training = load_clip_folder(args.train)
    seen = seen_in_training(training, streams, args)
    # Recordings among the training clips train as CMU mocap6's takes do, and as tabow train clips trains them
    # (boundary windows every 1/30 s, whatever rate this evaluation decides at), so the model measured is that one.
    clips, extra = cmu_eval.recording_training_set(in_layout(training, None, "eval stream"),
                                                   train_config.window_lengths_s)
    where = f"trained on {args.train}"
    check_served_classes(where, sorted({c.label for c in clips} - {""}), stream_labels(streams), say)
    check_atoms(getattr(args, "dnpdl_atoms", None), {c.label for c in clips} - {""}, "eval stream")
    check_served_layouts(where, clips[0].layout, {s.layout for s in streams})
    say(f"training on {len(clips)} clips and {len(extra)} boundary windows from {args.train}")
    bundle = train_bundle(clips, train_config, progress=say, extra_windows=extra)
    bundle, options, config = _as_served(args, bundle, config)
    say(f"replaying {len(streams)} streams")
    row, runs = _frame_result(run_frames(bundle, streams, config, say, **options), config)
    decided = {"null_threshold": bundle.null_threshold, **config.engine_options(), **options}
    protocol = "streams-seen-in-training" if seen["tested_on_training_recordings"] else "held-out-streams"
    return protocol, {**row, **seen, "trained": asdict(train_config), "decided_with": decided}, runs


def seen_in_training(training: Sequence[Clip], streams: Sequence[Clip], args: Any) -> dict[str, list[str]]:
    """What of ``streams`` the training clips hold too: refused for the same recordings (the same file or the
    same frames; ``--allow-shared-recordings`` goes on, with a warning), warned of for the same subjects.

    Returns
    -------
    dict
        ``tested_on_training_recordings`` (the streams' names) and ``tested_on_training_subjects``, for the
        result row: figures on them are not held out.
    """
    shared = shared_recordings(training, streams)
    if shared and not getattr(args, "allow_shared_recordings", False):
        raise SystemExit(f"tabow eval stream: --train {args.train} holds {len(shared)} of the --streams "
                         f"{args.streams} recordings ({some_of(shared)}): scored on what it trained on, the figures "
                         "would not be held out; give other recordings, or --allow-shared-recordings to go on")
    if shared:
        logger.warning("the model trains on %d of the recordings it is scored on (%s): its figures are not held "
                       "out", len(shared), some_of(shared))
    subjects = sorted({c.subject for c in training} & {s.subject for s in streams} - {""})
    if subjects:
        logger.warning("--train %s holds subjects %s, which --streams %s tests: the figures are not held out "
                       "across subjects (train on the others)", args.train, ", ".join(subjects), args.streams)
    return {"tested_on_training_recordings": shared, "tested_on_training_subjects": subjects}


def shared_recordings(training: Sequence[Clip], streams: Sequence[Clip]) -> list[str]:
    """The sources of ``streams`` that are among ``training`` too: the same file (paths resolved; a recording's
    stream by its ``#stream`` too) or the same frames (a copy elsewhere)."""
    trained = [_identity(c) for c in training]
    paths, frames = {path for path, _ in trained} - {""}, {frame for _, frame in trained}
    found = []
    for stream in streams:
        path, frame = _identity(stream)
        if path in paths or frame in frames:
            found.append(stream.source or "?")
    return found


def _identity(clip: Clip) -> tuple[str, str]:
    """A clip's resolved source ('' when it has none) and a digest of its rate and frames."""
    path, mark, stream = (clip.source or "").partition("#")
    digest = hashlib.sha256(f"{clip.fps}:{clip.positions.shape}".encode())
    digest.update(np.ascontiguousarray(clip.positions).tobytes())
    return (str(Path(path).resolve()) + mark + stream if path else "", digest.hexdigest())


def _labelled_streams(found: Sequence[Clip], folder: str) -> list[Clip]:
    """The recordings with frame labels among ``found``, those of fewer than two usable frames left out with a
    warning naming them; SystemExit when none is left."""
    from tabow.models.frames import usable_frames

    labelled = [s for s in found if s.frame_labels is not None]
    unlabelled = [s.source or "?" for s in found if s.frame_labels is None]
    if unlabelled and labelled:
        logger.warning("%d clip(s) without frame_labels left out (nothing to score them against): %s",
                       len(unlabelled), some_of(unlabelled))
    streams = [s for s in labelled if usable_frames(s).sum() >= 2]
    if len(streams) < len(labelled):
        left = [s.source or "?" for s in labelled if usable_frames(s).sum() < 2]
        logger.warning("%d recording(s) of fewer than two usable frames left out: %s", len(left), some_of(left))
    if not streams:
        # tabow record's recordings carry no labels (the wire protocol has none): the likeliest folder here.
        hint = (f" ({len(unlabelled)} clip(s) without frame_labels: tabow record's recordings and tabow convert "
                "clips of them have none, since frames on the wire carry no labels; tabow convert msrc12 or "
                "cmu-mocap6 writes labelled ones)") if unlabelled else ""
        raise SystemExit(f"tabow eval stream: no recording with frame_labels and two usable frames in {folder}{hint}")
    return streams


def stream_train_config(args: Any, config: StreamEvalConfig) -> TrainConfig:
    """What ``tabow eval stream --train`` trains: ``tabow train clips``'s defaults (:class:`TrainConfig`), with
    the training flags the command line gives, one value each (the one model)."""
    given = {"n_words": _one_value(args, "words", "--words"),
             "window_lengths_s": tuple(float(w) for w in args.windows) if getattr(args, "windows", None) else None,
             "n_components": getattr(args, "components", None),
             "body_components": _one_value(args, "body_components", "--body-components"),
             "velocity_span_s": _one_value(args, "velocity_span", "--velocity-span"),
             "heading_components": getattr(args, "heading_components", None),
             "acceleration": getattr(args, "acceleration", None)}
    base = TrainConfig()
    atoms = getattr(args, "dnpdl_atoms", None)
    return replace(base, random_state=config.seed, adjacency=config.adjacency,
                   dnpdl={**base.dnpdl, **({} if atoms is None else {"n_atoms": atoms})},
                   **{key: value for key, value in given.items() if value is not None})


def _run_hdm05_replay(args: Any, config: StreamEvalConfig, say: Callable[[str], None]):
    """HDM05 test actors' clips replayed one by one into an engine trained on the training actors, as
    :func:`hdm05_replay_models` trains and serves them."""
    from tabow.streamer.datasets import load_hdm05

    from .cli import dataset_dir
    from .protocols import HDM05_MEMBER_FEATURES, HDM05_SERVING, HDM05_TEST_ACTORS, HDM05_TRAIN_ACTORS

    root = dataset_dir("hdm05", args.data)
    test = load_hdm05(root, actors=HDM05_TEST_ACTORS, cache=True)
    say(f"replaying {len(test)} clips of {', '.join(HDM05_TEST_ACTORS)}")
    if args.model:
        served = served_model(args, config, {c.label for c in test}, say, {c.layout for c in test},
                              {c.subject for c in test})
        return "cross-actor-replay", {**clip_replay_row(served.bundle, test, served.config, **served.options),
                                      "served": served.record}, []
    train = load_hdm05(root, actors=HDM05_TRAIN_ACTORS, cache=True)
    # tabow train's defaults but for what the command line gives; the row's "trained" says what was trained.
    windows = args.windows and tuple(float(w) for w in args.windows)
    given = {key: value for key, value in (("n_words", args.words and int(args.words[0])),
                                           ("window_lengths_s", windows)) if value}
    serving = ServingSettings(window_length_power=getattr(args, "window_length_power", None)).over(HDM05_SERVING)
    trained = TrainConfig(random_state=config.seed, adjacency=config.adjacency, serving=serving, **given)
    config.n_words, config.window_lengths_s = trained.n_words, tuple(trained.window_lengths_s)
    bundle, options = hdm05_replay_models(train, trained, say)
    row = clip_replay_row(bundle, test, config, **options)
    # The member is trained as the model is but for its frame features.
    decided = {"null_threshold": bundle.null_threshold, **config.engine_options(),
               **{key: value for key, value in options.items() if key != "members"},
               "member_features": HDM05_MEMBER_FEATURES}
    return "cross-actor-replay", {**row, "trained": asdict(trained), "decided_with": decided}, []


def hdm05_replay_models(train: Sequence[Clip], config: TrainConfig,
                        progress: Callable[[str], None] | None = None) -> tuple[Any, dict[str, Any]]:
    """The models the HDM05 replay protocol serves, trained on ``train``, and the engine options that serve them.

    The model is ``config``'s, as ``tabow train hdm05`` makes it; its ensemble member (``tabow serve --member``)
    is trained with :data:`~tabow.tools.protocols.HDM05_MEMBER_FEATURES` in place of ``config``'s frame
    features.  The options are the model's serving settings and the member.
    """
    from .protocols import HDM05_MEMBER_FEATURES

    say = progress or (lambda message: None)
    bundle, options = served(train_bundle(train, config, progress=progress))
    say(f"ensemble member: {', '.join(f'{key} {value:g}' for key, value in HDM05_MEMBER_FEATURES.items())}")
    member = train_bundle(train, replace(config, **HDM05_MEMBER_FEATURES), progress=progress)
    return bundle, {**options, "members": [member]}


# What to give instead when a fold's training set is too small to calibrate the null threshold on.
MORE_DATA = {"msrc12": "give more persons or gestures (--persons, --gestures), or leave them out for all",
             "cmu-mocap6": "give more takes (--takes) or longer ones (a larger --max-frames, or none)",
             "stream": "give more training recordings (--train)",
             "hdm05-replay": "give more training clips"}

PROTOCOLS = {"msrc12": _run_msrc12, "cmu-mocap6": _run_cmu, "stream": _run_streams,
             "hdm05-replay": _run_hdm05_replay}


def main(args: Any, say: Callable[[str], None], config: StreamEvalConfig | None = None) -> int:
    """``tabow eval msrc12 | cmu-mocap6 | stream | hdm05 --protocol replay``: table, JSON and plots.

    ``config``: the protocol's parameters (default: :func:`config_from_args`).
    """
    if getattr(args, "member", None) and not args.model:
        raise SystemExit(f"tabow eval {args.dataset}: --member joins a --model (folds train their own ensembles)")
    config = config or config_from_args(args)
    start = time.perf_counter()
    key = "hdm05-replay" if args.dataset == "hdm05" else args.dataset
    try:
        protocol, row, runs = PROTOCOLS[key](args, config, say)
    except NullCalibrationError as exc:  # raised in a fold's worker: a subset too small to train on
        raise SystemExit(f"tabow eval {args.dataset}: a fold's {exc}; {MORE_DATA[key]}") from None
    row["wall_s"] = time.perf_counter() - start
    print(markdown_table(row))
    say(f"{args.dataset} {protocol}: done in {row['wall_s']:.1f} s")
    if args.json:
        write_json(args.json, args.dataset, protocol, [row], report_config(config, row))
        say(f"wrote {args.json}")
    if args.plots and not runs:
        say(f"{args.dataset} {protocol}: no timelines to plot (it replays clips one by one)")
    elif args.plots:
        plot = msrc12_eval.plot_point_runs if args.dataset == "msrc12" else plot_frame_runs
        for path in plot(args.plots, runs, args.dataset):
            say(f"wrote {path}")
    return 0
