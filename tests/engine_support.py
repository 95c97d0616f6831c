"""A small trained model for the engine's tests, built from the real model classes on generated motion."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from tabow.models.bundle import ModelBundle
from tabow.models.codebook import Codebook
from tabow.models.dictionary import DNPDL
from tabow.models.encoding import encode_codewords
from tabow.models.frames import FrameFeaturizer
from tabow.models.retrieval import Library
from tabow.streamer.generated import MotionGenerator

FPS = 30.0
WINDOW_S = (1.0, 2.0)
ACTIONS = ("wave-right", "squat", "punch")


def _window_codewords(codes: np.ndarray, length: int, step: int) -> list[np.ndarray]:
    if len(codes) <= length:
        return [codes]
    return [codes[s:s + length] for s in range(0, len(codes) - length + 1, step)]


@lru_cache(maxsize=None)
def small_bundle(null_threshold: float | None = None, body_components: int = 0,
                 velocity_span_s: float = 0.0) -> ModelBundle:
    """Featurizer, codebook, DNP-DL classifier and library trained on generated kinect-v1 clips.

    ``body_components`` and ``velocity_span_s`` turn on the featurizer's options beyond
    the paper (with velocity and standardisation, which the body block is meant with).
    """
    generator = MotionGenerator("kinect-v1", fps=FPS, seed=3)
    clips = [generator.clip(a, subject=f"s{i % 3 + 1}") for a in ACTIONS for i in range(4)]
    beyond = dict(body_components=body_components, velocity_span_s=velocity_span_s, velocity=True,
                  standardize=True) if body_components or velocity_span_s else {}
    featurizer = FrameFeaturizer(n_components=10, max_lpp_samples=1500, **beyond).fit(clips)
    features = featurizer.transform(clips)
    codebook = Codebook(n_words=16, n_init=2).fit(np.concatenate(features))
    codes = [codebook.predict(f) for f in features]
    # Streaming training data: windows cut at the engine's window lengths, not only whole clips.
    windows, labels = [], []
    for clip, c in zip(clips, codes):
        for seconds in WINDOW_S:
            cut = _window_codewords(c, round(seconds * FPS), step=10)
            windows += cut
            labels += [clip.label] * len(cut)
    H = encode_codewords(windows, codebook.n_words)
    dnpdl = DNPDL(n_atoms=6, max_iter=5, code_iter=200).fit(H, np.asarray(labels))
    library = Library(
        encode_codewords(codes, codebook.n_words),
        np.asarray([f"{c.label}-{i}" for i, c in enumerate(clips)]),
        np.asarray([c.label for c in clips]),
    )
    return ModelBundle(
        featurizer=featurizer,
        codebook=codebook,
        classifier=dnpdl.classifier_,
        library=library,
        adjacency="run",
        window_lengths_s=WINDOW_S,
        null_threshold=null_threshold,
        fps=FPS,
        metadata={"source": "tests/engine_support.py"},
    )


def generated_stream(seed: int = 11, actions=("squat", "wave-right", "punch")):
    """A continuous generated kinect-v1 recording with per-frame labels."""
    return MotionGenerator("kinect-v1", fps=FPS, seed=seed).stream(list(actions), idle_s=(1.0, 1.5))
