"""Train/test splits of the clip-level evaluation protocols (DESIGN §8).

A split is a list of training indices and a list of test indices into one
list of clips, with the subset name the report groups it under.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from tabow.models.serving import ServingSettings
from tabow.streamer.clip import Clip

HDM05_TRAIN_ACTORS = ("bd", "bk", "dg")
HDM05_TEST_ACTORS = ("mm", "tr")
# How HDM05's models are served: a decision goes by the window of highest confidence times its length
# squared.  Chosen by replaying each training actor's clips into a model of the other two
# (experiments/hdm05_window_length_power.py); the test actors were not replayed to choose it.
HDM05_SERVING = ServingSettings(window_length_power=2.0)
# The frame features of the second model the HDM05 replay protocol serves beside the default one (an ensemble,
# as `tabow serve --member`): the body block and the velocity over 0.2 s.  Chosen as HDM05_SERVING was
# (experiments/hdm05_replay_member.py).
HDM05_MEMBER_FEATURES = {"body_components": 8, "velocity_span_s": 0.2}
HDM05_SUBSETS = {"A": Fraction(2, 3), "B": Fraction(1, 2), "C": Fraction(1, 3)}
# The clip protocols of each dataset, as `tabow eval --protocol` names them (HDM05 also has "replay", the
# stream protocol of tools.stream_commands).
HDM05_PROTOCOLS = ("cross-actor", "random")
MSR_PROTOCOLS = ("as-cross-subject", "cross-subject")

# Li et al. 2010 action sets (MSR-Action3D action numbers).
MSR_ACTION_SETS = {
    "AS1": (2, 3, 5, 6, 10, 13, 18, 20),
    "AS2": (1, 4, 7, 8, 9, 11, 12, 14),
    "AS3": (6, 14, 15, 16, 17, 18, 19, 20),
}


@dataclass(frozen=True)
class Split:
    """One train/test split of a list of clips."""

    subset: str
    train: tuple[int, ...]
    test: tuple[int, ...]
    seed: int | None = None


def parse_fraction(text: str) -> Fraction:
    """'2/3' or '0.5' as a Fraction in (0, 1); ValueError for anything else."""
    try:
        value = Fraction(text)
    except ZeroDivisionError:
        raise ValueError(f"train fraction {text} divides by zero") from None
    except ValueError:  # nan, 1/-3: Fraction's own message names neither the option nor the range
        raise ValueError(f"train fraction must be in (0, 1), as 2/3 or 0.5, got {text}") from None
    if not 0 < value < 1:
        raise ValueError(f"train fraction must be in (0, 1), got {text}")
    return value


def subset_name(fraction: Fraction) -> str:
    """The paper's subset letter for a training fraction, else the fraction itself."""
    for name, value in HDM05_SUBSETS.items():
        if value == fraction:
            return name
    return str(fraction)


def cross_subject(clips: list[Clip], train_subjects, subset: str = "cross-subject") -> Split:
    """Clips of ``train_subjects`` train, all others test; ValueError unless both are some and the training clips
    hold two classes or more."""
    train_subjects = set(train_subjects)
    train = tuple(i for i, c in enumerate(clips) if c.subject in train_subjects)
    test = tuple(i for i, c in enumerate(clips) if c.subject not in train_subjects)
    if not train or not test:
        have = ", ".join(sorted({c.subject for c in clips})) or "none"
        raise ValueError(f"split {subset}: {len(train)} training and {len(test)} test clips; check the subjects "
                         f"(the clips' subjects: {have})")
    classes = sorted({clips[i].label for i in train})
    if len(classes) < 2:
        raise ValueError(f"split {subset}: the {len(train)} training clips are all of class {classes[0]!r}; a "
                         "classifier needs two classes or more")
    return Split(subset, train, test)


def stratified_fraction(clips: list[Clip], fraction: Fraction, seed: int, subset: str) -> Split:
    """A random ``fraction`` of each class trains (at least one clip), the rest test."""
    rng = np.random.default_rng(seed)
    labels = np.asarray([c.label for c in clips])
    train: list[int] = []
    for label in np.unique(labels):
        members = rng.permutation(np.flatnonzero(labels == label))
        n_train = min(len(members) - 1, max(1, round(float(fraction) * len(members))))
        train.extend(int(i) for i in members[:n_train])
    train_set = set(train)
    return Split(subset, tuple(sorted(train)), tuple(i for i in range(len(clips)) if i not in train_set), seed)


def hdm05_splits(
    clips: list[Clip], protocol: str, fractions: list[Fraction] | None = None, seeds: int = 5
) -> list[Split]:
    """HDM05: ``cross-actor`` (bd, bk, dg train; mm, tr test) or ``random`` stratified fractions × seeds."""
    if protocol == "cross-actor":
        return [cross_subject(clips, HDM05_TRAIN_ACTORS, "cross-actor")]
    if protocol == "random":
        fractions = fractions or list(HDM05_SUBSETS.values())
        return [
            stratified_fraction(clips, f, seed, subset_name(f)) for f in fractions for seed in range(seeds)
        ]
    raise ValueError(f"unknown HDM05 protocol {protocol!r}: use {' or '.join(HDM05_PROTOCOLS)}")


def msr_action_number(clip: Clip) -> int:
    """The action number of an MSR-Action3D clip from its label ('a05' or '5')."""
    return int(clip.label.lstrip("a"))


def _subject_number(clip: Clip) -> int:
    """MSR-Action3D subject number from 's03' or '3'."""
    return int(clip.subject.lstrip("s"))


def msr_splits(clips: list[Clip], protocol: str) -> list[Split]:
    """MSR-Action3D: ``as-cross-subject`` (AS1/AS2/AS3) or ``cross-subject`` (all 20 actions); odd subjects train."""
    if protocol == "as-cross-subject":
        subsets = {name: set(actions) for name, actions in MSR_ACTION_SETS.items()}
    elif protocol == "cross-subject":
        subsets = {"all": set(range(1, 21))}
    else:
        raise ValueError(f"unknown MSR-Action3D protocol {protocol!r}: use {' or '.join(MSR_PROTOCOLS)}")
    splits = []
    for name, actions in subsets.items():
        members = [i for i, c in enumerate(clips) if msr_action_number(c) in actions]
        train = tuple(i for i in members if _subject_number(clips[i]) % 2 == 1)
        test = tuple(i for i in members if _subject_number(clips[i]) % 2 == 0)
        if len({clips[i].label for i in train}) < 2 or not test:
            # A folder holding part of the dataset: say which set it cannot make, before any work.
            raise ValueError(f"split {name} (actions {', '.join(f'a{a:02d}' for a in sorted(actions))}): "
                             f"{len(train)} training clips of {len({clips[i].label for i in train})} actions "
                             f"(odd subjects) and {len(test)} test clips (even subjects); it needs two actions "
                             "or more to train on and a clip to test")
        splits.append(Split(name, train, test))
    return splits
