"""The five continuous CMU exercise takes annotated by Fox et al. (AoAS 2014).

Each take is a CMU-layout AMC at 120 fps with a label file holding one integer
per 12 raw frames (10 per second): label i covers frames [12 i, 12 (i + 1)).
No CMU ASF ships with the takes; any CMU-layout ASF (the HDM05 ones share the
bone names and dofs) gives approximate positions.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from .acclaim import AcclaimSkeleton, read_asf_amc
from .clip import Clip
from .errors import FormatError
from .textlines import read_lines

CMU_FPS = 120.0
FRAMES_PER_LABEL = 12
LABEL_NAMES = (
    "JumpJack", "Jog", "Squat", "KneeRaise", "ArmCircle", "Twist",
    "SideReach", "Box", "UpDown", "ToeTouchOneHand", "SideBend", "ToeTouchTwoHands",
)


def read_labels(path: str | Path) -> np.ndarray:
    """The label names of a ``truelabels`` file, one per 12 raw frames.

    Returns
    -------
    ndarray, shape (L,), str

    Raises
    ------
    FormatError
        Empty file, or a token that is not an integer 1-12 (naming its line).
    """
    names = []
    for number, raw in enumerate(read_lines(path), start=1):
        for token in raw.split():
            if not token.isdigit() or not 1 <= int(token) <= len(LABEL_NAMES):
                text = token.decode("latin-1")
                raise FormatError(f"label {text!r} is not an integer 1-{len(LABEL_NAMES)}", path, number)
            names.append(LABEL_NAMES[int(token) - 1])
    return np.asarray(names, dtype=str)


def frame_labels(labels: np.ndarray, n_frames: int) -> np.ndarray:
    """Per-frame labels (n_frames,) from per-segment labels; frames past the labels get ''."""
    per_frame = np.repeat(labels, FRAMES_PER_LABEL)[:n_frames]
    return np.concatenate([per_frame, np.full(n_frames - len(per_frame), "", dtype=per_frame.dtype)])


def read_cmu_take(
    amc_path: str | Path, labels_path: str | Path, asf_path: str | Path | AcclaimSkeleton
) -> Clip:
    """Read one take with its per-frame labels.

    Returns
    -------
    Clip
        Layout ``hdm05`` (the CMU bone set), 120 fps, subject the CMU subject
        number (``"13"`` for ``13_29.amc``), ``frame_labels`` (T,) str.
    """
    clip = read_asf_amc(asf_path, amc_path, subject=Path(amc_path).stem.split("_")[0], fps=CMU_FPS)
    return replace(clip, frame_labels=frame_labels(read_labels(labels_path), clip.n_frames))


def cmu_take_files(amc_path: str | Path) -> tuple[Path, Path] | None:
    """(labels, skeleton) of a CMU mocap6 take named ``<subject>_<take>.amc`` in the dataset's layout
    (``amc/``, ``truelabels/<subject>_<take>.txt``); None for a file not so named.

    Raises
    ------
    FileNotFoundError
        The take is so named but its label file or the skeleton is missing.
    """
    amc_path = Path(amc_path)
    subject, _, take = amc_path.stem.partition("_")
    if amc_path.suffix != ".amc" or not (subject.isdigit() and take.isdigit()):
        return None
    root = amc_path.parent.parent if amc_path.parent.name == "amc" else amc_path.parent
    labels = root / "truelabels" / f"{amc_path.stem}.txt"
    if not labels.is_file():
        raise FileNotFoundError(f"{amc_path}: no label file {labels}")
    return labels, find_cmu_asf(root)


def find_cmu_asf(root: str | Path) -> Path:
    """The skeleton to use for the takes under ``root``.

    The first ``*.asf`` in ``root`` or ``root/amc``, else ``HDM_bd.asf`` in a
    sibling ``hdm05`` folder.

    Raises
    ------
    FileNotFoundError
        Neither exists; the message says to pass an ASF.
    """
    root = Path(root)
    for folder in (root, root / "amc"):
        found = sorted(folder.glob("*.asf"))
        if found:
            return found[0]
    fallback = root.parent / "hdm05" / "HDM_bd.asf"
    if fallback.is_file():
        return fallback
    raise FileNotFoundError(
        f"no ASF skeleton for the CMU takes in {root}, {root / 'amc'} or {fallback}: no ASF comes with the takes, "
        f"and any of the CMU layout reads them; put one, such as HDM05's HDM_bd.asf, in {root}"
    )
