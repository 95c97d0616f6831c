"""The command line's argument types: each refuses, as a usage error, a value its command could not use.

Numbers are refused when they are not finite or out of range; output paths when their folder is missing or
cannot be written, so that a long run does not end unable to write what it made.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from fractions import Fraction

from tabow.models.serving import MAX_CODE_ITER, MAX_NULL_THRESHOLD
from tabow.streamer.msrc12 import GESTURE_NAMES
from tabow.streamer.outputs import check_output_file, check_output_folder
from tabow.streamer.protocol import MAX_FPS


def _number_type(what: str, positive: bool = False, most: float = math.inf) -> Callable[[str], float]:
    """An argparse type: a finite number >= 0 (``positive``: > 0), at most ``most``, given on the command line."""
    bound = ("> 0" if positive else ">= 0") + (f" and <= {most:g}" if most < math.inf else "")

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be a number, got {text!r}") from None
        if not math.isfinite(value) or value < 0 or (positive and value == 0) or value > most:
            raise argparse.ArgumentTypeError(f"{what} must be a finite number {bound}, got {text!r}")
        return value
    return parse


# A confidence lies in [0, 1]: a threshold over 1 would reject every decision.
null_threshold = _number_type("null threshold", most=MAX_NULL_THRESHOLD)
still_threshold = _number_type("stillness threshold")
concentration_power = _number_type("concentration power")
window_length_power = _number_type("window length power")
decision_rate = _number_type("decision rate (Hz)", positive=True)
speed_factor = _number_type("speed factor", positive=True)
_speed = _number_type("replay speed")
# Slower than this, a 30 fps frame waits over nine hours: a mistyped speed, not a replay anyone watches.
MIN_REPLAY_SPEED = 1e-6
joint_confidence = _number_type("joint confidence", most=1.0)
_margin = _number_type("end-action margin")
# A stream's frame rate: no more than a frame may state (the protocol's bound), or its every frame is refused.
frame_rate = _number_type("frame rate (Hz)", positive=True, most=MAX_FPS)
# Durations, rates, window lengths, weights: what the option's own name says.
positive_number = _number_type("the value", positive=True)
non_negative_number = _number_type("the value")


def replay_speed(text: str) -> float:
    """An argparse type: a replay speed, 0 (as fast as possible) or at least :data:`MIN_REPLAY_SPEED`."""
    value = _speed(text)
    if 0 < value < MIN_REPLAY_SPEED:
        raise argparse.ArgumentTypeError(f"replay speed must be 0 (as fast as possible) or at least "
                                         f"{MIN_REPLAY_SPEED:g}, got {text!r}: a 30 fps frame would wait "
                                         f"{1 / 30 / value:.3g} s")
    return value


_mib = _number_type("window memory (MiB)", positive=True)


def window_mib(text: str) -> float:
    """An argparse type: a stream's window memory in MiB, at least a byte (the limit is kept in bytes)."""
    value = _mib(text)
    if round(value * 2**20) < 1:
        raise argparse.ArgumentTypeError(f"window memory (MiB) must be at least a byte ({1 / 2**20:.3g} MiB), "
                                         f"got {text!r}")
    return value


class ContextPair(argparse.Action):
    """``--context HALF_LIFE_S WEIGHT``: a half-life > 0 and a weight in [0, 1), as the engine's class context
    takes them (:class:`~tabow.engine.context.ClassContext`), refused as a usage error naming the option."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: list[float],
                 option_string: str | None = None) -> None:
        half_life_s, weight = values
        if not half_life_s > 0:
            raise argparse.ArgumentError(self, f"the half-life must be > 0 seconds, got {half_life_s:g}")
        if not weight < 1:
            raise argparse.ArgumentError(self, f"the weight must be in [0, 1), got {weight:g}")
        setattr(namespace, self.dest, values)


def end_action_margin(text: str) -> float | None:
    """An argparse type: a finite number >= 0, or ``none`` (no gesture takes its events at its ends)."""
    return None if text == "none" else _margin(text)


def _whole_number_type(least: int, most: float = math.inf) -> Callable[[str], int]:
    """An argparse type: a whole number >= ``least`` (and <= ``most``)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < least or value > most:
            bound = f">= {least}" if most == math.inf else f"from {least} to {most:,}"
            raise argparse.ArgumentTypeError(f"expected a whole number {bound}, got {text!r}")
        return value
    return parse


positive_int = _whole_number_type(1)
# FISTA steps of a decision: a bundle's serving settings are bounded so (models.serving).
code_iter = _whole_number_type(1, MAX_CODE_ITER)
# Counts where 0 means none or off (the body-frame block's dimensions), and seeds.
whole_number = _whole_number_type(0)
# A seed: the codebooks draw with seed + k and NumPy takes seeds below 2**32, so half that range is left to k.
seed = _whole_number_type(0, 2**31 - 1)
# Folds: one would validate on nothing.
at_least_two = _whole_number_type(2)


def dnpdl_atoms(text: str) -> int:
    """An argparse type: DNP-DL atoms per class, such that two classes' fit in a dictionary
    (:data:`~tabow.models.dictionary.MAX_ATOMS`); the command checks its classes' count once it knows it."""
    from tabow.models.dictionary import MAX_ATOMS

    value = positive_int(text)
    if 2 * value > MAX_ATOMS:
        raise argparse.ArgumentTypeError(f"{text} atoms per class is over the {MAX_ATOMS // 2:,} whose two classes "
                                         f"fill the {MAX_ATOMS:,} atoms a DNP-DL dictionary may hold")
    return value


def train_fraction(text: str) -> Fraction:
    """An argparse type: a share of each class for training, in (0, 1), as ``2/3`` or ``0.5``."""
    from tabow.tools.protocols import parse_fraction

    try:
        return parse_fraction(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def msrc12_gesture(text: str) -> int:
    """An argparse type: an MSRC-12 gesture's number, 1-12."""
    value = positive_int(text)
    if value not in GESTURE_NAMES:
        raise argparse.ArgumentTypeError(f"MSRC-12 gestures are numbered 1-{max(GESTURE_NAMES)}, got {text!r}")
    return value


def output_file(suffix: str | None = None, kind: str | None = None) -> Callable[[str], str]:
    """An argparse type: a file the command writes (ending in ``suffix``, when given), its folder checked,
    and (with ``kind``) not one of the project's files of another kind (see ``check_output_file``)."""
    def parse(text: str) -> str:
        try:
            check_output_file(text, suffix, kind)
        except (ValueError, OSError) as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        return text
    return parse


def output_folder(text: str) -> str:
    """An argparse type: a folder the command writes into, creating it, checked that it can be made."""
    try:
        check_output_folder(text)
    except OSError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


recording_path = output_file(".npz", kind="recording")


def endpoint(text: str) -> str:
    """An argparse type: a ZeroMQ endpoint as :func:`~tabow.streamer.endpoints.check_endpoint` takes it."""
    from tabow.streamer.endpoints import check_endpoint

    if text.startswith("inproc://"):
        # Only threads of one process reach an inproc endpoint: a server, a replay or a listener never would.
        raise argparse.ArgumentTypeError(f"{text}: inproc:// reaches only this process's own threads; give a "
                                         "tcp:// or ipc:// endpoint")
    try:
        return check_endpoint(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def binding_only(text: str) -> str | None:
    """What of a tcp endpoint only a bind takes (port 0 or ``*``, host ``*``: "any"), None when it has none."""
    if not text.startswith("tcp://"):
        return None
    host, _, port = text[len("tcp://"):].rpartition(":")
    return "port 0" if port == "0" else "port *" if port == "*" else "host *" if host == "*" else None


def connect_endpoint(text: str) -> str:
    """An argparse type: an endpoint the command connects to (:func:`endpoint`), naming a port and host, not a
    bind's "any" (ZeroMQ connects to port 0 without a word, and no server is there)."""
    text = endpoint(text)
    if (what := binding_only(text)) is not None:
        raise argparse.ArgumentTypeError(f"{text}: {what} is only for binding (any port or interface); connect to "
                                         "the host and port the server bound")
    return text


def stream_name(text: str) -> str:
    """An argparse type: a stream's name as topics carry it (printable ASCII, no space)."""
    from tabow.streamer.protocol import ProtocolError, check_stream_name

    try:
        return check_stream_name(text)
    except ProtocolError as exc:
        raise argparse.ArgumentTypeError(exc.detail) from None
