"""The model bundle's file format: reading and validating it, with NumPy only.

The file is a plain NumPy archive read with ``allow_pickle=False``: arrays of
numbers and strings only, and a ``metadata`` entry holding a JSON document
(format name and version, layout, every parameter, training summary).
Reading checks the format and version first, then every array's presence,
dtype, shape and finiteness against the others, so a truncated, tampered or
foreign file is refused with a message saying which part is wrong.

This module builds only what the live engine needs (the per-frame arrays,
the classifier, the library) and imports no scikit-learn, so that a
``tabow serve`` process starts in about half the time; :mod:`.bundle` builds
the full fitted estimators on top of it.
"""

from __future__ import annotations

import json
import math
import zipfile
import zlib
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.lib import format as npformat

from tabow.streamer.errors import FormatError
from tabow.streamer.layouts import get_layout, mapping
from tabow.streamer.npz import KIND_NAMES, kind_of_entries, open_npz
from tabow.streamer.protocol import MAX_FPS

from .adjacency import ADJACENCIES
from .classifier import SparseCodeClassifier
from .retrieval import Library
from .serving import MAX_CODE_ITER, MAX_NULL_THRESHOLD, ServingSettings

FORMAT = "tabow-model"
FORMAT_VERSION = 1

# Every array's dtype kinds and number of dimensions, checked before any is used.
_SCHEMA = {
    "normalizer.bone_lengths": ("f", 1), "lpp.mean": ("f", 1), "lpp.components": ("f", 2),
    "features.mean": ("f", 1), "features.scale": ("f", 1), "codebook.centers": ("f", 2),
    "classifier.dictionary": ("f", 2), "classifier.atom_classes": ("iu", 1),
    "classifier.class_mean_codes": ("f", 2), "classifier.classes": ("U", 1),
    "library.vectors": ("f", 2), "library.clip_ids": ("U", 1), "library.labels": ("U", 1),
}
_ARRAYS = tuple(_SCHEMA)
# The metadata every version-1 bundle holds (later additions are optional, with defaults for older files).
_METADATA = ("layout", "input_layout", "n_words", "featurizer_params", "adjacency", "window_lengths_s", "fps", "tau",
             "omega")
# Present only when the featurizer's body-frame or heading-frame block is on (older bundles never have them).
OPTIONAL_SCHEMA = {"body.mean": ("f", 1), "body.components": ("f", 2),
                   "heading.mean": ("f", 1), "heading.components": ("f", 2)}
# FrameFeaturizer's parameters as its get_params() names them (tests/test_bundle.py holds the two equal; this
# module imports no scikit-learn).  An older bundle lacks the later ones, which take the featurizer's defaults.
FEATURIZER_PARAMS = ("layout", "n_components", "n_neighbors", "pca_energy", "max_lpp_samples", "velocity",
                     "velocity_span_s", "standardize", "body_components", "heading_components", "acceleration",
                     "position_weight", "random_state")
# The most memory a bundle may take once read: its arrays, and the atom-by-atom matrices the classifier builds
# of its dictionary (DᵀD and its gradient step in double and single precision, 20 bytes an entry).  Two
# hundred times the 2.6 MiB of the HDM05 model `tabow train hdm05` writes (`tabow inspect` says it), room for
# a model of all 130 HDM05 classes at 20 atoms each (135 MiB of atom matrices); a file stating more is refused
# before anything is allocated (a 2 MB zip of zeros had inflated to 2.3 GB first, a header alone had asked
# for 768 TB).
MAX_BUNDLE_BYTES = 512 * 2**20
_ATOM_MATRIX_BYTES = 8 + 8 + 4


class BundleError(FormatError):
    """A model file that cannot be used: wrong format or version, missing or inconsistent arrays."""


@dataclass(frozen=True)
class FrameModel:
    """The arrays of the per-frame pipeline (joints → features → codeword), as the live path uses them.

    Attributes
    ----------
    input_layout, layout : str
        Layout of incoming frames, and the simplified layout features are computed on.
    bone_lengths : ndarray, shape (J,)
        Reference length of the bone ending at each joint of ``layout`` (the root's is unused).
    lpp_mean : ndarray, shape (m,)
    lpp_components : ndarray, shape (m, d)
        LPP projection of the m = J(J−1)/2 pairwise distances.
    feature_mean, feature_scale : ndarray, shape (n_features,)
        Standardisation of the features (pose block, then velocity block when on).
    velocity : bool
    centers : ndarray, shape (w, n_features)
        Codebook centres.
    body_components, velocity_span_s, heading_components, acceleration :
        Featurizer options beyond the paper (0 / False when off).
    body_mean, heading_mean : ndarray, shape (3 J,), or None
    body_basis, heading_basis : ndarray, shape (3 J, body_components / heading_components), or None
        PCA of the flattened body-frame (heading-frame) joint positions
        (``body.mean``, ``body.components``, ``heading.mean``,
        ``heading.components`` in the file); None when the block is off.
    """

    input_layout: str
    layout: str
    bone_lengths: np.ndarray
    lpp_mean: np.ndarray
    lpp_components: np.ndarray
    feature_mean: np.ndarray
    feature_scale: np.ndarray
    velocity: bool
    centers: np.ndarray
    body_components: int = 0
    velocity_span_s: float = 0.0
    heading_components: int = 0
    acceleration: bool = False
    body_mean: np.ndarray | None = None
    body_basis: np.ndarray | None = None
    heading_mean: np.ndarray | None = None
    heading_basis: np.ndarray | None = None

    @classmethod
    def of(cls, featurizer: Any, codebook: Any) -> "FrameModel":
        """The arrays of a fitted ``FrameFeaturizer`` and ``Codebook``."""
        return cls(
            input_layout=featurizer.input_layout_, layout=featurizer.layout_,
            bone_lengths=featurizer.normalizer_.bone_lengths_, lpp_mean=featurizer.lpp_.mean_,
            lpp_components=featurizer.lpp_.components_, feature_mean=featurizer.feature_mean_,
            feature_scale=featurizer.feature_scale_, velocity=bool(featurizer.velocity),
            centers=codebook.cluster_centers_, body_components=int(featurizer.body_components),
            velocity_span_s=float(featurizer.velocity_span_s),
            heading_components=int(featurizer.heading_components), acceleration=bool(featurizer.acceleration),
            body_mean=featurizer.body_mean_ if featurizer.body_components else None,
            body_basis=featurizer.body_components_ if featurizer.body_components else None,
            heading_mean=featurizer.heading_mean_ if featurizer.heading_components else None,
            heading_basis=featurizer.heading_components_ if featurizer.heading_components else None,
        )

    @property
    def n_words(self) -> int:
        return int(self.centers.shape[0])


def read_bundle_file(path: Path) -> tuple[dict, dict[str, np.ndarray]]:
    """Metadata and arrays of a bundle file, with format and version checked before anything else, and every
    array's kind, shape and size checked from its ``.npy`` header before any is read.

    Raises
    ------
    BundleError
        Naming the file and what is wrong with it.
    """
    try:
        with open_npz(path, BundleError) as data:
            return _read(data)
    except BundleError as exc:
        if exc.path is None:  # the checks know the archive, not the file
            raise BundleError(exc.reason, path) from exc
        raise
    except MemoryError as exc:  # within the size limit, but more than this machine has to spare
        raise BundleError(f"not enough memory to read the model bundle ({exc})", path) from exc
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise BundleError(f"unreadable model bundle (truncated or not an .npz): {exc}", path) from exc


def _read(data: np.lib.npyio.NpzFile) -> tuple[dict, dict[str, np.ndarray]]:
    """:func:`read_bundle_file` of an open archive; its errors name no file."""
    twice = sorted(key for key, n in Counter(data.files).items() if n > 1)
    if twice:
        # zipfile reads the last of them, whatever a tool listing the archive shows first.
        raise BundleError(f"the archive holds more than one member named {', '.join(twice)}: tampered with or "
                          "badly written, since a writer of bundles writes each once")
    if "metadata" not in data.files:
        kind = kind_of_entries(data.files)
        raise BundleError(f"{KIND_NAMES[kind]}, not a model bundle ({_NOT_A_BUNDLE[kind]})" if kind in _NOT_A_BUNDLE
                          else "not a tabow model bundle (no metadata entry)")
    names = set(data.zip.namelist())
    members = {key: f"{key}.npy" if f"{key}.npy" in names else key for key in data.files}
    text = _header(data.zip, "metadata", members["metadata"])
    if text.dtype.kind != "U" or text.shape != ():
        raise BundleError(f"model bundle metadata is {len(text.shape)}-d {text.dtype}, expected a JSON text")
    _check_size({"metadata": text})
    meta = _metadata(str(data["metadata"]))
    missing = [k for k in _ARRAYS if k not in data.files]
    if missing:
        raise BundleError(f"model bundle lacks arrays {missing}")
    keys = [*_ARRAYS, *(k for k in OPTIONAL_SCHEMA if k in data.files)]
    headers = {key: _header(data.zip, key, members[key]) for key in keys}
    for key, header in headers.items():
        kinds, ndim = {**_SCHEMA, **OPTIONAL_SCHEMA}[key]
        if header.dtype.kind not in kinds or len(header.shape) != ndim:
            raise BundleError(f"array {key} is {len(header.shape)}-d {header.dtype}, expected {ndim}-d of kind "
                              f"{kinds!r}")
    _inconsistency_named(_check_entries, meta)
    _inconsistency_named(_check_shapes, meta, {key: header.shape for key, header in headers.items()})
    _check_size({"metadata": text, **headers})
    arrays = {key: data[key] for key in keys}
    for key, value in arrays.items():
        if value.dtype.kind == "f" and not np.all(np.isfinite(value)):
            raise BundleError(f"array {key} holds NaN or inf")
    return meta, arrays


# What a clip file or a recording given for a model is for.
_NOT_A_BUNDLE = {"clip": "tabow replay plays it; tabow train makes a model of clips",
                 "recording": "tabow replay plays it; tabow convert clips makes clips of it to train on"}


def _metadata(text: str) -> dict:
    """The metadata document, its format and version and the entries every bundle holds checked."""
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as exc:
        raise BundleError(f"model bundle metadata is not JSON: {exc}") from exc
    except RecursionError as exc:
        raise BundleError("model bundle metadata nests too deep to be a bundle's") from exc
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise BundleError(f"not a tabow model bundle (format {meta.get('format')!r})"
                          if isinstance(meta, dict) else "metadata is not a JSON object")
    version = meta.get("format_version")
    if type(version) is not int or version != FORMAT_VERSION:
        raise BundleError(f"model format version {version!r}, this tabow reads version {FORMAT_VERSION}; "
                          "retrain with `tabow train`")
    lacking = [k for k in _METADATA if k not in meta]
    if lacking:
        raise BundleError(f"model bundle metadata lacks {', '.join(lacking)}")
    return meta


@dataclass(frozen=True)
class _Header:
    """What an array's ``.npy`` header states."""

    shape: tuple[int, ...]
    dtype: np.dtype

    @property
    def nbytes(self) -> int:
        return math.prod(self.shape) * self.dtype.itemsize


def _header(archive: zipfile.ZipFile, key: str, member: str) -> _Header:
    """The ``.npy`` header of ``member``, checked against the size the archive records for it, read without
    reading the array: numpy allocates the shape a header states before it reads the data."""
    info = archive.getinfo(member)
    with archive.open(info) as file:
        try:
            version = npformat.read_magic(file)
            read = _HEADER_READERS.get(version)
            shape, _, dtype = read(file) if read is not None else ((), False, None)
        except ValueError as exc:
            raise BundleError(f"array {key} has no readable .npy header ({exc})") from exc
        offset = file.tell()
    if dtype is None:
        raise BundleError(f"array {key} is in .npy format version {version[0]}.{version[1]}, which no bundle is "
                          "written in")
    header = _Header(tuple(shape), dtype)
    if dtype.hasobject:
        raise BundleError(f"array {key} holds Python objects, which a model bundle never does (reading them "
                          "would unpickle them)")
    if info.file_size != offset + header.nbytes:
        raise BundleError(f"array {key} is truncated or tampered with: its header states shape {header.shape} "
                          f"of {dtype} ({_mib(header.nbytes)}), but its member holds {info.file_size - offset:,} "
                          "bytes after the header")
    return header


_HEADER_READERS = {(1, 0): npformat.read_array_header_1_0, (2, 0): npformat.read_array_header_2_0}


def memory_sizes(arrays: Mapping[str, Any]) -> dict[str, int]:
    """The memory each of a bundle's arrays takes once read, and that of the classifier's atom-by-atom
    matrices its dictionary makes (``ATOM_MATRICES``): what :data:`MAX_BUNDLE_BYTES` bounds.  ``arrays``: the
    arrays, or anything else with their ``nbytes`` and ``shape`` (their ``.npy`` headers)."""
    sizes = {key: int(array.nbytes) for key, array in arrays.items()}
    if "classifier.dictionary" in arrays:
        sizes[ATOM_MATRICES] = _ATOM_MATRIX_BYTES * arrays["classifier.dictionary"].shape[1] ** 2
    return sizes


ATOM_MATRICES = "the classifier's atom matrices"


def _check_size(headers: dict[str, _Header]) -> None:
    """Refuse, before any is read, arrays that would take more than :data:`MAX_BUNDLE_BYTES`."""
    sizes = memory_sizes(headers)
    total = sum(sizes.values())
    if total > MAX_BUNDLE_BYTES:
        largest = max(sizes, key=sizes.__getitem__)
        what = f"array {largest} of shape {headers[largest].shape}" if largest in headers else largest
        raise BundleError(f"model bundle would take {_mib(total)} in memory, over the {_mib(MAX_BUNDLE_BYTES)} "
                          f"a bundle may take ({what}: {_mib(sizes[largest])}); refused before reading it")


def _mib(n: int) -> str:
    return f"{n / 2**20:.3g} MiB"


def _check_shapes(meta: dict, shapes: dict[str, tuple[int, ...]]) -> None:
    """Every array's shape against the others' and the metadata's, from their headers: the layout fixes the
    joints, the word count and the featurizer's blocks the feature and TA-BoW sizes, and the LPP dimension,
    atoms, classes and library clips, once one array gives them, the arrays that share them."""
    layout = get_layout(meta["layout"])
    n_joints = layout.n_joints
    m = n_joints * (n_joints - 1) // 2
    n_words = _count(meta, "n_words", 1)
    params = featurizer_params(meta)
    n_body, n_heading = params.get("body_components", 0), params.get("heading_components", 0)
    velocity = params.get("velocity", False)
    acceleration = params.get("acceleration", False)
    free = (("lpp.components", 0, m, f"({m}, d): one row per pairwise distance of {layout.name}"),
            ("classifier.dictionary", 0, 3 * n_words, f"({3 * n_words}, K): 3 rows per word of {n_words}"),
            ("library.vectors", 1, 3 * n_words, f"(n, {3 * n_words}): 3 columns per word of {n_words}"))
    for key, axis, size, expected in free:
        _expect(shapes[key][axis] == size, key, expected, shapes[key])
    d, n_atoms = shapes["lpp.components"][1], shapes["classifier.dictionary"][1]
    n_classes, n_clips = shapes["classifier.classes"][0], shapes["library.vectors"][0]
    n_features = (d + n_body + n_heading) * (1 + velocity + (velocity and acceleration))
    fixed = {"normalizer.bone_lengths": ((n_joints,), f"one per joint of {layout.name}"),
             "lpp.mean": ((m,), f"one per pairwise distance of {layout.name}"),
             "features.mean": ((n_features,), "one per frame feature"),
             "features.scale": ((n_features,), "one per frame feature"),
             "codebook.centers": ((n_words, n_features), f"{n_words} words of the frame features"),
             "classifier.atom_classes": ((n_atoms,), "one per atom of classifier.dictionary"),
             "classifier.class_mean_codes": ((n_classes, n_atoms), "a code over classifier.dictionary's atoms "
                                                                   "per class of classifier.classes"),
             "library.clip_ids": ((n_clips,), "one per row of library.vectors"),
             "library.labels": ((n_clips,), "one per row of library.vectors")}
    for block, n in (("body", n_body), ("heading", n_heading)):
        if not n:
            continue
        missing = [k for k in OPTIONAL_SCHEMA if k.startswith(f"{block}.") and k not in shapes]
        if missing:
            raise BundleError(f"model bundle has {block}_components={n} but lacks arrays {missing}")
        fixed[f"{block}.mean"] = ((3 * n_joints,), f"one per joint coordinate of {layout.name}")
        fixed[f"{block}.components"] = ((3 * n_joints, n), f"{block}_components={n} per joint coordinate")
    for key, (shape, why) in fixed.items():
        _expect(shapes[key] == shape, key, f"{shape}: {why}", shapes[key])


def frame_model(meta: dict, a: dict[str, np.ndarray]) -> FrameModel:
    """The per-frame arrays of validated bundle contents (their shapes checked by :func:`read_bundle_file`)."""
    layout = get_layout(meta["layout"])
    params = featurizer_params(meta)
    mapping(meta["input_layout"], layout.name)  # frames of the input layout must reach the features' layout
    n_body, n_heading = params.get("body_components", 0), params.get("heading_components", 0)
    if not (a["features.scale"] > 0).all():
        raise BundleError("array features.scale holds a scale that is not positive (each feature is divided by it)")
    return FrameModel(
        input_layout=str(meta["input_layout"]), layout=layout.name, bone_lengths=a["normalizer.bone_lengths"],
        lpp_mean=a["lpp.mean"], lpp_components=a["lpp.components"], feature_mean=a["features.mean"],
        feature_scale=a["features.scale"], velocity=params.get("velocity", False), centers=a["codebook.centers"],
        body_components=n_body, velocity_span_s=params.get("velocity_span_s", 0.0),
        heading_components=n_heading, acceleration=params.get("acceleration", False),
        body_mean=a["body.mean"] if n_body else None, body_basis=a["body.components"] if n_body else None,
        heading_mean=a["heading.mean"] if n_heading else None,
        heading_basis=a["heading.components"] if n_heading else None,
    )


def classifier_and_library(meta: dict, a: dict[str, np.ndarray]) -> tuple[SparseCodeClassifier, Library]:
    """The sparse-code classifier and the retrieval library of validated bundle contents."""
    classes = a["classifier.classes"]
    twice = sorted(name for name, n in Counter(classes.tolist()).items() if n > 1)
    if twice:
        # A decision, the library's labels and the null classes name a class by its name: two classes of one
        # name would be one class with two sets of atoms.
        raise BundleError(f"array classifier.classes names {', '.join(map(repr, twice))} more than once")
    classifier = SparseCodeClassifier(
        dictionary=a["classifier.dictionary"], atom_classes=a["classifier.atom_classes"],
        class_mean_codes=a["classifier.class_mean_codes"], classes=classes,
        tau=_number(meta, "tau", 0.0, above=True), omega=_number(meta, "omega", 0.0),
        input_power=_number(meta, "input_power", 0.0, above=True, default=1.0),
        max_iter=_count(meta, "code_max_iter", 1, default=SparseCodeClassifier.max_iter, most=MAX_CODE_ITER),
        tol=_number(meta, "code_tol", 0.0, default=SparseCodeClassifier.tol),
    )
    library = Library(vectors=a["library.vectors"], clip_ids=a["library.clip_ids"], labels=a["library.labels"])
    return classifier, library


@dataclass(frozen=True)
class BundleParts:
    """A validated bundle file: its metadata and arrays, and the parts the live engine uses."""

    meta: dict
    arrays: dict[str, np.ndarray]
    frame: FrameModel
    classifier: SparseCodeClassifier
    library: Library
    settings: dict[str, Any]


def read_parts(path: Path, build: Callable[[BundleParts], Any] = lambda parts: parts) -> Any:
    """``build`` applied to the validated parts of a bundle file.

    Any inconsistency found while the parts (or ``build``'s objects) are put
    together raises :class:`BundleError` naming the file.
    """
    meta, arrays = read_bundle_file(path)
    try:
        return _inconsistency_named(_build_parts, meta, arrays, build)
    except BundleError as exc:
        if exc.path is None:  # the part checks know the arrays, not the file
            raise BundleError(exc.reason, path) from exc
        raise
    except MemoryError as exc:
        raise BundleError(f"not enough memory to build the model ({exc})", path) from exc


def _build_parts(meta: dict, arrays: dict[str, np.ndarray], build: Callable[[BundleParts], Any]) -> Any:
    classifier, library = classifier_and_library(meta, arrays)
    settings = stream_settings(meta, classifier.classes)
    return build(BundleParts(meta, arrays, frame_model(meta, arrays), classifier, library, settings))


def _inconsistency_named(check: Callable[..., Any], *args: Any) -> Any:
    """``check(*args)``, a metadata value it cannot take (a ``KeyError``, ``TypeError`` or ``ValueError``)
    raised as a :class:`BundleError` saying what is inconsistent."""
    try:
        return check(*args)
    except BundleError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        detail = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc  # str(KeyError) quotes itself
        raise BundleError(f"inconsistent model bundle: {detail}") from exc


def stream_settings(meta: dict, classes: Sequence[str]) -> dict[str, Any]:
    """Adjacency, window lengths, null and stillness thresholds, frame rate, null classes and serving
    settings of a bundle's metadata (``classes``: the classifier's, which the null classes must be among).

    A bundle written before the stillness threshold (or the null classes, or the serving settings) existed
    has none: it never calls a window still (every class is an action) and is served with the engine's
    defaults.
    """
    adjacency = meta["adjacency"]
    if adjacency not in ADJACENCIES:
        raise ValueError(f"adjacency is {adjacency!r}; expected one of {', '.join(ADJACENCIES)}")
    lengths = window_lengths(meta)
    fps = _number(meta, "fps", 0.0, above=True)
    if fps > MAX_FPS:
        raise ValueError(f"fps is {fps!r}; expected at most {MAX_FPS:g}, the most a frame may state")
    return dict(adjacency=adjacency, window_lengths_s=lengths,
                null_threshold=_threshold(meta, "null_threshold", MAX_NULL_THRESHOLD), fps=fps,
                still_threshold=_threshold(meta, "still_threshold"), null_classes=_null_classes(meta, classes),
                serving=ServingSettings.from_json(meta.get("serving")))


def window_lengths(meta: dict) -> tuple[float, ...]:
    """The metadata's ``window_lengths_s``: a list of positive finite seconds."""
    lengths = meta["window_lengths_s"]
    if not isinstance(lengths, list) or not lengths or not all(_is_number(x) and x > 0 for x in lengths):
        raise ValueError(f"window_lengths_s is {lengths!r}; expected a list of positive finite seconds")
    return tuple(float(x) for x in lengths)


def featurizer_params(meta: dict) -> dict[str, Any]:
    """The metadata's ``featurizer_params``, each as the featurizer takes it (a whole number stored as 20.0 is
    20; ``layout``, the one it was configured with, is unused: the input layout is the bundle's); raises
    ``ValueError`` naming one it cannot take.

    The velocity span is at most the model's shortest window (the protocols use 0.2 to 0.33 s under windows
    of 1 to 3 s): a rate of change over more time than a decision sees is no frame feature, and each stream
    keeps the span's frames at the protocol's fastest rate (10^9 s could not be allocated).
    """
    params = meta["featurizer_params"]
    if not isinstance(params, dict):
        raise ValueError(f"featurizer_params is {params!r}; expected a JSON object")
    unknown = sorted(set(params) - set(FEATURIZER_PARAMS))
    if unknown:
        raise ValueError(f"featurizer_params has unknown parameters {unknown}; this tabow knows "
                         f"{list(FEATURIZER_PARAMS)}")
    out, where = dict(params), "featurizer_params."
    for key in ("velocity", "standardize", "acceleration"):
        if key in params and not isinstance(params[key], bool):
            raise ValueError(f"{where}{key} is {params[key]!r}; expected true or false")
    for key, least in (("n_components", 1), ("n_neighbors", 1), ("max_lpp_samples", 1), ("body_components", 0),
                       ("heading_components", 0)):
        if key in params:
            out[key] = _count(params, key, least, where=where)
    if params.get("random_state") is not None:
        out["random_state"] = _count(params, "random_state", 0, where=where)
    if "pca_energy" in params:
        out["pca_energy"] = _number(params, "pca_energy", 0.0, above=True, most=1.0, where=where)
    if "position_weight" in params:
        out["position_weight"] = _number(params, "position_weight", 0.0, above=True, where=where)
    if "velocity_span_s" in params:
        span, shortest = _number(params, "velocity_span_s", 0.0, where=where), min(window_lengths(meta))
        if span > shortest:
            raise ValueError(f"{where}velocity_span_s is {span:g} s, longer than the shortest window "
                             f"({shortest:g} s); expected at most that")
        out["velocity_span_s"] = span
    if params.get("acceleration") and not params.get("velocity"):
        raise ValueError(f"{where}acceleration is true without velocity, whose rate of change it is")
    return out


def _check_entries(meta: dict) -> None:
    """The metadata entries only the fitted estimators read: the training frames' count and the training
    summary (``extra``), which ``tabow serve`` never reads but the library and ``tabow eval --model`` do."""
    _count(meta, "n_fit_frames", 0, default=0)
    if not isinstance(meta.get("extra", {}), dict):
        raise ValueError(f"extra is {meta['extra']!r:.80}; expected a JSON object (the training summary)")


def _null_classes(meta: dict, classes: Sequence[str]) -> tuple[str, ...]:
    """The metadata's ``null_classes``: a list of names among ``classes`` (absent: none)."""
    value = meta.get("null_classes", [])
    if not isinstance(value, list) or not all(isinstance(name, str) for name in value):
        raise ValueError(f"null_classes is {value!r}; expected a list of class names")
    unknown = sorted(set(value) - {str(c) for c in classes})
    if unknown:
        raise ValueError(f"null_classes {unknown} are not classes of the model")
    return tuple(value)


def _number(meta: dict, key: str, least: float, *, above: bool = False, default: float | None = None,
            most: float = math.inf, where: str = "") -> float:
    """A finite number >= ``least`` (``above``: > ``least``) and <= ``most`` of the metadata (``where``: the
    object it is in, for the message); ``default`` when it is absent (None: required).  A bool is not a number
    here, though JSON and Python let it pass for one."""
    if key not in meta and default is not None:
        return default
    value = meta[key]
    if not (_is_number(value) and (value > least if above else value >= least) and value <= most):
        bound = f"{'>' if above else '>='} {least:g}" + (f" and <= {most:g}" if most < math.inf else "")
        raise ValueError(f"{where}{key} is {value!r}; expected a finite number {bound}")
    return float(value)


def _count(meta: dict, key: str, least: int, default: int | None = None, most: float = math.inf,
           where: str = "") -> int:
    """A whole number >= ``least`` and <= ``most`` of the metadata (``default`` when absent; None: required)."""
    if key not in meta and default is not None:
        return default
    value = meta[key]
    if not (_is_number(value) and float(value).is_integer() and least <= value <= most):
        bound = f">= {least}" if most == math.inf else f"from {least} to {most:,}"
        raise ValueError(f"{where}{key} is {value!r}; expected a whole number {bound}")
    return int(value)


def _is_number(value: Any) -> bool:
    """Whether a metadata value is a finite number (a JSON number, not a bool)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _threshold(meta: dict, key: str, most: float = math.inf) -> float | None:
    """An optional threshold of the metadata: None, or a finite number >= 0 and <= ``most``."""
    value = meta.get(key)
    if value is None:
        return None
    if not (_is_number(value) and 0 <= value <= most):
        bound = ">= 0" if most == math.inf else f"from 0 to {most:g}"
        raise ValueError(f"{key} is {value!r}; expected a finite number {bound} or null")
    return float(value)


def _expect(ok: bool, key: str, expected: str, got: tuple) -> None:
    if not ok:
        raise BundleError(f"array {key} has shape {got}, expected {expected}")
