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
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tabow.streamer.errors import FormatError
from tabow.streamer.layouts import get_layout, mapping
from tabow.streamer.npz import open_npz
from tabow.streamer.protocol import MAX_FPS

from .adjacency import ADJACENCIES
from .classifier import SparseCodeClassifier
from .retrieval import Library
from .serving import ServingSettings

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
    """Metadata and arrays of a bundle file, with format and version checked before anything else.

    Raises
    ------
    BundleError
        Naming the file and what is wrong with it.
    """
    try:
        with open_npz(path, BundleError) as data:
            if "metadata" not in data.files:
                raise BundleError("not a tabow model bundle (no metadata entry)", path)
            try:
                meta = json.loads(str(data["metadata"]))
            except json.JSONDecodeError as exc:
                raise BundleError(f"model bundle metadata is not JSON: {exc}", path) from exc
            except RecursionError as exc:
                raise BundleError("model bundle metadata nests too deep to be a bundle's", path) from exc
            if not isinstance(meta, dict) or meta.get("format") != FORMAT:
                raise BundleError(f"not a tabow model bundle (format {meta.get('format')!r})"
                                  if isinstance(meta, dict) else "metadata is not a JSON object", path)
            version = meta.get("format_version")
            if type(version) is not int or version != FORMAT_VERSION:
                raise BundleError(f"model format version {version!r}, this tabow reads version {FORMAT_VERSION}; "
                                  "retrain with `tabow train`", path)
            lacking = [k for k in _METADATA if k not in meta]
            if lacking:
                raise BundleError(f"model bundle metadata lacks {', '.join(lacking)}", path)
            missing = [k for k in _ARRAYS if k not in data.files]
            if missing:
                raise BundleError(f"model bundle lacks arrays {missing}", path)
            arrays = {k: data[k] for k in _ARRAYS}
            arrays.update({k: data[k] for k in OPTIONAL_SCHEMA if k in data.files})
    except BundleError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise BundleError(f"unreadable model bundle (truncated or not an .npz): {exc}", path) from exc
    for key, value in arrays.items():
        kinds, ndim = {**_SCHEMA, **OPTIONAL_SCHEMA}[key]
        if value.dtype.kind not in kinds or value.ndim != ndim:
            raise BundleError(f"array {key} is {value.ndim}-d {value.dtype}, expected {ndim}-d of kind {kinds!r}",
                              path)
        if value.dtype.kind == "f" and not np.all(np.isfinite(value)):
            raise BundleError(f"array {key} holds NaN or inf", path)
    return meta, arrays


def frame_model(meta: dict, a: dict[str, np.ndarray]) -> FrameModel:
    """The per-frame arrays of validated bundle contents, their shapes checked against each other."""
    layout = get_layout(meta["layout"])
    m = layout.n_joints * (layout.n_joints - 1) // 2
    components, centers = a["lpp.components"], a["codebook.centers"]
    n_words = _count(meta, "n_words", 1)
    _expect(components.ndim == 2 and components.shape[0] == m, "lpp.components", f"({m}, d)", components.shape)
    params = meta["featurizer_params"]
    if not isinstance(params, dict):
        raise ValueError(f"featurizer_params is {params!r}; expected a JSON object")
    mapping(meta["input_layout"], layout.name)  # frames of the input layout must reach the features' layout
    n_body, n_heading = _count(params, "body_components", 0, 0), _count(params, "heading_components", 0, 0)
    velocity, acceleration = bool(params.get("velocity")), bool(params.get("acceleration"))
    d = (components.shape[1] + n_body + n_heading) * (1 + velocity + (velocity and acceleration))
    for key in ("features.mean", "features.scale"):
        _expect(a[key].shape == (d,), key, f"({d},)", a[key].shape)
    if not (a["features.scale"] > 0).all():
        raise BundleError("array features.scale holds a scale that is not positive (each feature is divided by it)")
    _expect(centers.shape == (n_words, d), "codebook.centers", f"({n_words}, {d})", centers.shape)
    _expect(a["normalizer.bone_lengths"].shape == (layout.n_joints,), "normalizer.bone_lengths",
            f"({layout.n_joints},)", a["normalizer.bone_lengths"].shape)
    n_in = 3 * layout.n_joints
    for block, n in (("body", n_body), ("heading", n_heading)):
        if not n:
            continue
        missing = [k for k in OPTIONAL_SCHEMA if k.startswith(f"{block}.") and k not in a]
        if missing:
            raise BundleError(f"model bundle has {block}_components={n} but lacks arrays {missing}")
        mean, basis = a[f"{block}.mean"], a[f"{block}.components"]
        _expect(mean.shape == (n_in,), f"{block}.mean", f"({n_in},)", mean.shape)
        _expect(basis.shape == (n_in, n), f"{block}.components", f"({n_in}, {n})", basis.shape)
    return FrameModel(
        input_layout=str(meta["input_layout"]), layout=layout.name, bone_lengths=a["normalizer.bone_lengths"],
        lpp_mean=a["lpp.mean"], lpp_components=components, feature_mean=a["features.mean"],
        feature_scale=a["features.scale"], velocity=velocity, centers=centers,
        body_components=n_body, velocity_span_s=_number(params, "velocity_span_s", 0.0, default=0.0),
        heading_components=n_heading, acceleration=acceleration,
        body_mean=a["body.mean"] if n_body else None, body_basis=a["body.components"] if n_body else None,
        heading_mean=a["heading.mean"] if n_heading else None,
        heading_basis=a["heading.components"] if n_heading else None,
    )


def classifier_and_library(meta: dict, a: dict[str, np.ndarray]) -> tuple[SparseCodeClassifier, Library]:
    """The sparse-code classifier and the retrieval library of validated bundle contents."""
    n_words = _count(meta, "n_words", 1)
    dictionary = a["classifier.dictionary"]
    _expect(dictionary.ndim == 2 and dictionary.shape[0] == 3 * n_words, "classifier.dictionary",
            f"({3 * n_words}, K)", dictionary.shape)
    vectors = a["library.vectors"]
    _expect(vectors.ndim == 2 and vectors.shape[1] == 3 * n_words, "library.vectors", f"(n, {3 * n_words})",
            vectors.shape)
    classifier = SparseCodeClassifier(
        dictionary=dictionary, atom_classes=a["classifier.atom_classes"],
        class_mean_codes=a["classifier.class_mean_codes"], classes=a["classifier.classes"],
        tau=_number(meta, "tau", 0.0, above=True), omega=_number(meta, "omega", 0.0),
        input_power=_number(meta, "input_power", 0.0, above=True, default=1.0),
        max_iter=_count(meta, "code_max_iter", 1, default=SparseCodeClassifier.max_iter),
        tol=_number(meta, "code_tol", 0.0, default=SparseCodeClassifier.tol),
    )
    library = Library(vectors=vectors, clip_ids=a["library.clip_ids"], labels=a["library.labels"])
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
        classifier, library = classifier_and_library(meta, arrays)
        settings = stream_settings(meta, classifier.classes)
        return build(BundleParts(meta, arrays, frame_model(meta, arrays), classifier, library, settings))
    except BundleError as exc:
        if exc.path is None:  # the part checks know the arrays, not the file
            raise BundleError(exc.reason, path) from exc
        raise
    except (KeyError, TypeError, ValueError) as exc:
        detail = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc  # str(KeyError) quotes itself
        raise BundleError(f"inconsistent model bundle: {detail}", path) from exc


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
    lengths = meta["window_lengths_s"]
    if not isinstance(lengths, list) or not lengths or not all(_is_number(x) and x > 0 for x in lengths):
        raise ValueError(f"window_lengths_s is {lengths!r}; expected a list of positive finite seconds")
    fps = _number(meta, "fps", 0.0, above=True)
    if fps > MAX_FPS:
        raise ValueError(f"fps is {fps!r}; expected at most {MAX_FPS:g}, the most a frame may state")
    return dict(adjacency=adjacency, window_lengths_s=tuple(float(x) for x in lengths),
                null_threshold=_threshold(meta, "null_threshold"), fps=fps,
                still_threshold=_threshold(meta, "still_threshold"), null_classes=_null_classes(meta, classes),
                serving=ServingSettings.from_json(meta.get("serving")))


def _null_classes(meta: dict, classes: Sequence[str]) -> tuple[str, ...]:
    """The metadata's ``null_classes``: a list of names among ``classes`` (absent: none)."""
    value = meta.get("null_classes", [])
    if not isinstance(value, list) or not all(isinstance(name, str) for name in value):
        raise ValueError(f"null_classes is {value!r}; expected a list of class names")
    unknown = sorted(set(value) - {str(c) for c in classes})
    if unknown:
        raise ValueError(f"null_classes {unknown} are not classes of the model")
    return tuple(value)


def _number(meta: dict, key: str, least: float, *, above: bool = False, default: float | None = None) -> float:
    """A finite number >= ``least`` (``above``: > ``least``) of the metadata; ``default`` when it is absent
    (None: required).  A bool is not a number here, though JSON and Python let it pass for one."""
    if key not in meta and default is not None:
        return default
    value = meta[key]
    if not (_is_number(value) and (value > least if above else value >= least)):
        raise ValueError(f"{key} is {value!r}; expected a finite number {'>' if above else '>='} {least:g}")
    return float(value)


def _count(meta: dict, key: str, least: int, default: int | None = None) -> int:
    """A whole number >= ``least`` of the metadata (``default`` when absent; None: required)."""
    if key not in meta and default is not None:
        return default
    value = meta[key]
    if not (_is_number(value) and float(value).is_integer() and value >= least):
        raise ValueError(f"{key} is {value!r}; expected a whole number >= {least}")
    return int(value)


def _is_number(value: Any) -> bool:
    """Whether a metadata value is a finite number (a JSON number, not a bool)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _threshold(meta: dict, key: str) -> float | None:
    """An optional threshold of the metadata: None, or a finite number >= 0."""
    value = meta.get(key)
    if value is None:
        return None
    if not (_is_number(value) and value >= 0):
        raise ValueError(f"{key} is {value!r}; expected a finite number >= 0 or null")
    return float(value)


def _expect(ok: bool, key: str, expected: str, got: tuple) -> None:
    if not ok:
        raise BundleError(f"array {key} has shape {got}, expected {expected}")
