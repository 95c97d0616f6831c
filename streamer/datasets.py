"""The public datasets' file-name conventions, and loaders returning labelled clips.

Labels and subjects follow the file names: HDM05 ``label`` is the motion
class and ``subject`` the actor (``"bd"``); MSR-Action3D ``label`` is
``"a05"`` and ``subject`` ``"s03"``; MSRC-12 ``label`` is the gesture name and
``subject`` ``"p06"``. Parsed Acclaim clips can be cached on disk (the
project's ``.npz`` clip files) in ``$TABOW_CACHE`` or ``~/.cache/tabow``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from .acclaim import AcclaimSkeleton, parse_asf, read_asf_amc
from .clip import Clip, load_clip, save_clip
from .cmu_mocap6 import find_cmu_asf, read_cmu_take
from .errors import FormatError, SettingError
from .file_writes import private_temp_folder
from .marker_skeleton import read_c3d_clip
from .msr_action3d import read_msr_action3d
from .msrc12 import MSRC12Stream, read_msrc12_stream
from .npz import KIND_NAMES, npz_kind

log = logging.getLogger(__name__)

# Bump when a reader's output changes, so that stale cache entries are not used.
# 2: an uncut HDM05 take has no label (it had its scene id as one).
# 3: entries are keyed by their files' contents, not their sizes and mtimes.
CACHE_VERSION = 3
_REPO = Path(__file__).resolve().parents[1]
_FORBIDDEN_CACHE_ROOTS = (_REPO, (_REPO.parent / "shared").resolve())
# Each dataset's folder in a root of datasets (``--data ../shared/data`` reads ``../shared/data/hdm05``).
DATASET_FOLDERS = {"hdm05": "hdm05", "msr-action3d": "msr-action3d", "msrc12": "msrc12", "cmu-mocap6": "cmu-mocap6"}
# Folders of datasets the command line named (``--data``), in which no cache may be either.
_DATA_ROOTS: set[Path] = set()
# (trouble, folder) of the cache folders warned of in this process: "unwritable", "unsearchable", "unreadable".
_CACHE_TROUBLES: set[tuple[str, str]] = set()
MSR_CVPR12_LIST = "files_used_in_cvpr12_paper.txt"

_HDM05_NAME = re.compile(r"^HDM_(?P<actor>[a-z]+)_(?P<motion_class>.+)_(?P<take>\d+)_(?P<fps>\d+)\.amc$")
# HDM05 distributes each take as C3D markers too, under the AMC file's name.
_HDM05_C3D_NAME = re.compile(_HDM05_NAME.pattern.replace(r"\.amc$", r"\.c3d$"))
# An uncut HDM05 take is named by its scene, "<chapter>-<scene>", where a cut clip has its class.
_HDM05_SCENE = re.compile(r"^\d\d-\d\d$")
_MSR_NAME = re.compile(r"^a(?P<action>\d\d)_s(?P<subject>\d\d)_e(?P<take>\d\d)(_skeleton3D\.txt)?$")
_MSRC12_NAME = re.compile(
    r"^[Pp](?P<modality>\d_\d)_(?P<gesture>\d+)(?P<variant>A?)_p(?P<person>\d+)\.(csv|csv\.xz|tagstream)$"
)


@dataclass(frozen=True)
class HDM05Name:
    """``HDM_<actor>_<class>_<take>_<fps>.amc``."""

    actor: str
    motion_class: str
    take: int
    fps: int

    @property
    def label(self) -> str:
        """The class, or '' for an uncut take, which HDM05 names by its scene (``HDM_dg_06-03_03_120``)."""
        return _hdm05_label(self.motion_class)


def _hdm05_label(motion_class: str) -> str:
    return "" if _HDM05_SCENE.match(motion_class) else motion_class


@dataclass(frozen=True)
class MSRName:
    """``a<action>_s<subject>_e<take>_skeleton3D.txt`` (or the bare stem)."""

    action: int
    subject: int
    take: int


@dataclass(frozen=True)
class MSRC12Name:
    """``P<a>_<b>_<gesture>[A]_p<person>.csv[.xz]|.tagstream``.

    ``variant`` is the optional ``A`` after the gesture number that part of
    the dataset's files carry.
    """

    modality: str
    gesture: int
    variant: str
    person: int

    @property
    def stem(self) -> str:
        return f"P{self.modality}_{self.gesture}{self.variant}_p{self.person:02d}"


def _match(pattern: re.Pattern[str], name: str | Path, expected: str) -> re.Match[str]:
    match = pattern.match(Path(name).name)
    if match is None:
        raise FormatError(f"not a {expected} file name", name)
    return match


def parse_hdm05_name(name: str | Path) -> HDM05Name:
    """Actor, class, take and fps of an HDM05 AMC file name; FormatError otherwise."""
    m = _match(_HDM05_NAME, name, "HDM05 clip (HDM_<actor>_<class>_<take>_<fps>.amc)")
    return HDM05Name(m["actor"], m["motion_class"], int(m["take"]), int(m["fps"]))


def parse_msr_name(name: str | Path) -> MSRName:
    """Action, subject and take of an MSR-Action3D file name; FormatError otherwise."""
    m = _match(_MSR_NAME, name, "MSR-Action3D (aXX_sYY_eZZ_skeleton3D.txt)")
    return MSRName(int(m["action"]), int(m["subject"]), int(m["take"]))


def parse_msrc12_name(name: str | Path) -> MSRC12Name:
    """Modality, gesture and person of an MSRC-12 file name; FormatError otherwise."""
    m = _match(_MSRC12_NAME, name, "MSRC-12 (P<a>_<b>_<g>_p<pp>.csv[.xz] or .tagstream)")
    return MSRC12Name(m["modality"], int(m["gesture"]), m["variant"], int(m["person"]))


# ---------------------------------------------------------------- cache


def cache_dir() -> Path:
    """Where parsed clips are cached: ``$TABOW_CACHE``, else ``~/.cache/tabow`` (for a user without a home, a
    private folder of the temporary directory)."""
    if os.environ.get("TABOW_CACHE"):
        return Path(os.environ["TABOW_CACHE"])
    try:
        return Path.home() / ".cache" / "tabow"
    except RuntimeError:
        return private_temp_folder("tabow-cache")


def protect_data_root(folder: str | Path) -> None:
    """Refuse caches inside ``folder`` too: a ``--data`` folder holding datasets, whose own folders
    (``…/data/hdm05``) are what the loaders are given."""
    _DATA_ROOTS.add(Path(folder).resolve())


def _check_cache_location(folder: Path, data_root: Path) -> None:
    """Refuse a cache inside the project, the shared data, the dataset read (``data_root``) or a folder of
    datasets the command line named (:func:`protect_data_root`)."""
    resolved = folder.resolve()
    # The default cache is the user's own, never the data: datasets kept in the home (``--data ~``) may be read.
    named = _DATA_ROOTS if os.environ.get("TABOW_CACHE") else set()
    for forbidden in (*_FORBIDDEN_CACHE_ROOTS, *named, data_root.resolve()):
        if resolved.is_relative_to(forbidden):
            raise SettingError(f"cache folder {folder} is inside {forbidden}; set TABOW_CACHE elsewhere")


def _cache_key(sources: Iterable[Path], extra: str) -> str:
    """The key of the entry caching what ``sources`` read with ``extra`` gave: their paths and contents.

    A key of the files' sizes and mtimes served the old clip of a file changed in place that kept both
    (``cp -p``, ``rsync -t``, ``tar x``, a file system of coarse times).  Their ctimes and inodes would catch
    most of those, but make every entry miss after a ``chmod -R`` or a restore from a backup.  Hashing the
    contents adds about 0.1 s of CPU time to the warm start of all of HDM05, about 0.5 s (57 MB of files in
    the page cache; ``experiments/cache_warm_start.py``).
    """
    stats = []
    for path in sources:
        with open(path, "rb") as file:
            # Not a security hash: it tells a changed file from the one cached, and sha1 is the fastest here.
            stats.append((str(path.resolve()), hashlib.file_digest(file, "sha1").hexdigest()))
    return hashlib.sha256(json.dumps([CACHE_VERSION, stats, extra]).encode()).hexdigest()[:24]


def _warn_once(trouble: str, folder: Path, message: str, *args: object) -> None:
    """Log ``message`` as a warning the first time ``folder`` has this ``trouble`` in this process, at debug level
    after that: a dataset's clips would repeat it hundreds of times."""
    first = (trouble, str(folder)) not in _CACHE_TROUBLES
    _CACHE_TROUBLES.add((trouble, str(folder)))
    log.log(logging.WARNING if first else logging.DEBUG, message, *args)


def _store(path: Path, clip: Clip) -> None:
    """Write the cache entry (whole or not at all: ``save_clip``), logging instead of failing (at warning level
    once a folder, :func:`_warn_once`).

    An entry it replaces, corrupt or unreadable, is removed first: the new one gets the permissions a new file
    gets, where a rewrite keeps the old file's (right for a user's clips, not for the cache's own entries: one
    made unreadable stayed so and was warned of at every run).
    """
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.unlink(missing_ok=True)
        save_clip(path, clip)
    except OSError as exc:
        _warn_once("unwritable", path.parent, "could not write cache entry %s: %s; the clips are read without a "
                   "cache (TABOW_CACHE sets another folder)", path, exc)


def cached_clip(sources: list[Path], read: Callable[[], Clip], data_root: Path, extra: str = "") -> Clip:
    """``read()``, or its result cached under a key of the sources' paths and contents.

    A cache entry that cannot be read is logged and replaced, and a cache folder that cannot be searched is
    logged and gone without; neither is fatal.
    """
    folder = cache_dir() / "clips"
    _check_cache_location(folder, data_root)
    entry = folder / f"{sources[-1].stem}-{_cache_key(sources, extra)}.npz"
    try:
        cached = entry.is_file()
    except OSError as exc:  # is_file() is False for a missing folder: this one is there, and may not be searched
        _warn_once("unsearchable", folder, "cannot read the cache folder %s (%s); the clips are read without a "
                   "cache (TABOW_CACHE sets another folder)", folder, exc.strerror or exc)
        return read()
    if cached:
        try:
            clip = load_clip(entry)
            clip.source = str(sources[-1])
            return clip
        except FormatError as exc:
            if isinstance(exc.__cause__, PermissionError):
                _warn_once("unreadable", folder, "re-reading %s and the others whose cache entries in %s are "
                           "unreadable (%s); writing them again", sources[-1], folder, exc.__cause__.strerror)
            else:
                log.warning("re-reading %s: corrupt cache entry (%s)", sources[-1], exc)
    clip = read()
    _store(entry, clip)
    return clip


# ---------------------------------------------------------------- loaders


def _wanted(value: object, allowed: set | None) -> bool:
    return allowed is None or value in allowed


def load_hdm05(
    root: str | Path,
    actors: Iterable[str] | None = None,
    classes: Iterable[str] | None = None,
    *,
    cache: bool = False,
) -> list[Clip]:
    """HDM05 cut clips, each read with its actor's own ``HDM_<actor>.asf``.

    Returns clips in file-name order, layout ``hdm05``, label the class,
    subject the actor, fps from the file name.
    """
    root = Path(root)
    actors = None if actors is None else set(actors)
    classes = None if classes is None else set(classes)
    skeletons: dict[Path, AcclaimSkeleton] = {}
    clips = []
    for amc in sorted(root.glob("HDM_*.amc")):
        name = parse_hdm05_name(amc)
        if not (_wanted(name.actor, actors) and _wanted(name.motion_class, classes)):
            continue
        asf = root / f"HDM_{name.actor}.asf"
        if not asf.is_file():
            raise FileNotFoundError(f"{amc}: its actor's skeleton {asf} is missing")

        def read(asf=asf, amc=amc, name=name) -> Clip:
            if asf not in skeletons:
                skeletons[asf] = parse_asf(asf)
            return read_asf_amc(skeletons[asf], amc, label=name.label, subject=name.actor, fps=name.fps)

        clips.append(cached_clip([asf, amc], read, root, f"hdm05:{name}") if cache else read())
    log.info("HDM05: %d clips from %s", len(clips), root)
    return clips


def _msr_files(root: Path, cvpr12_list: bool) -> list[Path]:
    if not cvpr12_list:
        return sorted(root.glob("a*_s*_e*_skeleton3D.txt"))
    listing = root / MSR_CVPR12_LIST
    if not listing.is_file():
        raise FileNotFoundError(f"{listing} not found: the MSR-Action3D protocols read the 557 sequences it lists; "
                                "it comes with the dataset and belongs beside the skeleton files")
    files = []
    for number, line in enumerate(listing.read_text().splitlines(), start=1):
        stem = line.strip()
        if not stem:
            continue
        if not _MSR_NAME.match(stem):
            raise FormatError(f"{stem!r} is not an aXX_sYY_eZZ sequence name", listing, number)
        files.append(root / f"{stem}_skeleton3D.txt")
    return files


def load_msr_action3d(
    root: str | Path,
    subjects: Iterable[int] | None = None,
    actions: Iterable[int] | None = None,
    cvpr12_list: bool = True,
) -> list[Clip]:
    """MSR-Action3D sequences, by default the 557 of ``files_used_in_cvpr12_paper.txt``.

    Listed files that are missing, and clips with no tracked frame, are
    skipped with a logged warning. ``subjects`` and ``actions`` are numbers.
    """
    root = Path(root)
    subjects = None if subjects is None else set(subjects)
    actions = None if actions is None else set(actions)
    clips, missing = [], []
    for path in _msr_files(root, cvpr12_list):
        name = parse_msr_name(path)
        if not (_wanted(name.subject, subjects) and _wanted(name.action, actions)):
            continue
        if not path.is_file():
            missing.append(path.name)
            continue
        clip = read_msr_action3d(path, label=f"a{name.action:02d}", subject=f"s{name.subject:02d}")
        if not clip.valid_mask().any():
            log.warning("MSR-Action3D: %s has no tracked frame; skipped", path)
            continue
        clips.append(clip)
    if missing:
        # One line however many: a folder holding part of the dataset would otherwise print hundreds.
        log.warning("MSR-Action3D: %d listed sequences are missing from %s; skipped (%s%s)", len(missing), root,
                    ", ".join(missing[:3]), f" and {len(missing) - 3} more" if len(missing) > 3 else "")
    log.info("MSR-Action3D: %d clips from %s", len(clips), root)
    return clips


def msrc12_files(
    root: str | Path,
    persons: Iterable[int] | None = None,
    gestures: Iterable[int] | None = None,
) -> list[tuple[Path, Path]]:
    """The (tagstream, csv) file pairs of MSRC-12 under ``root``, in tagstream name order.

    A tagstream whose csv (``.csv`` or ``.csv.xz``) is missing is skipped with a logged warning.
    """
    root = Path(root)
    persons = None if persons is None else set(persons)
    gestures = None if gestures is None else set(gestures)
    csvs = {}
    for path in [*root.glob("*.csv"), *root.glob("*.csv.xz")]:
        csvs.setdefault(parse_msrc12_name(path).stem.lower(), path)
    pairs = []
    for tags in sorted(root.glob("*.tagstream"), key=lambda p: p.name.lower()):
        name = parse_msrc12_name(tags)
        if not (_wanted(name.person, persons) and _wanted(name.gesture, gestures)):
            continue
        csv = csvs.get(name.stem.lower())
        if csv is None:
            log.warning("MSRC-12: no csv for %s; skipped", tags)
            continue
        pairs.append((tags, csv))
    return pairs


def load_msrc12(
    root: str | Path,
    persons: Iterable[int] | None = None,
    gestures: Iterable[int] | None = None,
) -> list[MSRC12Stream]:
    """MSRC-12 streams with their action points, one per tagstream (:func:`msrc12_files`)."""
    streams = []
    for tags, csv in msrc12_files(root, persons, gestures):
        name = parse_msrc12_name(tags)
        streams.append(
            read_msrc12_stream(csv, tags, gesture=name.gesture, person=name.person, modality=name.modality)
        )
    log.info("MSRC-12: %d streams from %s", len(streams), root)
    return streams


def load_cmu_mocap6(root: str | Path, asf: str | Path | None = None, *, cache: bool = False) -> list[Clip]:
    """The five CMU takes with per-frame labels; ``asf`` defaults to :func:`find_cmu_asf`."""
    root = Path(root)
    if not (root / "amc").is_dir():
        inside = " (it holds .amc files itself: give the folder above it)" if any(root.glob("*.amc")) else ""
        raise FileNotFoundError(f"{root} has no amc/ folder: the CMU mocap6 folder holds amc/ and "
                                f"truelabels/{inside}")
    asf_path = Path(asf) if asf is not None else find_cmu_asf(root)
    skeleton = parse_asf(asf_path)
    clips = []
    for amc in sorted((root / "amc").glob("*.amc")):
        labels = root / "truelabels" / f"{amc.stem}.txt"
        if not labels.is_file():
            raise FileNotFoundError(f"{amc}: no label file {labels}")

        def read(amc=amc, labels=labels) -> Clip:
            return read_cmu_take(amc, labels, skeleton)

        clips.append(cached_clip([asf_path, labels, amc], read, root, "cmu") if cache else read())
    return clips


def files_with_suffix(root: str | Path, suffix: str) -> list[Path]:
    """The files under ``root``, recursively, in path order, whose suffix is ``suffix`` whatever its case (a file
    copied from another system may say .NPZ or .C3D)."""
    return sorted(p for p in Path(root).rglob("*") if p.suffix.lower() == suffix and p.is_file())


def load_clip_folder(root: str | Path) -> list[Clip]:
    """Every project ``.npz`` clip under ``root``, recursively, in path order; a recording (``tabow record``'s)
    gives one unlabelled clip per stream, or per run of a source that started over
    (:func:`~tabow.streamer.recording.recording_clips`)."""
    from .recording import recording_clips

    clips = []
    for path in files_with_suffix(root, ".npz"):
        kind = npz_kind(path)
        if kind in ("model", "other"):
            raise FormatError(f"{KIND_NAMES[kind]}, not a clip or recording; a clip folder holds only those", path)
        clips.extend(recording_clips(path) if kind == "recording" else [load_clip(path)])
    return clips


def load_c3d_folder(root: str | Path, up: str | None = None) -> list[Clip]:
    """Every C3D marker file under ``root``, recursively, in path order, as ``kinect-v1`` clips
    (:func:`~tabow.streamer.marker_skeleton.read_c3d_clip`, ``up`` its up axis); one named as HDM05's takes
    (``HDM_<actor>_<class>_<take>_<fps>.c3d``) gets its class and actor."""
    clips = []
    for path in files_with_suffix(root, ".c3d"):
        name = _HDM05_C3D_NAME.match(path.name)
        clips.append(read_c3d_clip(path, up, label=_hdm05_label(name["motion_class"]) if name else "",
                                   subject=name["actor"] if name else ""))
    return clips


DATASETS: dict[str, Callable[..., list]] = {
    "hdm05": load_hdm05,
    "msr-action3d": load_msr_action3d,
    "msrc12": load_msrc12,
    "cmu-mocap6": load_cmu_mocap6,
    "clips": load_clip_folder,
    "c3d": load_c3d_folder,
}
