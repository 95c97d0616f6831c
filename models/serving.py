"""How a model bundle is meant to be served: the engine options its protocol measured it with.

A model is only as good as its evaluation when it is served the way it was
measured: CMU mocap6's takes at 30 decisions a second, entering a label at
once and bridging 12 decisions of "no action"; MSRC-12's gestures with 30
FISTA steps, the neighbour veto, and a confidence without the code
concentration (so with a null threshold of its own).  The bundle carries
those options in its metadata; ``tabow serve`` and ``tabow eval --model``
take them unless the command line says otherwise, and the engine's defaults
fill the rest.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

__all__ = ["MAX_CODE_ITER", "MAX_NULL_THRESHOLD", "ServingSettings"]

# The most FISTA steps a decision's window may be coded with (serving's code_iter, a bundle's code_max_iter):
# twenty times the exact solve's 500, where the protocols serve 8 to 500.  Each step is a product with the
# dictionary, and the momentum table holds one number per step: 10^12 steps had every frame fail to allocate.
MAX_CODE_ITER = 10_000
# A decision's confidence is a margin in [0, 1] times a concentration index in [0, 1] to a power >= 0, in
# [0, 1] under every option (engine.decisions): a higher null threshold would reject every decision.
MAX_NULL_THRESHOLD = 1.0


@dataclass(frozen=True)
class ServingSettings:
    """Engine options of a bundle; a field left None takes the engine's default.

    Attributes
    ----------
    decision_rate_hz : float or None
        Decisions per second of each stream (> 0).
    enter, exit : int or None
        Consecutive decisions that adopt / drop a label (>= 1).
    code_iter : int or None
        FISTA steps coding each decision's window (1 to :data:`MAX_CODE_ITER`).
    neighbor_veto : bool or None
        Whether a decision whose nearest library clip is of its runner-up class says no action.
    concentration_power : float or None
        Power of the code concentration in a decision's confidence (>= 0; 0: the class scores' margin alone).
    null_threshold : float or None
        The null threshold to serve with in place of the bundle's calibrated one (0 to 1, the range of a
        confidence; 0: never reject).
        The calibration scores confidences at concentration power 1, so another power needs its own.
    end_actions : tuple of str or None
        Classes whose ``action`` event comes with the end of their segment instead of at their
        confidence peaks (empty: none).
    window_length_power : float or None
        The window a decision goes by is the one of highest confidence times its length to this power
        (>= 0; 0: confidence alone).
    """

    decision_rate_hz: float | None = None
    enter: int | None = None
    exit: int | None = None
    code_iter: int | None = None
    neighbor_veto: bool | None = None
    concentration_power: float | None = None
    null_threshold: float | None = None
    end_actions: tuple[str, ...] | None = None
    window_length_power: float | None = None

    def __post_init__(self) -> None:
        if isinstance(self.end_actions, list):  # as JSON gives it
            object.__setattr__(self, "end_actions", tuple(self.end_actions))
        for name, value in asdict(self).items():
            if value is not None and not _CHECKS[name][0](value):
                raise ValueError(f"serving setting {name} is {value!r}; expected {_CHECKS[name][1]}")

    def over(self, base: "ServingSettings") -> "ServingSettings":
        """These settings where they are set, ``base``'s elsewhere (the command line over the model's)."""
        return replace(base, **self.to_json())

    def to_json(self) -> dict[str, Any]:
        """The settings that are set, as the bundle's metadata stores them."""
        return {name: value for name, value in asdict(self).items() if value is not None}

    @classmethod
    def from_json(cls, value: Any) -> "ServingSettings":
        """Settings from a bundle's metadata (absent: none); raises ``ValueError`` naming a bad entry."""
        if value is None:
            return cls()
        if not isinstance(value, dict):
            raise ValueError(f"serving is {value!r}; expected an object of engine options")
        unknown = sorted(set(value) - {f.name for f in fields(cls)})
        if unknown:
            raise ValueError(f"serving has unknown settings {unknown}; this tabow knows {sorted(_CHECKS)}")
        return cls(**value)

    def engine_options(self) -> dict[str, Any]:
        """Keyword arguments of the engine for the settings that are set (the null threshold is the bundle's)."""
        options = self.to_json()
        options.pop("null_threshold", None)
        return options

    def apply(self, model: Any) -> Any:
        """``model`` (a dataclass bundle) with this null threshold in place of its own, when one is set
        (0, never reject, as the bundle says it: None)."""
        return model if self.null_threshold is None else replace(model, null_threshold=self.null_threshold or None)

    def uncalibrated_note(self, calibrated: float | None, flag: str = "--null-threshold") -> str | None:
        """Why a bundle's ``calibrated`` null threshold does not fit these settings, or None when it does (or
        when they give their own): the calibration scores confidences at concentration power 1.  ``flag`` is
        the option that gives a threshold of its own."""
        power = self.concentration_power
        if calibrated is None or self.null_threshold is not None or power is None or power == 1.0:
            return None
        side = "fewer" if power < 1.0 else "more"
        return (f"the null threshold {calibrated:.3g} was calibrated at concentration power 1; at power {power:g} "
                f"confidences are {'larger' if power < 1.0 else 'smaller'}, so it rejects {side} decisions than "
                f"calibrated (give it a threshold of its own with {flag}, as tabow eval msrc12 chooses one)")

    def describe(self) -> str:
        """The settings that are set, for a person reading the server's start-up line."""
        return ", ".join(_SHOWN[name](value) for name, value in self.to_json().items()) or "none"


def served(model: Any, settings: ServingSettings | None = None) -> tuple[Any, dict[str, Any]]:
    """``model`` as ``tabow serve`` serves it, and the engine options that serve it so.

    ``Engine(model)`` and ``RecognitionServer(model)`` take the engine's defaults for every option not given;
    ``Engine(bundle, **options)`` with these takes ``settings`` where they are set, else the model's own
    serving settings (``model.serving``), else the engine's defaults, the null threshold included.

    Parameters
    ----------
    model : ModelBundle or LiveModel
    settings : ServingSettings, optional
        Settings over the model's (a command line's flags).

    Returns
    -------
    bundle : ModelBundle or LiveModel
        ``model`` with the settings' null threshold, where they set one.
    options : dict
        Keyword arguments of ``Engine``, ``RecognitionServer`` or ``StreamRecognizer``.
    """
    merged = (settings or ServingSettings()).over(model.serving)
    return merged.apply(model), merged.engine_options()


_SHOWN = {
    "decision_rate_hz": lambda value: f"{value:g} decisions/s",
    "enter": lambda value: f"enter {value}",
    "exit": lambda value: f"exit {value}",
    "code_iter": lambda value: f"{value} FISTA steps",
    "neighbor_veto": lambda value: f"neighbour veto {'on' if value else 'off'}",
    "concentration_power": lambda value: f"concentration power {value:g}",
    "null_threshold": lambda value: f"null threshold {value:g}",
    "end_actions": lambda value: f"action events at the segments' ends of {', '.join(value) or 'no class'}",
    "window_length_power": lambda value: f"window length power {value:g}",
}


def _number(low: float, strict: bool = False, most: float = math.inf):
    def check(value: Any) -> bool:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            return False
        return (value > low if strict else value >= low) and value <= most
    return check


def _whole(most: float = math.inf):
    def check(value: Any) -> bool:
        return isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= most
    return check


_CHECKS = {
    "decision_rate_hz": (_number(0.0, strict=True), "a finite number > 0"),
    "enter": (_whole(), "a whole number >= 1"),
    "exit": (_whole(), "a whole number >= 1"),
    "code_iter": (_whole(MAX_CODE_ITER), f"a whole number from 1 to {MAX_CODE_ITER:,}"),
    "neighbor_veto": (lambda value: isinstance(value, bool), "true or false"),
    "concentration_power": (_number(0.0), "a finite number >= 0"),
    "null_threshold": (_number(0.0, most=MAX_NULL_THRESHOLD),
                       f"a number from 0 to {MAX_NULL_THRESHOLD:g}, the range of a decision's confidence"),
    "end_actions": (lambda value: isinstance(value, tuple) and all(isinstance(v, str) and v for v in value),
                    "a list of class names"),
    "window_length_power": (_number(0.0), "a finite number >= 0"),
}
