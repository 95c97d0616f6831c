"""The model bundle: every learned array in one ``.npz`` plus JSON metadata, as fitted estimators.

Saving writes the file format of :mod:`.bundle_file`; loading reads and
validates it there, then rebuilds the fitted featurizer and codebook, so a
truncated, tampered or foreign file is refused with a message saying which
part is wrong.  The live engine can load the same file without the estimators
(:class:`tabow.engine.live_model.LiveModel`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tabow.streamer.npz import write_npz

from .bundle_file import FORMAT, FORMAT_VERSION, BundleError, BundleParts, FrameModel, featurizer_params, read_parts
from .classifier import SparseCodeClassifier
from .codebook import Codebook
from .frames import FrameFeaturizer
from .lpp import LocalityPreservingProjection
from .normalization import BoneLengthNormalizer
from .retrieval import Library
from .serving import ServingSettings

# BundleError is raised by the file format module and re-exported here, where callers load bundles.
__all__ = ["FORMAT", "FORMAT_VERSION", "BundleError", "ModelBundle"]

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
    still_threshold : float or None
        Pose spread (metres, :mod:`tabow.engine.stillness`) of the shortest window below which a
        decision is "no action": the body is still.  None: never.
    fps : float
        Median frame rate of the training clips.
    null_classes : tuple of str
        Classes the classifier tells from the actions but that are no action themselves (MSRC-12's
        background between gestures): a decision naming one has no raw label, as a rejected one.
    serving : ServingSettings
        The engine options the model is served with unless the command line says otherwise (those its
        protocol measured it with; none: the engine's defaults).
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
    still_threshold: float | None = None
    null_classes: tuple[str, ...] = ()
    serving: ServingSettings = ServingSettings()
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

    def frame_model(self) -> FrameModel:
        """The arrays of the per-frame pipeline, for the engine's compiled frame path."""
        return FrameModel.of(self.featurizer, self.codebook)

    def save(self, path: str | Path) -> Path:
        """Write the bundle; returns the path written (``.npz`` appended when missing)."""
        f, clf = self.featurizer, self.classifier
        blocks = {f"{block}.{part}": getattr(f, f"{block}_{part}_") for block, n in
                  (("body", f.body_components), ("heading", f.heading_components)) if n
                  for part in ("mean", "components")}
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
            "still_threshold": self.still_threshold,
            "null_classes": list(self.null_classes),
            "serving": self.serving.to_json(),
            "fps": self.fps,
            "tau": clf.tau,
            "omega": clf.omega,
            "input_power": clf.input_power,
            # The exact solve's budget (code_iter None at serving); files before it load with the defaults.
            "code_max_iter": clf.max_iter,
            "code_tol": clf.tol,
            "extra": self.metadata,
        }
        # Written whole or not at all: a `tabow serve` reloading this file never reads it half-written.
        return write_npz(
            path,
            {
                "metadata": np.str_(json.dumps(meta)),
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
                **blocks,
            },
        )

    @classmethod
    def load(cls, path: str | Path) -> "ModelBundle":
        """Read and validate a bundle; raises :class:`BundleError` naming the file and the problem."""
        return read_parts(Path(path), _build)


def _build(parts: BundleParts) -> ModelBundle:
    """Rebuild the fitted estimators from a bundle file's validated parts."""
    meta, frame = parts.meta, parts.frame
    # Checked by read_parts, as every consumer of the file checks them: known parameters, each as the
    # featurizer takes it, a whole number of fitted frames, a training summary that is an object.
    params = featurizer_params(meta)
    params.pop("layout", None)
    n_fit_frames = int(meta.get("n_fit_frames", 0))
    normalizer = BoneLengthNormalizer.from_bone_lengths(frame.layout, frame.bone_lengths, n_fit_frames)
    lpp = LocalityPreservingProjection.from_projection(
        frame.lpp_mean, frame.lpp_components, n_components=params.get("n_components"),
        n_neighbors=params.get("n_neighbors", 30), pca_energy=params.get("pca_energy", 0.99),
    )
    body = (frame.body_mean, frame.body_basis) if frame.body_components else None
    heading = (frame.heading_mean, frame.heading_basis) if frame.heading_components else None
    featurizer = FrameFeaturizer.from_parts(frame.input_layout, normalizer, lpp, n_fit_frames,
                                            frame.feature_mean, frame.feature_scale, body_projection=body,
                                            heading_projection=heading, **params)
    return ModelBundle(featurizer=featurizer, codebook=Codebook.from_centers(frame.centers),
                       classifier=parts.classifier, library=parts.library, metadata=dict(meta.get("extra", {})),
                       **parts.settings)
