"""MSR-Action3D skeleton files (``aXX_sYY_eZZ_skeleton3D.txt``).

Each frame is 20 lines ``x y z c`` (c: confidence) in the dataset's own joint
order (layout ``msr-action3d``). Checked against the data: the coordinates are
Kinect real-world metres with y up (head about 1.7 m above the feet of a
standing subject, bone lengths constant to a few millimetres), so they are
kept as they are. Frames whose joints are all zero were not tracked.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from .clip import Clip
from .errors import FormatError
from .layouts import MSR_ACTION3D
from .textlines import numeric_table

log = logging.getLogger(__name__)

MSR_FPS = 15.0
N_JOINTS = MSR_ACTION3D.n_joints


def read_msr_action3d(path: str | Path, *, label: str = "", subject: str = "") -> Clip:
    """Read one MSR-Action3D skeleton file.

    Returns
    -------
    Clip
        positions (T, 20, 3) metres, layout ``msr-action3d``, 15 fps, ``valid``
        False on all-zero frames. A clip with no tracked frame at all is logged
        as a warning and returned with ``valid`` all False.

    Raises
    ------
    FormatError
        Empty file, a line without exactly 4 numbers, or a line count that is
        not a whole number of 20-line frames.
    """
    values, line_numbers = numeric_table(path, 4)
    if len(values) % N_JOINTS:
        raise FormatError(
            f"{len(values)} joint lines is not a multiple of {N_JOINTS} (truncated frame)",
            path,
            int(line_numbers[-1]),
        )
    positions = values[:, :3].reshape(-1, N_JOINTS, 3)
    valid = np.any(positions != 0, axis=(1, 2))
    if not valid.any():
        log.warning("%s: all %d frames are zero (no tracked skeleton)", path, len(valid))
    return Clip(
        positions=positions,
        fps=MSR_FPS,
        layout=MSR_ACTION3D.name,
        label=label,
        subject=subject,
        source=str(path),
        valid=valid,
    )
