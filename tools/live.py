"""The live commands: serve, replay, listen, record, camera."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import TYPE_CHECKING, Any

import zmq

from tabow.engine.limits import ServerLimits
from tabow.streamer.errors import FormatError
from tabow.streamer.marker_skeleton import UP_AXES as C3D_UP_AXES
from tabow.tools.arguments import (
    code_iter, concentration_power, decision_rate, endpoint, joint_confidence, non_negative_number, null_threshold,
    positive_int, positive_number, recording_path, replay_speed, still_threshold, stream_name, window_length_power,
    ContextPair, binding_only, connect_endpoint, window_mib,
)
from tabow.tools.stop_request import StopRequest

if TYPE_CHECKING:
    from tabow.engine.server import RecognitionServer
    from tabow.models.serving import ServingSettings

log = logging.getLogger(__name__)


def serving_from_args(args: argparse.Namespace) -> "ServingSettings":
    """The serving settings a command line of :func:`add_serving_arguments` gives (None where it says nothing)."""
    from tabow.models.serving import ServingSettings

    return ServingSettings(decision_rate_hz=args.decision_rate, enter=args.enter, exit=args.exit,
                           code_iter=args.code_iter, neighbor_veto=args.neighbor_veto,
                           concentration_power=args.concentration_power, null_threshold=args.null_threshold,
                           end_actions=None if args.end_actions is None else tuple(args.end_actions),
                           window_length_power=args.window_length_power)


def with_still_threshold(model: Any, still: float | None) -> Any:
    """``model`` with the stillness threshold the command line gives (0: never), if it gives one."""
    return model if still is None else dataclasses.replace(model, still_threshold=still or None)


def client_keys(args: argparse.Namespace) -> Callable[[zmq.Socket], None] | None:
    """What makes a client socket a CURVE client of the server, as ``--curve-keys`` and ``--client`` say (None:
    a plain socket); a missing or broken key file (a FormatError, which ``tabow`` reports), or a name that is
    not a client's, stops the command with exit status 2."""
    if not args.curve_keys:
        if args.client is not None:  # it named a key, which without a folder to find it in meant nothing
            print(f"tabow {args.command}: --client {args.client} needs --curve-keys DIR, the folder holding "
                  f"server.key and clients/{args.client}.key_secret", file=sys.stderr)
            raise SystemExit(2)
        return None
    from tabow.engine.curve import ClientKeys

    try:
        return ClientKeys.load(args.curve_keys, client_name(args)).secure
    except FormatError:
        raise
    except ValueError as exc:  # the name refused, a usage error as argparse's are
        print(f"tabow {args.command}: {exc}", file=sys.stderr)
        raise SystemExit(2) from exc


def client_name(args: argparse.Namespace) -> str:
    """The client key ``--client`` names (default ``client``)."""
    return args.client or "client"


def keys_hint(args: argparse.Namespace, role: str, refused: bool = False) -> str:
    """What a client command that heard nothing says of CURVE keys, whose refusals it cannot see otherwise:
    ``refused`` when the server refused this client's key (the socket's monitor said so)."""
    if refused:
        key = Path(args.curve_keys, "clients", f"{client_name(args)}.key")
        return (f"the server refused this client's key: copy {key} into the clients/ folder of the server's key "
                f"folder and send the server SIGHUP (this {role} keeps trying)")
    if args.curve_keys:
        return (f"with --curve-keys the server must run with --curve-keys too and list this client's key "
                f"({Path(args.curve_keys, 'clients', client_name(args) + '.key')} in its clients/ folder)")
    return f"a server with --curve-keys ignores a {role} without keys (give --curve-keys DIR --client NAME)"


def serving_parts(args: argparse.Namespace) -> tuple[Any, dict[str, Any]]:
    """The model ``tabow serve`` serves and its recognizer options, read from the files the command line names.

    Each engine option is the command line's, else the model's serving settings, else the engine's default.
    """
    from tabow.engine.live_model import LiveModel
    from tabow.engine.recognizer import member_mismatch

    # The live parts only: rebuilding the fitted estimators would import scikit-learn, half the start-up.
    model = LiveModel.load(args.model)
    settings = serving_from_args(args).over(model.serving)
    if (note := settings.uncalibrated_note(model.null_threshold)) is not None:
        print(f"tabow serve: {args.model}: {note}", file=sys.stderr)
    bundle = with_still_threshold(settings.apply(model), args.still_threshold)
    half_life_s, weight = args.context or (None, 0.0)
    members = [LiveModel.load(path) for path in args.member or ()]
    for path, member in zip(args.member or (), members):
        # Named by its file here: the engine, which has no file names, would say "ensemble member 1".
        if (mismatch := member_mismatch(model, member, args.model)) is not None:
            raise ValueError(f"--member {path} {mismatch}")
        if member.serving != model.serving:
            print(f"tabow serve: {path}: its serving settings ({member.serving.describe()}) are not {args.model}'s "
                  f"({model.serving.describe()}); an ensemble is served with the main model's", file=sys.stderr)
    return bundle, dict(top_k=args.top_k, min_joint_confidence=args.min_joint_confidence, members=members,
                        context_half_life_s=half_life_s, context_weight=weight, **settings.engine_options())


def make_server(args: argparse.Namespace) -> RecognitionServer:
    """The :class:`~tabow.engine.server.RecognitionServer` ``tabow serve`` runs (sockets bound by ``run``)."""
    from tabow.engine.server import RecognitionServer

    bundle, options = serving_parts(args)
    return RecognitionServer(bundle, frames_endpoint=args.frames, results_endpoint=args.results, idle_s=args.idle,
                             curve_keys=args.curve_keys, freeze_gc=True, limits=ServerLimits(
                                 max_streams=args.max_streams, max_window_bytes=round(args.max_window_mib * 2**20)),
                             **options)


# How long a reload's reader waits to say what the server made of the model it read.
RELOAD_TAKEN_S = 10.0


class ModelReloads:
    """The command line's model files (and ``--curve-keys``' allowed clients) read again and served, one read
    at a time, on a thread of its own so the server keeps recognising meanwhile.

    A request that comes while a read is on asks for one more read after it, so the files there at the last
    request are the ones served (a thread per request had let a slower earlier read win) and a burst of
    requests ends the streams once or twice, not once each.  A file that no longer reads is reported and the
    running model stays.
    """

    def __init__(self, server: RecognitionServer, args: argparse.Namespace) -> None:
        self._server, self._args = server, args
        # A SimpleQueue's put is safe in a signal handler that interrupts another put (an Event's set is not:
        # a second hangup inside the first one's set would wait on the lock the first holds).
        self._requests: queue.SimpleQueue[None] = queue.SimpleQueue()
        threading.Thread(target=self._run, name="tabow-reloads", daemon=True).start()

    def request(self, *_: Any) -> None:
        """Ask for a read (a signal handler: it only queues the request)."""
        self._requests.put(None)

    def _run(self) -> None:
        while True:
            self._requests.get()
            while not self._requests.empty():  # every request before this read is answered by it
                self._requests.get()
            try:
                self._reload()
            except Exception:  # noqa: BLE001 - a failed reload must not end the reloads that follow it
                log.exception("reloading %s failed; the running model stays", self._args.model)

    def _reload(self) -> None:
        self._reload_keys()
        model = self._args.model
        try:
            bundle, options = serving_parts(self._args)
        except Exception as exc:  # noqa: BLE001 - whatever a rewritten file breaks, the running model stays
            reason = str(exc) if isinstance(exc, (FormatError, ValueError, OSError)) else f"{type(exc).__name__}: {exc}"
            print(f"tabow serve: {model} not reloaded, the running model stays: {reason}", file=sys.stderr)
            self._server.refuse_reload(reason)
            return
        before = self._server.reload_counts()
        self._server.reload(bundle, **options)
        deadline = time.monotonic() + RELOAD_TAKEN_S
        while (after := self._server.reload_counts()) == before and time.monotonic() < deadline:
            time.sleep(0.02)
        if after[0] > before[0]:
            print(f"tabow serve: {model} read again and served ({len(bundle.classes)} classes, layout "
                  f"{bundle.input_layout}; engine settings of the model: {bundle.serving.describe()}; of the command "
                  f"line: {serving_from_args(self._args).describe()}); every stream started afresh", file=sys.stderr)
        elif after[1] > before[1]:
            print(f"tabow serve: {model} read again, but the server refused it (its log says why); the running "
                  "model stays", file=sys.stderr)
        else:
            print(f"tabow serve: {model} read again, but the server has not taken it in {RELOAD_TAKEN_S:g} s",
                  file=sys.stderr)


    def _reload_keys(self) -> None:
        """The allowed client keys read again (with ``--curve-keys``), said on stderr as the model's reload is."""
        if not self._args.curve_keys:
            return
        clients = Path(self._args.curve_keys) / "clients"
        try:
            change = self._server.reload_keys()
        except FormatError as exc:
            print(f"tabow serve: client keys not read again, the clients allowed so far stay: {exc}",
                  file=sys.stderr)
            return
        if change is not None:
            cut = "; every connected client was cut off to handshake again, so the removed are out" if change.cuts \
                else ""
            print(f"tabow serve: {clients} read again: {change.describe()}{cut}", file=sys.stderr)


def reload_on_hangup(server: RecognitionServer, args: argparse.Namespace) -> None:
    """Make SIGHUP read the command line's model files again and serve them (:class:`ModelReloads`).  Only the
    main thread may set handlers (and not every platform has SIGHUP): elsewhere this does nothing."""
    if hasattr(signal, "SIGHUP") and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGHUP, ModelReloads(server, args).request)


def cmd_serve(args: argparse.Namespace) -> int:
    from tabow.tools.hangups import hold

    hangups = hold()  # held since the console script started, if it did
    try:
        server = make_server(args)
    except BaseException as exc:
        hangups.release()
        if not isinstance(exc, ValueError):
            raise
        # A bad model file, or an option it cannot take (--end-actions of a class it lacks).
        print(f"tabow serve: {exc}", file=sys.stderr)
        return 2
    threading.Thread(target=_say_serving, args=(server, args), daemon=True).start()
    # The reload handler replaces the hold's, so no hangup meets the default action between the two.
    reload_on_hangup(server, args)
    previous = hangups.handover()
    if hangups.came:  # a model retrained while the server started: read it now
        os.kill(os.getpid(), signal.SIGHUP)
    try:
        server.run()
    finally:
        if previous is not None:
            signal.signal(signal.SIGHUP, previous)
    print(f"stopped: {server.health()}", file=sys.stderr)
    return 0


def _curve_note(args: argparse.Namespace) -> str:
    """What the serving line says of CURVE: on, and how many clients it admits, or nothing."""
    if not args.curve_keys:
        return ""
    allowed = sum(1 for p in (Path(args.curve_keys) / "clients").iterdir() if p.suffix == ".key")
    return f", CURVE on ({allowed} allowed client{'s' if allowed != 1 else ''} in {Path(args.curve_keys) / 'clients'})"


def replay_source(source: str, speed: float, loop: bool, stream: str | None, up: str | None = None):
    """A frame source for ``tabow replay``: a clip file, a recording, a dataset file, or 'generated' (``up``: a
    C3D file's up axis when it does not say)."""
    from tabow.streamer.clip import load_clip
    from tabow.streamer.npz import KIND_NAMES, npz_kind
    from tabow.streamer.recording import RecordingSource
    from tabow.streamer.sources import GeneratedSource

    named, stream = stream is not None, stream or "replay"
    if not source:  # Path("") is the current folder, which it would replay
        raise SystemExit("tabow replay: the source is empty; give a file, a folder of clips or 'generated'")
    if up is not None and Path(source).suffix.lower() != ".c3d":
        log.warning("--up is a .c3d file's up axis; %s says its own: ignored", source)
    if source == "generated":
        return GeneratedSource(stream=stream, speed=speed, loop=loop)
    path = Path(source)
    if not path.exists():
        raise SystemExit(f"tabow replay: {path} does not exist")
    if path.is_dir():
        return folder_playlist(path, stream, speed, loop)
    if path.suffix.lower() == ".npz":
        kind = npz_kind(path)
        if kind == "model":
            raise SystemExit(f"tabow replay: {path} is a model bundle, not a clip or recording (tabow serve --model "
                             "takes it)")
        if kind == "other":
            raise SystemExit(f"tabow replay: {path} is {KIND_NAMES[kind]}")
        if kind == "clip":
            return _clip_source(load_clip(path), stream, speed, loop)
        recording = RecordingSource(path, speed, loop)
        if named:
            names = sorted({s.stream for s in recording.recording.streams})
            raise SystemExit(f"tabow replay: {path} is a recording, whose streams keep their names "
                             f"({', '.join(names)}); --stream names the stream of a clip or dataset file")
        if not len(recording.recording.order):
            raise SystemExit(f"tabow replay: {path} is a recording of no message (nothing was published while it "
                             "recorded)")
        return recording
    return _clip_source(read_dataset_file(path, up), stream, speed, loop)


def _clip_source(clip, stream: str, speed: float, loop: bool):
    """``ClipSource`` of one clip, or the command's exit naming what it cannot play (a clip of no frames)."""
    from tabow.streamer.sources import ClipSource, check_streamable

    try:
        check_streamable(clip)
        return ClipSource(clip, stream, speed, loop)
    except ValueError as exc:
        raise SystemExit(f"tabow replay: {exc}") from None


def folder_playlist(folder: Path, stream: str, speed: float, loop: bool):
    """The project's clips and recordings under ``folder``, in path order, played one after another as one
    stream, each at its own frame rate."""
    from tabow.streamer.datasets import load_clip_folder
    from tabow.streamer.sources import PlaylistSource, check_streamable

    clips = load_clip_folder(folder)
    if not clips:
        raise SystemExit(f"tabow replay: {folder} holds no .npz clip or recording (tabow convert writes them)")
    try:
        for clip in clips:
            check_streamable(clip)
        return PlaylistSource(clips, stream, speed, loop)
    except ValueError as exc:
        raise SystemExit(f"tabow replay: {folder}: {exc}") from None


def read_dataset_file(path: Path, up: str | None = None):
    """One file of a public dataset, recognised by its name (``up``: a C3D file's up axis, None: its own)."""
    from tabow.streamer import cmu_mocap6, datasets, msr_action3d
    from tabow.streamer.acclaim import read_asf_amc
    from tabow.streamer.marker_skeleton import read_c3d_clip

    name = path.name
    if name.endswith("_skeleton3D.txt"):
        return msr_action3d.read_msr_action3d(path)
    if name.endswith((".csv", ".csv.xz", ".tagstream")):
        return msrc12_recording(path)
    if name.lower().endswith(".c3d"):
        return read_c3d_clip(path, up)
    cmu_take = cmu_mocap6.cmu_take_files(path)
    if cmu_take is not None:
        return cmu_mocap6.read_cmu_take(path, *cmu_take)
    if name.endswith(".amc"):
        parsed = datasets.parse_hdm05_name(path)
        asf = path.with_name(f"HDM_{parsed.actor}.asf")
        return read_asf_amc(asf, path, label=parsed.label, subject=parsed.actor, fps=parsed.fps)
    if name.lower().endswith(".asf"):
        raise SystemExit(f"tabow replay: {path} is an Acclaim skeleton, which holds no motion; replay one of its "
                         ".amc takes")
    raise SystemExit(f"tabow replay: cannot tell the format of {path}")


def msrc12_recording(path: Path):
    """An MSRC-12 recording, given its csv or its tagstream (whose csv beside it is streamed), labelled with the
    gesture and person its name gives; a csv not named as MSRC-12 names them has no label or subject."""
    from tabow.streamer import datasets, msrc12
    from tabow.streamer.errors import FormatError

    try:
        parsed = datasets.parse_msrc12_name(path)
    except FormatError:
        if path.suffix == ".tagstream":
            raise
        return msrc12.read_msrc12_csv(path)[0]
    csv = path
    if path.suffix == ".tagstream":
        beside = [path.with_name(parsed.stem + suffix) for suffix in (".csv", ".csv.xz")]
        csv = next((c for c in beside if c.exists()), None)
        if csv is None:
            raise SystemExit(f"tabow replay: {path} is an MSRC-12 tagstream but neither "
                             f"{beside[0].name} nor {beside[1].name} is beside it")
    label = msrc12.GESTURE_NAMES.get(parsed.gesture, f"G{parsed.gesture}")
    return msrc12.read_msrc12_csv(csv, label=label, subject=f"p{parsed.person:02d}")[0]


def cmd_replay(args: argparse.Namespace) -> int:
    from tabow.engine.server import on_stop_signals
    from tabow.streamer.publishers import FramePublisher

    source = replay_source(args.source, args.speed, args.loop, args.stream, args.up)
    stop = StopRequest()
    with FramePublisher(args.to, secure=client_keys(args)) as publisher, ExitStack() as stack:
        stack.callback(on_stop_signals(stop.by_signal, hangup=True))
        if args.wait_subscribers and not publisher.wait_for_subscribers(1, args.wait_subscribers, stop):
            if stop.is_set():
                print("tabow replay: stopped before a subscriber came; nothing sent", file=sys.stderr)
                return stop.status()
            # CURVE refusals are silent to a sender: say it, for they look like no server at all.
            check = (keys_hint(args, "source", True) if publisher.key_refused else
                     f"is `tabow serve --frames {args.to}` running (its frames endpoint, not its results)? And "
                     f"{keys_hint(args, 'source')}")
            print(f"tabow replay: no subscriber on {args.to} after {args.wait_subscribers:g} s: "
                  f"{no_server_hint(args.to, check)}", file=sys.stderr)
            return 1
        start = time.perf_counter()
        sent = publisher.replay(source, stop=stop)
        elapsed = time.perf_counter() - start
    stopped = " (stopped; its streams ended)" if stop.is_set() else ""
    print(f"sent {sent} messages in {elapsed:.2f} s ({sent / max(elapsed, 1e-9):,.0f}/s){stopped}", file=sys.stderr)
    return stop.status()


def json_line(topic: str, msg: dict) -> str:
    """One result or health message as a line of JSON, its topic under ``"topic"``, for programs and pipes."""
    return json.dumps({"topic": topic, **msg}, separators=(",", ":"), default=repr)


# tabow listen's words for a result's ``ended``.
STREAM_ENDS = {"eos": "stream ended", "idle": "stream idle", "gap": "frames missing", "restart": "source restarted",
               "reload": "model reloaded", "stop": "server stopping"}


def format_result(msg: dict) -> str:
    """One line per result or health message, for people."""
    if "stream" not in msg:
        counters = msg.get("counters", {k: v for k, v in msg.items() if k != "v"})
        return "health " + " ".join(f"{k}={v}" for k, v in counters.items())
    label = msg.get("label") or (f"- ({msg['why']})" if msg.get("why") else "-")
    # Why no action follows an end, or how the stream ended (servers before them send neither).
    reason = STREAM_ENDS.get(msg.get("ended"), msg.get("why"))
    event = f" [{msg['event']}{': ' + reason if reason else ''}]" if msg.get("event") else ""
    neighbors = ", ".join(f"{n['clip']} ({n['label']}, {n['chi2']:.3f})" for n in msg.get("neighbors", [])[:3])
    return (f"{msg['stream']} seq {msg['seq']} t={msg['t']:.2f}s {label:>16} conf {msg['confidence']:.2f}"
            f"{event} latency {msg.get('latency_ms', 0):.1f} ms | {neighbors}")


SILENCE_HINT_S = 5.0


def _say_serving(server: "RecognitionServer", args: argparse.Namespace) -> None:
    """Say what is served where once both sockets are bound (a port already taken is then reported alone), and
    the ports a wildcard endpoint bound, which sources and listeners need."""
    if not server.wait_bound(30.0):
        return
    bundle = server.engine.bundle
    members = f" with members {', '.join(args.member)}" if args.member else ""
    print(f"serving {args.model}{members} ({len(bundle.classes)} classes, layout {bundle.input_layout}): "
          f"frames on {args.frames}, results on {args.results}{_curve_note(args)}; Ctrl-C stops, SIGHUP reloads "
          f"the model{' and the client keys' if args.curve_keys else ''}", file=sys.stderr)
    print(f"engine settings of the model: {bundle.serving.describe()}; of the command line: "
          f"{serving_from_args(args).describe()}; the engine's defaults elsewhere", file=sys.stderr)
    if any(e.startswith("tcp://") and e.endswith((":*", ":0")) for e in (args.frames, args.results)):
        print(f"bound: frames on {server.frames_address}, results on {server.results_address}", file=sys.stderr)


def cmd_listen(args: argparse.Namespace) -> int:
    from tabow.engine.server import on_stop_signals
    from tabow.streamer.subscriber import ResultSubscriber

    heard = False

    def skipped(topic: str, error: Exception) -> None:
        # A message of another program or version on this port is reported, not printed in part or crashed on.
        nonlocal heard
        heard = True
        print(f"tabow listen: skipped a message on {topic!r} that is not wire protocol v1 ({error})", file=sys.stderr)

    secure = client_keys(args)
    stop = StopRequest()
    with ResultSubscriber(args.endpoint, args.topics, secure=secure, on_skip=skipped) as results, \
            ExitStack() as stack:
        # SIGTERM and a hangup stop it as Ctrl-C does, each a listener's normal end (exit status 0).
        stack.callback(on_stop_signals(stop.by_signal, hangup=True))
        print(f"listening to {args.endpoint} for {', '.join(args.topics)} (Ctrl-C stops)", file=sys.stderr)
        received, deadline = 0, time.monotonic() + args.timeout if args.timeout else None
        # A server sends health every second: silence that long means no server there (or keys it refuses).
        hint_at = time.monotonic() + SILENCE_HINT_S if any("health".startswith(t) for t in args.topics) else None

        def check() -> str:
            if results.key_refused:
                return keys_hint(args, "listener", True)
            return f"is `tabow serve --results {args.endpoint}` running? And {keys_hint(args, 'listener')}"

        try:
            while args.count is None or received < args.count:
                if stop.is_set():
                    return 0
                if deadline is not None and time.monotonic() > deadline:
                    break
                delivery = results.receive(timeout_ms=200)
                if delivery is None:
                    if not heard and hint_at is not None and time.monotonic() > hint_at:
                        print(f"tabow listen: nothing from {args.endpoint} in {SILENCE_HINT_S:g} s; "
                              f"{no_server_hint(args.endpoint, check())} (still listening)", file=sys.stderr)
                        hint_at = None
                    continue
                heard = True
                payload = delivery.payload
                print(json_line(delivery.topic, payload) if args.json else format_result(payload), flush=True)
                received += 1
        except KeyboardInterrupt:
            return 0
    unsaid = hint_at is not None and not heard  # the hint not said yet, and needed
    return _listen_status(args, received, heard, no_server_hint(args.endpoint, check()) if unsaid else "")


def no_server_hint(endpoint: str, check: str) -> str:
    """What to look at when no server answers on ``endpoint``: its host, when that does not resolve here, else
    ``check``."""
    from tabow.streamer.endpoints import unresolved_host

    host = unresolved_host(endpoint)
    return check if host is None else f"its host {host} does not resolve here (mistyped?)"


def _listen_status(args: argparse.Namespace, received: int, heard: bool, hint: str) -> int:
    """0 when the listener got what it was to wait for; 1, saying so, when its timeout came first: fewer
    messages than ``--count``, or nothing at all (``hint``: what to check, if not said already)."""
    if args.count is not None and received < args.count:
        print(f"tabow listen: {received} of {args.count} messages from {args.endpoint} in {args.timeout:g} s"
              + (f"; {hint}" if hint and not heard else ""), file=sys.stderr)
        return 1
    if not heard:
        print(f"tabow listen: nothing from {args.endpoint} in {args.timeout:g} s" + (f"; {hint}" if hint else ""),
              file=sys.stderr)
        return 1
    return 0


def recorder_keys(args: argparse.Namespace, context: zmq.Context,
                  stack: ExitStack) -> Callable[[zmq.Socket], None] | None:
    """What secures ``tabow record``'s socket: bound, a CURVE server as ``tabow serve --curve-keys`` is (its
    authenticator runs on ``context`` until ``stack`` closes); with ``--connect``, a client as ``--client``
    says; None without ``--curve-keys``."""
    if not args.connect and args.client is not None:
        print(f"tabow record: --client {args.client} is the key record connects with (--connect); bound, it "
              "takes the clients in DIR/clients as tabow serve does", file=sys.stderr)
        raise SystemExit(2)
    if not args.curve_keys or args.connect:
        return client_keys(args)
    from tabow.engine.curve import ServerKeys

    keys = ServerKeys.load(args.curve_keys)
    stack.callback(keys.authenticator(context).stop)
    return keys.secure


def cmd_record(args: argparse.Namespace) -> int:
    from tabow.engine.server import on_stop_signals
    from tabow.streamer.recording import record

    if args.connect and (what := binding_only(args.endpoint)) is not None:
        raise SystemExit(f"tabow record: {args.endpoint}: {what} is only for binding (any port or interface); "
                         "with --connect give the host and port the source bound")
    stop = StopRequest()
    with zmq.Context() as context, ExitStack() as stack:
        # Each stop signal, a hangup too, stops and writes; their handlers stay while the file is written, so a
        # second signal, or the hangup of the terminal closing, loses nothing.
        stack.callback(on_stop_signals(stop.by_signal, hangup=True))
        recording = record(args.endpoint, args.out, duration_s=args.duration, max_frames=args.max_frames,
                           bind=not args.connect, stop_on_eos=not args.until_stopped,
                           idle_timeout_s=float("inf") if args.until_stopped else args.idle_timeout,
                           ready=lambda e: print(f"recording frames on {e} (Ctrl-C stops and writes)",
                                                 file=sys.stderr),
                           context=context, secure=recorder_keys(args, context, stack), stop=stop,
                           before_write=lambda r: print(f"writing {_frames(r)} to {args.out}...", file=sys.stderr))
    if not recording.streams:
        why = "stopped before any frame came" if stop.is_set() else "no frame came"
        refused = f" ({keys_hint(args, 'recorder', True)})" if recording.key_refused else ""
        print(f"tabow record: {why} on {args.endpoint}{refused}; nothing written", file=sys.stderr)
        return stop.status(1)
    streams = len(recording.streams)
    print(f"wrote {args.out}: {streams} stream{'s' * (streams != 1)}, {_frames(recording)} "
          f"(stopped: {recording.stopped_by})", file=sys.stderr)
    return stop.status()


def _frames(recording: Any) -> str:
    frames = sum(s.n_frames for s in recording.streams)
    return f"{frames} frame{'s' * (frames != 1)}"


def cmd_camera(args: argparse.Namespace) -> int:
    from tabow.engine.server import on_stop_signals
    from tabow.streamer.depthai_source import DEFAULT_MODEL_IDS, DepthAISource, LayoutMismatch, NoDeviceError
    from tabow.streamer.protocol import MAX_FPS
    from tabow.streamer.publishers import FramePublisher

    if args.fps > MAX_FPS:
        print(f"tabow camera: --fps {args.fps:g} is over the protocol's {MAX_FPS:g}", file=sys.stderr)
        return 2
    if args.model_id is None and args.layout not in DEFAULT_MODEL_IDS:
        print(f"tabow camera: --layout {args.layout} needs --model-id: no default pose network gives its "
              f"keypoints (the default is for {', '.join(DEFAULT_MODEL_IDS)})", file=sys.stderr)
        return 2
    secure = client_keys(args)
    try:
        confidence = {} if args.min_confidence is None else {"min_confidence": args.min_confidence}
        source = DepthAISource(model=args.layout, camera=args.name, fps=args.fps, model_id=args.model_id,
                               device_id=args.device, **confidence).open()
    except NoDeviceError as exc:
        print(f"tabow camera: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:
        # depthai's own failures: a device in use or failing to boot, a pose model it cannot fetch or load.
        print(f"tabow camera: the camera's pose pipeline did not start (model {args.model_id or 'default'}): "
              f"{exc}", file=sys.stderr)
        return 2
    # The source waits inside depthai for detections, so a stop is an exception here, not a flag: SIGTERM and a
    # hangup raise what Ctrl-C raises.
    stop = StopRequest()

    def interrupt(signum: int) -> None:
        stop.by_signal(signum)
        raise KeyboardInterrupt

    restore = on_stop_signals(interrupt, hangup=True)
    try:
        # Live frames: none waits for a server that is not taking them, and none is kept for a later one.
        with source, FramePublisher(args.to, secure=secure, immediate=True) as publisher:
            try:
                publisher.replay(_warn_while_unheard(source, publisher, args), speed=0, wait_when_full=False)
            except KeyboardInterrupt:
                for end in source.unended():
                    publisher.publish(end)
    except LayoutMismatch as exc:
        print(f"tabow camera: the pose network's keypoints are not {args.layout}'s: {exc}", file=sys.stderr)
        return 2
    finally:
        restore()
    if source.counters["timeouts"] or source.counters["lost"]:
        why = (f"no detections came from the camera for {source.timeout_s:g} s (stalled or unplugged?)"
               if source.counters["timeouts"] else "the camera was lost (unplugged?)")
        print(f"tabow camera: {why}; stopped after {source.counters['frames']} frames", file=sys.stderr)
        return 1
    return stop.status()


UNHEARD_S = 5.0


def _warn_while_unheard(source: Iterable, publisher: Any, args: argparse.Namespace) -> Iterator:
    """``source``'s messages, saying once when no server has subscribed on ``args.to`` for ``UNHEARD_S`` (the
    camera drops frames no one takes, so a wrong --to, or keys the server refuses, would otherwise send into
    silence)."""
    start, checked = time.monotonic(), False
    for message in source:
        if not checked and time.monotonic() - start > UNHEARD_S:
            checked = True
            if not publisher.has_subscribers():
                check = (keys_hint(args, "camera", True) if publisher.key_refused else
                         f"is `tabow serve --frames {args.to}` running? And {keys_hint(args, 'camera')}")
                print(f"tabow camera: no server has subscribed on {args.to} after {UNHEARD_S:g} s, so its frames "
                      f"are dropped: {no_server_hint(args.to, check)}", file=sys.stderr)
        yield message


def add_client_key_arguments(p: Any) -> None:
    """``--curve-keys DIR`` and ``--client NAME``: connect to a ``tabow serve --curve-keys`` server."""
    p.add_argument("--curve-keys", metavar="DIR",
                   help="connect with ZeroMQ CURVE to a `tabow serve --curve-keys` server: DIR holds server.key "
                        "and clients/NAME.key_secret (from `tabow keys`)")
    p.add_argument("--client", metavar="NAME",
                   help="with --curve-keys, whose key in DIR/clients to connect with (default: client)")


def add_serving_arguments(p: Any, whose: str) -> None:
    """The engine options of :func:`serving_from_args` (serve's, and train's to write into the bundle), each
    defaulting to ``whose`` serving setting, else the engine's default."""
    p.add_argument("--null-threshold", type=null_threshold, metavar="T",
                   help=f"decisions less confident than T say no action (0: never; default: {whose}, else the "
                        "model's calibrated threshold)")
    p.add_argument("--neighbor-veto", action=argparse.BooleanOptionalAction,
                   help="say no action when a decision's nearest library clip (among its two best classes) is of "
                        "the other class (chosen on MSRC-12's development persons in 4 of 5 folds; default: "
                        f"{whose}, else off)")
    p.add_argument("--concentration-power", type=concentration_power, metavar="P",
                   help="a decision's confidence is its class scores' margin times the code concentration to the "
                        f"power P (default: {whose}, else 1, the score the model's null threshold is calibrated "
                        "on; 0: the margin alone, with a --null-threshold of its own)")
    p.add_argument("--window-length-power", type=window_length_power, metavar="A",
                   help="a decision goes by the window of highest confidence times its length to the power A, so "
                        "a longer window that holds a whole motion is preferred to a short one seeing part of it "
                        f"(default: {whose}, else 0, confidence alone; HDM05's models carry 2)")
    p.add_argument("--code-iter", type=code_iter, metavar="N",
                   help=f"FISTA steps coding each decision's window (default: {whose}, else the engine's, chosen "
                        "on HDM05 training actors; MSRC-12's folds chose 30)")
    p.add_argument("--decision-rate", type=decision_rate, metavar="HZ",
                   help=f"decisions per second of each stream (default: {whose}, else 10; at most one per "
                        "frame): more follow a change of action sooner, each costing a window coding; --enter "
                        "and --exit count decisions, so scale them too to keep the smoothing's time")
    p.add_argument("--enter", type=positive_int, metavar="N",
                   help=f"consecutive decisions naming a label before it is adopted (default: {whose}, else 2)")
    p.add_argument("--exit", type=positive_int, metavar="N",
                   help="consecutive decisions disagreeing with the held label before it is dropped (default: "
                        f"{whose}, else 3)")
    p.add_argument("--end-actions", nargs="*", metavar="CLASS",
                   help="classes whose action event comes with the end of their segment instead of at their "
                        f"confidence peaks (none given: no class; default: {whose}, else none)")


def add_parsers(sub) -> None:
    p = sub.add_parser("serve", help="run the recognition server")
    p.add_argument("--model", required=True, help="model bundle (.npz) from tabow train")
    p.add_argument("--frames", default="tcp://127.0.0.1:5555", type=endpoint, help="bind a SUB here for frames")
    p.add_argument("--results", default="tcp://127.0.0.1:5556", type=endpoint,
                   help="bind a PUB here for results and health")
    p.add_argument("--idle", type=positive_number, default=10.0, help="expire streams silent this many seconds")
    p.add_argument("--top-k", type=positive_int, default=5, help="neighbours per result")
    add_serving_arguments(p, "the model's")
    p.add_argument("--still-threshold", type=still_threshold, metavar="M",
                   help="a body whose joints spread less than M metres over the shortest window is no action, "
                        "instead of the model's calibrated stillness threshold (0: never)")
    p.add_argument("--member", action="append", metavar="MODEL",
                   help="a further bundle of the same classes and layout (e.g. another frame-feature variant): "
                        "decisions average the models' class scores; repeat for more")
    p.add_argument("--context", nargs=2, type=non_negative_number, action=ContextPair,
                   metavar=("HALF_LIFE_S", "WEIGHT"),
                   help="lean each stream's decisions towards what it has lately been doing: mix this share of "
                        "its past class scores, decayed with this half-life, into each decision's")
    p.add_argument("--min-joint-confidence", type=joint_confidence, default=0.0, metavar="C",
                   help="a joint whose frame gives it a confidence (the protocol's conf) below C is lost, as a "
                        "NaN joint is: filled from the frames before while few are lost (default 0: the "
                        "coordinates alone; tabow camera sends those below its --min-confidence as NaN itself)")
    p.add_argument("--max-streams", type=positive_int, default=ServerLimits.max_streams, metavar="N",
                   help="refuse (and count) frames of new streams while N are live (default %(default)s); "
                        "each refused stream is named in the log once")
    p.add_argument("--max-window-mib", type=window_mib, default=ServerLimits.max_window_bytes / 2**20,
                   metavar="MIB", help="refuse (and count) frames of a stream whose windows would take more memory "
                                       "than this (they grow with the codebook and the frame rate it claims; "
                                       "default %(default)g)")
    p.add_argument("--curve-keys", metavar="DIR",
                   help="authenticate and encrypt both sockets with ZeroMQ CURVE (keys from `tabow keys DIR`); "
                        "SIGHUP reads DIR/clients again: an added key is let in, and when one was removed every "
                        "connected client is cut off to handshake again, so the revoked one is out at once")
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser("replay", help="publish a clip, recording, dataset file or generated motion as a live stream")
    p.add_argument("source", help="a .npz clip or recording, a folder of them (played back to back as one "
                                  "stream), a dataset file (.amc, .c3d, _skeleton3D.txt, an MSRC-12 .csv[.xz] or "
                                  "its .tagstream), or 'generated'")
    p.add_argument("--to", default="tcp://127.0.0.1:5555", type=connect_endpoint, help="the server's frames endpoint")
    p.add_argument("--speed", type=replay_speed, default=1.0,
                   help="1 real time, N times faster, 0 as fast as possible (a server that recognises slower "
                        "drops the oldest frames of the streams with the most queued, this replay's, counted in "
                        "health's overflow: --speed N keeps them)")
    p.add_argument("--loop", action="store_true", help="start again from the first frame at the end, until stopped")
    p.add_argument("--stream", type=stream_name,
                   help="stream name (default replay; a recording's streams keep their own)")
    p.add_argument("--up", choices=C3D_UP_AXES, type=str.upper,
                   help="a .c3d file's up axis (default: its POINT:Y_SCREEN, else +Z; a negative axis with '=': "
                        "--up=-Y)")
    p.add_argument("--wait-subscribers", type=non_negative_number, default=5.0, metavar="S",
                   help="wait up to S seconds for the server to subscribe (0: don't wait)")
    add_client_key_arguments(p)
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("listen", help="print results and health as they come")
    p.add_argument("endpoint", nargs="?", default="tcp://127.0.0.1:5556", type=connect_endpoint,
                   help="the server's results endpoint (default tcp://127.0.0.1:5556)")
    p.add_argument("--topics", nargs="+", default=["result.", "health"], metavar="PREFIX",
                   help="topic prefixes to subscribe to (default result. and health); a prefix matches every "
                        "stream it begins: result.cam1 takes cam10 too, 'result.cam1 ' (a trailing space) cam1 alone")
    p.add_argument("--count", type=positive_int, help="stop after this many messages")
    p.add_argument("--timeout", type=positive_number,
                   help="stop after this many seconds; the exit status is 1 if nothing, or fewer than --count, came")
    p.add_argument("--json", action="store_true", help="one JSON object per message, its topic under \"topic\"")
    add_client_key_arguments(p)
    p.set_defaults(func=cmd_listen)

    p = sub.add_parser("record", help="subscribe to frames and write a recording")
    p.add_argument("endpoint", type=endpoint, help="where sources publish frames (bound unless --connect)")
    p.add_argument("out", type=recording_path, help="recording file (.npz), checked writable before recording")
    p.add_argument("--connect", action="store_true", help="connect instead of bind")
    p.add_argument("--duration", type=positive_number, metavar="S", help="stop after S seconds")
    p.add_argument("--max-frames", type=positive_int, metavar="N", help="stop after N frames")
    p.add_argument("--idle-timeout", type=positive_number, default=5.0, metavar="S",
                   help="stop when no frame has come for S seconds after the first (default 5)")
    p.add_argument("--until-stopped", action="store_true",
                   help="record until Ctrl-C, --duration or --max-frames, not stopping when the streams end or "
                        "fall silent: a camera's stream ends when its person leaves the view")
    p.add_argument("--curve-keys", metavar="DIR",
                   help="take frames only from CURVE clients, as `tabow serve --curve-keys DIR` does (with "
                        "--connect: connect as the client --client names)")
    p.add_argument("--client", metavar="NAME",
                   help="with --connect and --curve-keys, whose key in DIR/clients to connect with (default: "
                        "client)")
    p.set_defaults(func=cmd_record)

    p = sub.add_parser("camera", help="publish body-pose skeletons from a DepthAI (OAK) camera")
    p.add_argument("--to", default="tcp://127.0.0.1:5555", type=connect_endpoint, help="the server's frames endpoint")
    p.add_argument("--layout", choices=["coco-17", "blazepose-33"], default="coco-17",
                   help="the pose network's keypoints (default coco-17)")
    p.add_argument("--model-id", help="pose model (HubAI id or NN archive); needed with --layout blazepose-33")
    p.add_argument("--name", default="oak", type=stream_name,
                   help="camera name: streams are <name>/<person>, one per person followed")
    p.add_argument("--fps", type=positive_number, default=30.0,
                   help="camera frame rate (default 30; frames state the rate the pose network delivers once it "
                        "is measured)")
    p.add_argument("--min-confidence", type=joint_confidence, metavar="C",
                   help="send a keypoint the network is less sure of than C as lost (NaN; default: the source's, "
                        "0.3)")
    p.add_argument("--device", metavar="ID",
                   help="the device to open, by its id or name (an IP address); default the first found. With "
                        "several cameras, give each its own --name too: two of one name fight over its streams")
    add_client_key_arguments(p)
    p.set_defaults(func=cmd_camera)
