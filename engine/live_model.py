"""What the live engine needs of a model bundle, loadable without the fitted estimators.

``tabow serve`` loads its model this way: the file is read and validated by
:mod:`tabow.models.bundle_file` exactly as :meth:`ModelBundle.load` does, but
no scikit-learn estimator is rebuilt (importing scikit-learn was half of a
restarted server's start-up).  :class:`~tabow.engine.recognizer.Engine` takes
either this or a :class:`~tabow.models.bundle.ModelBundle`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tabow.models.bundle_file import FrameModel, read_parts
from tabow.models.classifier import SparseCodeClassifier
from tabow.models.retrieval import Library
from tabow.models.serving import ServingSettings


@dataclass(frozen=True)
class LiveModel:
    """A model for the live engine: per-frame arrays, classifier, library and stream settings.

    Attributes
    ----------
    frame : FrameModel
    classifier : SparseCodeClassifier
    library : Library
    adjacency : str
    window_lengths_s : tuple of float
    null_threshold : float or None
    fps : float
    still_threshold : float or None
    null_classes : tuple of str
    serving : ServingSettings
        As in :class:`~tabow.models.bundle.ModelBundle`.
    """

    frame: FrameModel
    classifier: SparseCodeClassifier
    library: Library
    adjacency: str
    window_lengths_s: tuple[float, ...]
    null_threshold: float | None
    fps: float
    still_threshold: float | None = None
    null_classes: tuple[str, ...] = ()
    serving: ServingSettings = ServingSettings()

    @classmethod
    def load(cls, path: str | Path) -> "LiveModel":
        """Read and validate a bundle file; raises ``BundleError`` naming the file and the problem."""
        return read_parts(Path(path), lambda p: cls(p.frame, p.classifier, p.library, **p.settings))

    @classmethod
    def from_bundle(cls, bundle: Any) -> "LiveModel":
        """The live parts of a :class:`~tabow.models.bundle.ModelBundle`."""
        return cls(bundle.frame_model(), bundle.classifier, bundle.library, bundle.adjacency,
                   tuple(bundle.window_lengths_s), bundle.null_threshold, bundle.fps, bundle.still_threshold,
                   tuple(bundle.null_classes), bundle.serving)

    def frame_model(self) -> FrameModel:
        return self.frame

    @property
    def input_layout(self) -> str:
        return self.frame.input_layout

    @property
    def n_words(self) -> int:
        return self.frame.n_words

    @property
    def classes(self) -> np.ndarray:
        return self.classifier.classes
