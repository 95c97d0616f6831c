"""Acclaim ASF/AMC skeletons and motions (HDM05, CMU) with batched forward kinematics.

Conventions (column vectors throughout):

- ``:units length L`` means a file length value v is ``v / L`` inches, i.e.
  ``v / L * 0.0254`` metres; ``angle deg|rad`` sets the angle unit of both
  the ASF and, unless the AMC declares ``:DEGREES``/``:RADIANS``, the AMC.
- An Euler triple with order ``XYZ`` (a bone's ``axis``, the root's
  ``orientation``) or a dof list ``rx ry rz`` rotates about the listed fixed
  axes in the listed order, so the first listed rotation is applied first:
  ``R = R_Z @ R_Y @ R_X``.
- A bone's local transform is ``C @ M @ C^-1`` with ``C`` from its ``axis``
  and ``M`` from its AMC dof values; its world rotation is the parent's times
  that, and its end point is the parent's end point plus
  ``length * world_rotation @ direction``. The root's end point is its
  translation.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .clip import Clip
from .errors import FormatError
from .layouts import HDM05
from .textlines import parse_float, read_lines, tokens_to_floats

log = logging.getLogger(__name__)

METRES_PER_INCH = 0.0254
ROTATION_DOFS = ("rx", "ry", "rz")
TRANSLATION_DOFS = ("tx", "ty", "tz")
ROOT = "root"


@dataclass
class AcclaimBone:
    """One ASF bone.

    Attributes
    ----------
    name : str
    direction : ndarray, shape (3,)
        Unit direction of the bone in world coordinates at rest.
    length : float
        Length in metres.
    axis : ndarray, shape (3,)
        Euler angles (radians) of the bone's local frame, in ``axis_order``.
    axis_order : str
        Permutation of ``"XYZ"``.
    dof : tuple of str
        Rotational degrees of freedom in AMC value order, e.g. ``("rx", "rz")``.
    """

    name: str
    direction: np.ndarray
    length: float
    axis: np.ndarray
    axis_order: str
    dof: tuple[str, ...] = ()


@dataclass
class AcclaimSkeleton:
    """A parsed ASF file, in metres and radians.

    Attributes
    ----------
    bones : dict of str to AcclaimBone
        Bones in file order (the root is not a bone).
    parents : dict of str to str
        Parent of every bone, from ``:hierarchy``.
    root_order : tuple of str
        The root's AMC value order, lower case, e.g. ``("tx", ..., "rz")``.
    root_axis_order : str
        Euler order of the root's ``orientation`` and rotation dofs.
    root_position, root_orientation : ndarray, shape (3,)
        Rest translation (metres) and orientation (radians) of the root.
    length_scale : float
        Metres per file length unit (applies to the AMC's translations too).
    angle_scale : float
        Radians per file angle unit.
    """

    name: str
    bones: dict[str, AcclaimBone]
    parents: dict[str, str]
    root_order: tuple[str, ...]
    root_axis_order: str
    root_position: np.ndarray
    root_orientation: np.ndarray
    length_scale: float
    angle_scale: float
    source: str = ""

    def dof(self, name: str) -> tuple[str, ...]:
        """AMC value order of a bone or the root."""
        return self.root_order if name == ROOT else self.bones[name].dof

    def topological_order(self) -> list[str]:
        """Bone names with every parent before its children (root excluded)."""
        children: dict[str, list[str]] = {}
        for child, parent in self.parents.items():
            children.setdefault(parent, []).append(child)
        order, stack = [], list(reversed(children.get(ROOT, [])))
        while stack:
            name = stack.pop()
            order.append(name)
            stack.extend(reversed(children.get(name, [])))
        return order


@dataclass
class AcclaimMotion:
    """A parsed AMC file.

    Attributes
    ----------
    values : dict of str to ndarray, shape (T, n_dof)
        Per bone (and ``"root"``), the dof values in the skeleton's dof order;
        rotations in radians, translations in metres. Bones never seen in the
        file are absent; frames where a bone is absent hold zeros (identity).
    n_frames : int
    source : str
    """

    values: dict[str, np.ndarray]
    n_frames: int
    source: str = ""
    frame_numbers: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


# ---------------------------------------------------------------- rotations


def axis_rotations(axis: str, angles: np.ndarray) -> np.ndarray:
    """Rotations about one coordinate axis, ``(..., 3, 3)`` for angles ``(...)`` in radians."""
    c, s = np.cos(angles), np.sin(angles)
    one, zero = np.ones_like(c), np.zeros_like(c)
    rows = {
        "x": ((one, zero, zero), (zero, c, -s), (zero, s, c)),
        "y": ((c, zero, s), (zero, one, zero), (-s, zero, c)),
        "z": ((c, -s, zero), (s, c, zero), (zero, zero, one)),
    }[axis.lower()]
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def euler_rotations(angles: np.ndarray, order: str) -> np.ndarray:
    """Fixed-axis Euler rotations, first listed axis applied first.

    Parameters
    ----------
    angles : ndarray, shape (..., k)
        Radians, one column per letter of ``order``.
    order : str
        k axis letters, e.g. ``"XYZ"`` or ``"xz"``.

    Returns
    -------
    ndarray, shape (..., 3, 3)
        ``R_{order[k-1]} @ ... @ R_{order[0]}``.
    """
    angles = np.asarray(angles, dtype=np.float64)
    result = np.broadcast_to(np.eye(3), angles.shape[:-1] + (3, 3))
    for column, axis in enumerate(order):
        result = axis_rotations(axis, angles[..., column]) @ result
    return result


# ---------------------------------------------------------------- ASF


@dataclass
class _BoneDraft:
    line: int
    fields: dict[str, tuple[list[bytes], int]] = field(default_factory=dict)


def _words(line: bytes) -> list[bytes]:
    return line.split(b"#", 1)[0].split()


def _floats(tokens: list[bytes], line: int, count: int, path: Path, what: str) -> np.ndarray:
    if len(tokens) != count:
        raise FormatError(f"{what} needs {count} values, found {len(tokens)}", path, line)
    values = np.array([parse_float(t, path, line, what) for t in tokens])
    # float() takes "nan", "inf" and overflowing literals; in a skeleton's definition each would make every
    # joint below it NaN, so the file is refused here rather than read as a body that is silently wrong.
    if not np.isfinite(values).all():
        raise FormatError(f"{what} {' '.join(t.decode('latin-1') for t in tokens)!r} is not finite", path, line)
    return values


def _axis_order(token: bytes, path: Path, line: int) -> str:
    order = token.decode("latin-1").upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise FormatError(f"axis order {order!r} is not a permutation of XYZ", path, line)
    return order


# The sections read; a second one of these would silently mix two skeletons' definitions.
_PARSED_SECTIONS = ("units", "root", "bonedata", "hierarchy")


def _sections(lines: list[bytes], path: Path) -> dict[str, list[tuple[int, list[bytes]]]]:
    """Split an ASF into its ``:keyword`` sections: keyword -> [(line, words)]."""
    sections: dict[str, list[tuple[int, list[bytes]]]] = {}
    current: list[tuple[int, list[bytes]]] | None = None
    for number, raw in enumerate(lines, start=1):
        words = _words(raw)
        if not words:
            continue
        if words[0].startswith(b":"):
            key = words[0][1:].decode("latin-1").lower()
            if key in _PARSED_SECTIONS and key in sections:
                raise FormatError(f"a second :{key} section (the first is at line {sections[key][0][0]})",
                                  path, number)
            current = sections.setdefault(key, [])
            current.append((number, words[1:]))
        elif current is None:
            raise FormatError(f"unexpected {raw.strip().decode('latin-1')!r} before the first :section", path, number)
        else:
            current.append((number, words))
    for required in ("root", "bonedata", "hierarchy"):
        if required not in sections:
            raise FormatError(f"no :{required} section (truncated or not an ASF file)", path, len(lines))
    return sections


def _units(section: list[tuple[int, list[bytes]]], path: Path) -> tuple[float, float]:
    length_scale, angle_scale = METRES_PER_INCH, np.pi / 180.0
    for number, words in section[1:]:
        key = words[0].lower()
        if key == b"length":
            value = _floats(words[1:], number, 1, path, "length unit")[0]
            if value <= 0:
                raise FormatError(f"length unit must be positive, got {value}", path, number)
            length_scale = METRES_PER_INCH / value
        elif key == b"angle":
            unit = b" ".join(words[1:]).lower()
            if unit not in (b"deg", b"rad"):
                raise FormatError(f"angle unit must be deg or rad, got {unit.decode('latin-1')!r}", path, number)
            angle_scale = np.pi / 180.0 if unit == b"deg" else 1.0
    return length_scale, angle_scale


def _root(section: list[tuple[int, list[bytes]]], path: Path, length_scale: float, angle_scale: float):
    fields = {words[0].lower(): (words[1:], number) for number, words in section[1:] if words}
    missing = [k for k in (b"order", b"axis", b"position", b"orientation") if k not in fields]
    if missing:
        raise FormatError(f":root lacks {b', '.join(missing).decode()}", path, section[0][0])
    order_tokens, order_line = fields[b"order"]
    order = tuple(t.decode("latin-1").lower() for t in order_tokens)
    unknown = [d for d in order if d not in ROTATION_DOFS + TRANSLATION_DOFS]
    if unknown or len(set(order)) != len(order):
        raise FormatError(f"root order {' '.join(order)!r} must list distinct tx ty tz rx ry rz", path, order_line)
    axis_tokens, axis_line = fields[b"axis"]
    if len(axis_tokens) != 1:
        raise FormatError("root axis needs one order such as XYZ", path, axis_line)
    axis_order = _axis_order(axis_tokens[0], path, axis_line)
    position = _floats(*fields[b"position"], 3, path, "root position") * length_scale
    orientation = _floats(*fields[b"orientation"], 3, path, "root orientation")
    return order, axis_order, position, orientation * angle_scale


def _bone_drafts(section: list[tuple[int, list[bytes]]], path: Path) -> list[_BoneDraft]:
    drafts: list[_BoneDraft] = []
    draft: _BoneDraft | None = None
    last_key = b""
    for number, words in section[1:]:
        key = words[0].lower()
        if key == b"begin":
            if draft is not None:
                raise FormatError("begin inside an open bone (missing end)", path, number)
            draft = _BoneDraft(number)
        elif key == b"end":
            if draft is None:
                raise FormatError("end without begin", path, number)
            drafts.append(draft)
            draft = None
        elif draft is None:
            raise FormatError(f"{key.decode('latin-1')!r} outside a begin/end bone block", path, number)
        elif key.startswith(b"(") and last_key == b"limits":
            continue
        else:
            draft.fields[key.decode("latin-1")] = (words[1:], number)
            last_key = key
    if draft is not None:
        raise FormatError("bone block not closed by end (truncated file)", path, draft.line)
    return drafts


def _bone(draft: _BoneDraft, path: Path, length_scale: float, angle_scale: float) -> AcclaimBone:
    for required in ("name", "direction", "length", "axis"):
        if required not in draft.fields:
            raise FormatError(f"bone block lacks {required}", path, draft.line)
    name_tokens, name_line = draft.fields["name"]
    if len(name_tokens) != 1:
        raise FormatError("bone name must be one word", path, name_line)
    name = name_tokens[0].decode("latin-1")
    direction = _floats(*draft.fields["direction"], 3, path, "direction")
    norm = np.linalg.norm(direction)
    length = _floats(*draft.fields["length"], 1, path, "length")[0]
    if norm == 0 and length != 0:
        raise FormatError(f"bone {name} has a zero direction", path, draft.fields["direction"][1])
    axis_tokens, axis_line = draft.fields["axis"]
    if len(axis_tokens) != 4:
        raise FormatError(f"axis needs 3 angles and an order, found {len(axis_tokens)} values", path, axis_line)
    axis = _floats(axis_tokens[:3], axis_line, 3, path, "axis") * angle_scale
    dof_tokens, dof_line = draft.fields.get("dof", ([], draft.line))
    dof = tuple(t.decode("latin-1").lower() for t in dof_tokens)
    if any(d not in ROTATION_DOFS for d in dof) or len(set(dof)) != len(dof):
        raise FormatError(f"bone {name}: dof {' '.join(dof)!r} unsupported (distinct rx ry rz only)", path, dof_line)
    return AcclaimBone(
        name=name,
        direction=direction / norm if norm else direction,
        length=float(length * length_scale),
        axis=axis,
        axis_order=_axis_order(axis_tokens[3], path, axis_line),
        dof=dof,
    )


def _hierarchy(section: list[tuple[int, list[bytes]]], bones: dict[str, AcclaimBone], path: Path) -> dict[str, str]:
    parents: dict[str, str] = {}
    for number, words in section[1:]:
        if words[0].lower() in (b"begin", b"end"):
            continue
        names = [w.decode("latin-1") for w in words]
        for name in names:
            if name != ROOT and name not in bones:
                raise FormatError(f"hierarchy names bone {name!r} that :bonedata does not define", path, number)
        for child in names[1:]:
            if child in parents:
                raise FormatError(f"bone {child!r} has two parents", path, number)
            parents[child] = names[0]
    orphans = [b for b in bones if b not in parents]
    if orphans:
        raise FormatError(f"bones {orphans} are not in :hierarchy", path, section[0][0])
    return parents


def parse_asf(path: str | Path) -> AcclaimSkeleton:
    """Read an Acclaim skeleton file.

    Raises
    ------
    FormatError
        Naming the file and the 1-based line of the first problem.
    """
    path = Path(path)
    lines = read_lines(path)
    sections = _sections(lines, path)
    length_scale, angle_scale = _units(sections.get("units", [(0, [])]), path)
    order, axis_order, position, orientation = _root(sections["root"], path, length_scale, angle_scale)
    bones: dict[str, AcclaimBone] = {}
    for draft in _bone_drafts(sections["bonedata"], path):
        bone = _bone(draft, path, length_scale, angle_scale)
        if bone.name in bones or bone.name == ROOT:
            raise FormatError(f"bone {bone.name!r} defined twice", path, draft.line)
        bones[bone.name] = bone
    parents = _hierarchy(sections["hierarchy"], bones, path)
    name_words = sections.get("name", [(0, [b""])])[0][1]
    skeleton = AcclaimSkeleton(
        name=b" ".join(name_words).decode("latin-1"),
        bones=bones,
        parents=parents,
        root_order=order,
        root_axis_order=axis_order,
        root_position=position,
        root_orientation=orientation,
        length_scale=length_scale,
        angle_scale=angle_scale,
        source=str(path),
    )
    if len(skeleton.topological_order()) != len(bones):
        raise FormatError("hierarchy has a cycle or bones not reachable from root", path, sections["hierarchy"][0][0])
    return skeleton


# ---------------------------------------------------------------- AMC


def _amc_angle_scale(header: list[bytes], skeleton: AcclaimSkeleton) -> float:
    if b":RADIANS" in header:
        return 1.0
    if b":DEGREES" in header:
        return np.pi / 180.0
    return skeleton.angle_scale


def _column_layout(skeleton: AcclaimSkeleton) -> tuple[dict[bytes, tuple[int, int]], int]:
    """Flat column offset and width of every bone's dofs in one frame row."""
    offsets, width = {}, 0
    for name in (ROOT, *skeleton.bones):
        n = len(skeleton.dof(name))
        offsets[name.encode("latin-1")] = (width, n)
        width += n
    return offsets, width


def parse_amc(path: str | Path, skeleton: AcclaimSkeleton) -> AcclaimMotion:
    """Read an Acclaim motion file against its skeleton.

    Frames are a frame-number line followed by ``bone v1 v2 ...`` lines, the
    values in the ASF's dof order. Frame numbers must count up by one.

    Raises
    ------
    FormatError
        Naming the file and line: a bone the ASF lacks, a wrong value count,
        a non-number, a bone twice in a frame, a truncated last frame, no frames.
    """
    path = Path(path)
    lines = read_lines(path)
    offsets, width = _column_layout(skeleton)
    header: list[bytes] = []
    frame_numbers: list[int] = []
    starts: list[int] = []
    counts: list[int] = []
    line_of_entry: list[int] = []
    tokens: list[bytes] = []
    frame = last_line = -1
    for number, raw in enumerate(lines, start=1):
        parts = raw.split()
        if not parts:
            continue
        head, last_line = parts[0], number
        if len(parts) == 1 and head.isdigit():
            if frame_numbers and int(head) != frame_numbers[-1] + 1:
                raise FormatError(f"frame {int(head)} follows frame {frame_numbers[-1]}", path, number)
            frame_numbers.append(int(head))
            frame += 1
            continue
        if frame < 0:
            if head.startswith((b"#", b":")):
                header.append(head.upper())
                continue
            raise FormatError(f"{raw.strip().decode('latin-1')!r} before the first frame number", path, number)
        slot = offsets.get(head)
        if slot is None:
            raise FormatError(f"bone {head.decode('latin-1')!r} is not in the skeleton {skeleton.source}", path, number)
        if len(parts) - 1 != slot[1]:
            raise FormatError(
                f"bone {head.decode('latin-1')} needs {slot[1]} values, found {len(parts) - 1}", path, number
            )
        starts.append(frame * width + slot[0])
        counts.append(slot[1])
        line_of_entry.append(number)
        tokens.extend(parts[1:])
    if frame < 0:
        raise FormatError("no frames (truncated or not an AMC file)", path, len(lines))
    _check_entries(path, np.asarray(starts, dtype=np.int64), np.asarray(line_of_entry), width, frame + 1, last_line)
    return _assemble_motion(path, skeleton, header, frame_numbers, starts, counts, line_of_entry, tokens)


def _assemble_motion(
    path: Path,
    skeleton: AcclaimSkeleton,
    header: list[bytes],
    frame_numbers: list[int],
    starts: list[int],
    counts: list[int],
    entry_lines: list[int],
    tokens: list[bytes],
) -> AcclaimMotion:
    """Scatter the parsed bone lines into one (T, D) table and split it per bone."""
    offsets, width = _column_layout(skeleton)
    n_frames = len(frame_numbers)
    starts_a = np.asarray(starts, dtype=np.int64)
    counts_a = np.asarray(counts, dtype=np.int64)
    lines_a = np.asarray(entry_lines, dtype=np.int64)
    first = np.cumsum(counts_a) - counts_a
    flat_index = np.repeat(starts_a - first, counts_a) + np.arange(counts_a.sum())
    token_lines = np.repeat(lines_a, counts_a)
    parsed = tokens_to_floats(tokens, token_lines, path)
    finite = np.isfinite(parsed)
    if not finite.all():
        # A NaN or infinite angle puts the bone and every joint below it nowhere; refuse the file as corrupt.
        k = int(np.argmin(finite))
        raise FormatError(f"value {tokens[k].decode('latin-1')!r} is not finite", path, int(token_lines[k]))
    table = np.zeros(n_frames * width)
    table[flat_index] = parsed
    table = table.reshape(n_frames, width)
    seen = np.zeros(width, dtype=bool)
    seen[flat_index % width] = True
    angle_scale = _amc_angle_scale(header, skeleton)
    values = {}
    for name, (offset, n) in offsets.items():
        if n and seen[offset]:
            dof = skeleton.dof(name.decode("latin-1"))
            scale = np.array([skeleton.length_scale if d in TRANSLATION_DOFS else angle_scale for d in dof])
            values[name.decode("latin-1")] = table[:, offset:offset + n] * scale
    return AcclaimMotion(values, n_frames, str(path), np.asarray(frame_numbers, dtype=np.int64))


def _check_entries(
    path: Path, starts: np.ndarray, lines: np.ndarray, width: int, n_frames: int, last_line: int
) -> None:
    """Reject a bone twice in one frame, and a last frame shorter than the one before it."""
    order = np.argsort(starts, kind="stable")
    repeated = np.flatnonzero(np.diff(starts[order]) == 0)
    if repeated.size:
        line = int(lines[order[repeated[0] + 1]])
        raise FormatError("bone given twice in one frame", path, line)
    frames = starts // width
    per_frame = np.bincount(frames, minlength=n_frames)
    if n_frames >= 2 and per_frame[-1] < per_frame[-2]:
        raise FormatError(
            f"last frame has {per_frame[-1]} bone lines, the one before {per_frame[-2]} (truncated file)",
            path,
            last_line,
        )


# ---------------------------------------------------------------- kinematics


def _root_transform(skeleton: AcclaimSkeleton, motion: AcclaimMotion) -> tuple[np.ndarray, np.ndarray]:
    """World rotation (T, 3, 3) and translation (T, 3) of the root."""
    n = motion.n_frames
    values = motion.values.get(ROOT, np.zeros((n, len(skeleton.root_order))))
    translation = np.tile(skeleton.root_position, (n, 1))
    rotation_columns, rotation_axes = [], ""
    for column, dof in enumerate(skeleton.root_order):
        if dof in TRANSLATION_DOFS:
            translation[:, TRANSLATION_DOFS.index(dof)] = values[:, column]
        else:
            rotation_columns.append(column)
            rotation_axes += dof[1]
    c = euler_rotations(skeleton.root_orientation, skeleton.root_axis_order)
    m = euler_rotations(values[:, rotation_columns], rotation_axes)
    return c @ m @ c.T, translation


def forward_kinematics(skeleton: AcclaimSkeleton, motion: AcclaimMotion) -> np.ndarray:
    """Joint positions of every frame, batched over frames.

    Parameters
    ----------
    skeleton : AcclaimSkeleton
        Must define every bone of :data:`tabow.streamer.layouts.HDM05`.
    motion : AcclaimMotion

    Returns
    -------
    ndarray, shape (T, 31, 3), float64
        Metres, y up as in the data; joint 0 is the root position, joint k
        the end point of bone ``HDM05.joints[k]``.
    """
    missing = [b for b in HDM05.joints[1:] if b not in skeleton.bones]
    if missing:
        raise FormatError(f"skeleton lacks the bones {missing} of the hdm05 layout", skeleton.source)
    rotation, translation = _root_transform(skeleton, motion)
    world = {ROOT: rotation}
    end = {ROOT: translation}
    for name in skeleton.topological_order():
        bone, parent = skeleton.bones[name], skeleton.parents[name]
        world[name] = world[parent]
        if name in motion.values:
            c = euler_rotations(bone.axis, bone.axis_order)
            m = euler_rotations(motion.values[name], "".join(d[1] for d in bone.dof))
            world[name] = world[parent] @ (c @ m @ c.T)
        end[name] = end[parent] + np.einsum("tij,j->ti", world[name], bone.direction * bone.length)
    return np.stack([end[name] for name in HDM05.joints], axis=1)


def read_asf_amc(
    asf_path: str | Path | AcclaimSkeleton,
    amc_path: str | Path,
    *,
    label: str = "",
    subject: str = "",
    fps: float = 120.0,
) -> Clip:
    """Read an AMC motion with its ASF skeleton as a ``hdm05``-layout clip.

    ``asf_path`` may be an already parsed :class:`AcclaimSkeleton`, so that a
    loader parses each actor's skeleton once.
    """
    skeleton = asf_path if isinstance(asf_path, AcclaimSkeleton) else parse_asf(asf_path)
    motion = parse_amc(amc_path, skeleton)
    log.debug("read %s: %d frames", amc_path, motion.n_frames)
    return Clip(
        positions=forward_kinematics(skeleton, motion),
        fps=fps,
        layout=HDM05.name,
        label=label,
        subject=subject,
        source=str(amc_path),
    )
