"""The model bundle: every learned array in one ``.npz`` plus JSON metadata.

The file is a plain NumPy archive read with ``allow_pickle=False``: arrays of
numbers and strings only, and a ``metadata`` entry holding a JSON document
(format name and version, layout, every parameter, training summary).
Loading checks the format and version first, then every array's presence,
dtype, shape and finiteness against the others, so a truncated, tampered or
foreign file is refused with a message saying which part is wrong.
"""

from __future__ import annotations

import json
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tabow.streamer.errors import FormatError
from tabow.streamer.layouts import get_layout

from .classifier import SparseCodeClassifier
from .codebook import Codebook
from .frames import FrameFeaturizer
from .lpp import LocalityPreservingProjection
from .normalization import BoneLengthNormalizer
from .retrieval import Library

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
# Present only when the featurizer's body-frame block is on (older bundles never have them).
_OPTIONAL_SCHEMA = {"body.mean": ("f", 1), "body.components": ("f", 2)}


class BundleError(FormatError):
    """A model file that cannot be used: wrong format or version, missing or inconsistent arrays."""


@dataclass
class ModelBundle:
    """Everything the online engine needs, as learned offline.

    Attributes
    ----------
    featurizer : FrameFeaturizer
        Fitted per-frame pipeline (input layout → d features).
    codebook : Codebook
        w centres in feature space.
    classifier : SparseCodeClassifier
        DNP-DL dictionary over TA-BoW vectors (3w dims) and the eq. 24–26 scorer.
    library : Library
        Whole-clip TA-BoW vectors for χ² retrieval.
    adjacency : str
        TA-BoW adjacency mode the vectors were built with.
    window_lengths_s : tuple of float
        Window lengths (seconds) the dictionary was trained on.
    null_threshold : float or None
        Rejection-score threshold below which a decision is "no action".
    fps : float
        Median frame rate of the training clips.
    metadata : dict
        Parameters, timings and training-data summary (JSON-serialisable).
    """

    featurizer: FrameFeaturizer
    codebook: Codebook
    classifier: SparseCodeClassifier
    library: Library
    adjacency: str = "run"
    window_lengths_s: tuple[float, ...] = (1.0, 2.0, 3.0)
    null_threshold: float | None = None
    fps: float = 30.0
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def n_words(self) -> int:
        return int(self.codebook.cluster_centers_.shape[0])

    @property
    def classes(self) -> np.ndarray:
        return self.classifier.classes

    @property
    def input_layout(self) -> str:
        return self.featurizer.input_layout_

    def save(self, path: str | Path) -> Path:
        """Write the bundle; returns the path written (``.npz`` appended when missing)."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        f, clf = self.featurizer, self.classifier
        body = {"body.mean": f.body_mean_, "body.components": f.body_components_} if f.body_components else {}
        meta = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "input_layout": f.input_layout_,
            "layout": f.layout_,
            "featurizer_params": f.get_params(),
            "n_fit_frames": int(f.n_fit_frames_),
            "n_words": self.n_words,
            "adjacency": self.adjacency,
            "window_lengths_s": list(self.window_lengths_s),
            "null_threshold": self.null_threshold,
            "fps": self.fps,
            "tau": clf.tau,
            "omega": clf.omega,
            "input_power": clf.input_power,
            "extra": self.metadata,
        }
        np.savez_compressed(
            path,
            metadata=np.str_(json.dumps(meta)),
            **{
                "normalizer.bone_lengths": f.normalizer_.bone_lengths_,
                "lpp.mean": f.lpp_.mean_,
                "lpp.components": f.lpp_.components_,
                "features.mean": f.feature_mean_,
                "features.scale": f.feature_scale_,
                "codebook.centers": self.codebook.cluster_centers_,
                "classifier.dictionary": clf.dictionary,
                "classifier.atom_classes": clf.atom_classes.astype(np.int64),
                "classifier.class_mean_codes": clf.class_mean_codes,
                "classifier.classes": np.asarray(clf.classes, dtype=str),
                "library.vectors": self.library.vectors,
                "library.clip_ids": self.library.clip_ids,
                "library.labels": self.library.labels,
                **body,
            },
        )
        return path

    @classmethod
    def load(cls, path: str | Path) -> "ModelBundle":
        """Read and validate a bundle; raises :class:`BundleError` naming the file and the problem."""
        path = Path(path)
        meta, arrays = _read(path)
        try:
            return _build(meta, arrays)
        except BundleError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise BundleError(f"inconsistent model bundle: {exc}", path) from exc


def _read(path: Path) -> tuple[dict, dict[str, np.ndarray]]:
    """Metadata and arrays of a bundle file, with format and version checked before anything else."""
    try:
        with np.load(path, allow_pickle=False) as data:
            if "metadata" not in data.files:
                raise BundleError("not a tabow model bundle (no metadata entry)", path)
            meta = json.loads(str(data["metadata"]))
            if not isinstance(meta, dict) or meta.get("format") != FORMAT:
                raise BundleError(f"not a tabow model bundle (format {meta.get('format')!r})"
                                  if isinstance(meta, dict) else "metadata is not a JSON object", path)
            version = meta.get("format_version")
            if version != FORMAT_VERSION:
                raise BundleError(f"model format version {version!r}, this tabow reads version {FORMAT_VERSION}; "
                                  "retrain with `tabow train`", path)
            missing = [k for k in _ARRAYS if k not in data.files]
            if missing:
                raise BundleError(f"model bundle lacks arrays {missing}", path)
            arrays = {k: data[k] for k in _ARRAYS}
            arrays.update({k: data[k] for k in _OPTIONAL_SCHEMA if k in data.files})
    except BundleError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error, json.JSONDecodeError) as exc:
        raise BundleError(f"unreadable model bundle (truncated or not an .npz): {exc}", path) from exc
    for key, value in arrays.items():
        kinds, ndim = {**_SCHEMA, **_OPTIONAL_SCHEMA}[key]
        if value.dtype.kind not in kinds or value.ndim != ndim:
            raise BundleError(f"array {key} is {value.ndim}-d {value.dtype}, expected {ndim}-d of kind {kinds!r}",
                              path)
        if value.dtype.kind == "f" and not np.all(np.isfinite(value)):
            raise BundleError(f"array {key} holds NaN or inf", path)
    return meta, arrays


def _build(meta: dict, a: dict[str, np.ndarray]) -> ModelBundle:
    """Rebuild the fitted components from validated arrays, checking their shapes against each other."""
    layout = get_layout(meta["layout"])
    m = layout.n_joints * (layout.n_joints - 1) // 2
    components, centers = a["lpp.components"], a["codebook.centers"]
    n_words = int(meta["n_words"])
    _expect(components.ndim == 2 and components.shape[0] == m, "lpp.components", f"({m}, d)", components.shape)
    params = dict(meta["featurizer_params"])
    params.pop("layout", None)
    n_body = int(params.get("body_components", 0))
    d = (components.shape[1] + n_body) * (2 if params.get("velocity") else 1)
    for key in ("features.mean", "features.scale"):
        _expect(a[key].shape == (d,), key, f"({d},)", a[key].shape)
    _expect(centers.shape == (n_words, d), "codebook.centers", f"({n_words}, {d})", centers.shape)
    dictionary = a["classifier.dictionary"]
    _expect(dictionary.ndim == 2 and dictionary.shape[0] == 3 * n_words, "classifier.dictionary",
            f"({3 * n_words}, K)", dictionary.shape)
    vectors = a["library.vectors"]
    _expect(vectors.ndim == 2 and vectors.shape[1] == 3 * n_words, "library.vectors", f"(n, {3 * n_words})",
            vectors.shape)
    normalizer = BoneLengthNormalizer.from_bone_lengths(layout.name, a["normalizer.bone_lengths"],
                                                        int(meta.get("n_fit_frames", 0)))
    lpp = LocalityPreservingProjection.from_projection(
        a["lpp.mean"], components, n_components=params.get("n_components"),
        n_neighbors=params.get("n_neighbors", 30), pca_energy=params.get("pca_energy", 0.99),
    )
    body = None
    if n_body:
        missing = [k for k in _OPTIONAL_SCHEMA if k not in a]
        if missing:
            raise BundleError(f"model bundle has body_components={n_body} but lacks arrays {missing}")
        body = (a["body.mean"], a["body.components"])
    featurizer = FrameFeaturizer.from_parts(meta["input_layout"], normalizer, lpp, int(meta.get("n_fit_frames", 0)),
                                            a["features.mean"], a["features.scale"], body_projection=body, **params)
    classifier = SparseCodeClassifier(
        dictionary=dictionary, atom_classes=a["classifier.atom_classes"],
        class_mean_codes=a["classifier.class_mean_codes"], classes=a["classifier.classes"],
        tau=float(meta["tau"]), omega=float(meta["omega"]), input_power=float(meta.get("input_power", 1.0)),
    )
    library = Library(vectors=vectors, clip_ids=a["library.clip_ids"], labels=a["library.labels"])
    threshold = meta.get("null_threshold")
    return ModelBundle(
        featurizer=featurizer, codebook=Codebook.from_centers(centers), classifier=classifier, library=library,
        adjacency=str(meta["adjacency"]), window_lengths_s=tuple(float(x) for x in meta["window_lengths_s"]),
        null_threshold=None if threshold is None else float(threshold), fps=float(meta["fps"]),
        metadata=dict(meta.get("extra", {})),
    )


def _expect(ok: bool, key: str, expected: str, got: tuple) -> None:
    if not ok:
        raise BundleError(f"array {key} has shape {got}, expected {expected}")
