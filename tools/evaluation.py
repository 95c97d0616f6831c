"""Clip-level evaluation: the paper's classifiers side by side on one set of splits.

For every split and every frame-feature variant of the grid (body-frame block
on or off, velocity span) the frame featurizer (normalise → distances → LPP)
is fitted once on the training clips; for every codebook size in the grid a
codebook is fitted on the training frames and every clip is encoded as BoW and
TA-BoW (for each number of codebooks in its grid, the encodings over that many
k-means seeds side by side; with the pyramid grid, also with each half's; with
the codebook-blocks grid, also with one codebook per group of feature columns).
Each method's hyper-parameters (feature variant, codebook size, pyramid, codebook
blocks, number of codebooks, SVM C or DNP-DL τ and ω)
are chosen together by stratified cross-validation inside the training split
only, then the method is refitted on the whole training split
and scored on the test split.  The featurizer and codebook of a grid point are
fitted on all training clips (they are unsupervised and never see test data)
rather than once per fold, which keeps the grid affordable; ``cv_refit`` fits
them inside each validation fold instead, on its training part only, as the
test split's are fitted without the test subjects.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from sklearn.base import clone
from sklearn.model_selection import StratifiedGroupKFold, StratifiedKFold
from sklearn.neighbors import KNeighborsClassifier
from sklearn.svm import SVC

from tabow.models.baselines import DTWNearestNeighbor, HistogramIntersectionSVC
from tabow.models.codebook import Codebook
from tabow.models.dictionary import DNPDL
from tabow.models.encoding import encode_codewords
from tabow.models.frames import COLUMN_GROUPINGS, FrameFeaturizer
from tabow.models.retrieval import average_precision, chi2_distances
from tabow.streamer.clip import Clip

from .augmentation import with_augmented_training
from .protocols import Split
from .workers import one_thread, shared_map

log = logging.getLogger(__name__)

ENCODINGS = ("bow", "ta-bow")
CLASSIFIERS = ("1nn-euclidean", "1nn-cosine", "svm-linear", "svm-hik", "dnp-dl")
METHODS = tuple(f"{e}+{c}" for e in ENCODINGS for c in CLASSIFIERS) + ("dtw-1nn", "ddtw-1nn")
PAPER_METHOD = "ta-bow+dnp-dl"
# EvalConfig.codebook_blocks_grid: one codebook over the whole frame vector, or one per column group
# (FrameFeaturizer.column_groups).
CODEBOOK_BLOCKS = ("off", *COLUMN_GROUPINGS)


@dataclass
class EvalConfig:
    """Everything an evaluation run is parameterised by (all of it lands in the JSON)."""

    word_grid: tuple[int, ...] = (32, 64, 128)
    svm_c_grid: tuple[float, ...] = (1.0, 10.0, 100.0)
    dnpdl_tau_grid: tuple[float, ...] = (0.001, 0.01, 0.03, 0.1, 0.3)
    # DNP-DL ω: the paper's 0.05 first (ties keep it), then the class residual alone.
    dnpdl_omega_grid: tuple[float, ...] = (0.05, 0.0)
    # Frame-feature variants, every combination cross-validated (FrameFeaturizer.body_components and
    # velocity_span_s); the first combination also feeds the DTW baselines, which have no validation.
    body_components_grid: tuple[int, ...] = (0, 8)
    velocity_span_grid: tuple[float, ...] = (0.0, 0.2)
    # Further FrameFeaturizer parameters every variant shares, not cross-validated (off by default):
    # heading_components, acceleration, position_weight.
    frame_options: dict = field(default_factory=dict)
    cv_folds: int = 3
    # Partitions of the training split into cv_folds, each distinct, whose folds all validate every
    # candidate: one partition of five subjects into three folds scores each candidate on few clips, so
    # choosing one of hundreds is noisy; more partitions average that noise down at that many times the
    # validation fits.
    cv_repeats: int = 1
    cv_by_subject: bool = True
    # Each method's candidate chosen once for the whole run, by its validation accuracy averaged over every
    # split (True), instead of per split (False).  MSR-Action3D's AS1-AS3 validate on the same five
    # subjects' clips of three action sets: choosing one of hundreds of candidates per set on about a
    # hundred validation clips is noisy, and one choice over all three sees three times the clips.
    shared_choice: bool = False
    # How a method's candidate is chosen on the validation folds: "accuracy", the best validation accuracy,
    # of equals the first in grid order (the simpler features, fewer words, the paper's omega);
    # "accuracy-margin", of equals the one whose validation clips the classifier separates most (the mean
    # signed margin of each clip's true class over the best other, from the class scores); "margin", the
    # largest such mean margin.  Accuracy over about a hundred validation clips moves in steps of a clip,
    # so candidates tie at the top; the margin moves with every clip's scores, but it does not compare
    # across encodings (coarser ones separate clips by larger margins, right or wrong).  On MSR-Action3D's
    # AS sets ta-bow+dnp-dl read 90.9 % with "accuracy-margin" against 90.6 % (one clip; 90.2 against
    # 90.1 % over three seeds) and 86.0 % with "margin" (README).  Classifiers without class scores (1-NN)
    # choose by accuracy, of equals the first.
    selection: str = "accuracy"
    # Fit the featurizer and codebooks once per validation fold on its training part (True), so a fold's
    # subjects are as unseen as the test subjects, or once on the whole training split (False, cheaper:
    # the features of a split are prepared once instead of cv_folds + 1 times).
    cv_refit: bool = False
    n_components: int = 20
    velocity: bool = True
    standardize: bool = True
    adjacency: str = "run"
    max_lpp_samples: int = 6000
    dtw_fps: float = 15.0
    dtw_window: int | None = None
    dnpdl_input_power: float = 0.5
    # Clip vectors of the whole clip alone (False) or with each half (True, a temporal pyramid), each
    # value cross-validated.
    pyramid_grid: tuple[bool, ...] = (False,)
    # One codebook over the whole frame vector ("off"), or one per group of columns ("feature": per
    # block, "derivative": per derivative order; FrameFeaturizer.column_groups), each value
    # cross-validated.  A codebook of w words spread over ~60 dimensions is coarse in each; per-group
    # codebooks of w words each resolve every group more finely.  Offline only: a model bundle (tabow
    # train, the live engine) holds one codebook, and TrainConfig has no such option.
    codebook_blocks_grid: tuple[str, ...] = ("off",)
    mirror_train: bool = False
    # Copies of every training clip at these speeds (tools.augmentation.resample_speed); none by default.
    speed_factors: tuple[float, ...] = ()
    # Numbers of k-means codebooks (seeds random_state, random_state + 1, …) whose encodings are concatenated,
    # each value cross-validated.  The n-codebook encoding holds the first n codebooks of the largest, so a
    # grid costs what its largest value costs.
    codebooks_grid: tuple[int, ...] = (1,)
    # Weight each clip-vector dimension by its inverse document frequency over the training clips
    # (log((1 + n) / (1 + df)) + 1), each vector then summing to 1 again: words that nearly every clip
    # holds, such as a standing pose, weigh less than those that tell classes apart.
    idf: bool = False
    dnpdl: dict = field(default_factory=dict)
    random_state: int = 0
    # Processes for a split's k-means fits and validation candidates (tools.workers).  Inside evaluate()
    # every process, this one included, runs on one BLAS and one OpenMP thread, so the figures depend on
    # neither this number nor the machine's cores.
    workers: int = 2

    def feature_variants(self) -> list[dict]:
        """The frame-feature grid: FrameFeaturizer parameters of each variant, plainest first.

        Ties in cross-validation go to the earlier variant, so the plain features win unless beaten.
        """
        return [{**self.frame_options, "body_components": b, "velocity_span_s": v}
                for b in self.body_components_grid for v in self.velocity_span_grid]


@dataclass
class MethodRun:
    """One method on one split.

    ``map`` and ``precision_at_10`` rank the training library for each test clip as the method does
    (:func:`_retrieval_scores`): for the codebook methods led by the classifier's classes, so they track its
    accuracy; ``map_chi2_unguided`` (codebook methods only, None for DTW, whose ``map`` is unguided already) is
    the mAP of the same vectors ranked by χ² alone.
    """

    method: str
    subset: str
    seed: int | None
    accuracy: float
    map: float
    precision_at_10: float
    fit_s: float
    predict_s: float
    params: dict
    y_true: list[str]
    y_pred: list[str]
    pr_curve: tuple[np.ndarray, np.ndarray] | None = None
    map_chi2_unguided: float | None = None


def make_classifier(name: str, config: EvalConfig, **params):
    """A fresh (unfitted) classifier of the vector-input methods; ``params`` are SVM ``C`` or DNP-DL
    ``tau``/``omega``."""
    if name == "1nn-euclidean":
        return KNeighborsClassifier(n_neighbors=1)
    if name == "1nn-cosine":
        return KNeighborsClassifier(n_neighbors=1, metric="cosine", algorithm="brute")
    if name == "svm-linear":
        return SVC(kernel="linear", **params)
    if name == "svm-hik":
        return HistogramIntersectionSVC(**params)
    if name == "dnp-dl":
        return DNPDL(random_state=config.random_state,
                     **{"input_power": config.dnpdl_input_power, **config.dnpdl, **params})
    raise ValueError(f"unknown classifier {name!r}; known: {', '.join(CLASSIFIERS)}")


def decision_grid(name: str, config: EvalConfig) -> list[dict]:
    """The cross-validated parameters of classifier ``name``: SVM C, DNP-DL (τ, ω), none for 1-NN."""
    if name.startswith("svm"):
        return [{"C": c} for c in config.svm_c_grid]
    if name == "dnp-dl":
        return [{"tau": tau, "omega": omega} for tau in config.dnpdl_tau_grid for omega in config.dnpdl_omega_grid]
    return [{}]


def _cv_folds(y: np.ndarray, groups: np.ndarray, folds: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Stratified folds inside the training split, grouped by subject when there are two subjects or more.

    Grouping mirrors cross-subject testing: a validation fold never shares a
    performer with its training folds, so the chosen parameters are those that
    generalise to new people rather than those that fit the known ones.
    """
    counts = np.unique(y, return_counts=True)[1]
    n_splits = min(folds, int(np.min(counts)))
    n_groups = len(np.unique(groups))
    if n_groups >= 2:
        # More folds than subjects asked for: one fold per subject, never folds that mix subjects.  No more
        # than the largest class has clips, which scikit-learn refuses (every class of one clip: none).
        n_group_splits = min(folds, n_groups, int(np.max(counts)))
        if n_group_splits < 2:
            return []
        splitter = StratifiedGroupKFold(n_group_splits, shuffle=True, random_state=seed)
        return list(splitter.split(np.zeros(len(y)), y, groups))
    if n_splits < 2:
        return []
    return list(StratifiedKFold(n_splits, shuffle=True, random_state=seed).split(np.zeros(len(y)), y))


def grouping_as_run(clips: Sequence[Clip], splits: Sequence[Split], config: EvalConfig) -> EvalConfig:
    """``config`` as the report should record it: ``cv_by_subject`` False (and a warning) when a split trains
    on fewer than two subjects, whose validation folds :func:`_cv_folds` cannot group by subject and
    stratifies over that subject's clips instead (the folds themselves are left as they are)."""
    if not config.cv_by_subject:
        return config
    lone = [split.subset for split in splits if len({clips[i].subject for i in split.train}) < 2]
    if not lone:
        return config
    log.warning("split %s trains on one subject: its validation folds mix that subject's clips, not grouped by "
                "subject (cv_by_subject false), and read higher than a new performer would; give two or more "
                "training subjects to validate across people", ", ".join(dict.fromkeys(lone)))
    return replace(config, cv_by_subject=False)


def _repeated_cv_folds(y: np.ndarray, groups: np.ndarray, folds: int, repeats: int,
                       seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The folds of up to ``repeats`` distinct partitions (:func:`_cv_folds` at seeds ``seed``, ``seed`` + 1, …),
    the first partition's first; fewer when the subjects admit fewer."""
    partitions, chosen = set(), []
    for s in range(seed, seed + 20 * repeats):
        partition = _cv_folds(y, groups, folds, s)
        key = frozenset(frozenset(validation.tolist()) for _, validation in partition)
        if key not in partitions:
            partitions.add(key)
            chosen.extend(partition)
        if len(partitions) == repeats:
            break
    return chosen


def true_class_margins(scores: np.ndarray, y: np.ndarray, classes: np.ndarray) -> np.ndarray:
    """Signed margin of each row's true class over the best other class, in [-1, 1], shape (n,).

    ``scores`` (n, C) are class scores in the order of ``classes``, larger meaning more likely (DNP-DL's
    −residuals, an SVM's decision values); ``(s_true − s_other) / (|s_true| + |s_other|)``, positive when
    the row is classified right and 0 when the two tie.  A row of a class not in ``classes`` (a validation
    fold holding the class of one training subject alone) is −1: the model can never name it.
    """
    at = np.minimum(np.searchsorted(classes, y), len(classes) - 1)
    known = classes[at] == y
    true = np.where(known, at, 0)
    rows = np.arange(len(y))
    own = scores[rows, true]
    others = scores.copy()
    others[rows, true] = -np.inf
    other = others.max(axis=1)
    scale = np.abs(own) + np.abs(other)
    margins = np.divide(own - other, scale, out=np.zeros_like(own), where=scale > 0)
    margins[~known] = -1.0
    return margins


@dataclass
class Validation:
    """One candidate's mean validation accuracy and mean true-class margin (NaN without class scores)."""

    accuracy: float
    margin: float = float("nan")


def _validated(model, X: np.ndarray, y: np.ndarray, margins: bool) -> tuple[float, float]:
    """Accuracy and (with ``margins`` and class scores) mean true-class margin of fitted ``model`` on X; NaN
    margin for two classes, whose scores scikit-learn gives as one column."""
    wanted = margins and hasattr(model, "decision_function") and len(model.classes_) >= 3
    if wanted and hasattr(model, "residuals"):
        # DNP-DL decides by least residual: one coding of X gives both its predictions and its scores.
        scores = -model.residuals(X)
        predicted = model.classes_[np.argmax(scores, axis=1)]
    else:
        predicted = model.predict(X)
        scores = model.decision_function(X) if wanted else None
    accuracy = float(np.mean(predicted == y))
    if scores is None:
        return accuracy, float("nan")
    return accuracy, float(np.mean(true_class_margins(scores, y, model.classes_)))


def _cv_accuracy(estimator, views: Sequence[np.ndarray], y: np.ndarray, folds: list,
                 margins: bool = False) -> Validation:
    """Mean accuracy (and margin) over the given (train, validation) folds; ``views[k]`` (n, D) encodes the
    clips for fold k."""
    if not folds:
        return Validation(float("nan"))
    scores = [_validated(clone(estimator).fit(X[tr], y[tr]), X[va], y[va], margins)
              for X, (tr, va) in zip(views, folds)]
    return Validation(*np.mean(scores, axis=0).tolist())


def _cv_accuracies(name: str, config: EvalConfig, grid: Sequence[dict], views: Sequence[np.ndarray],
                   y: np.ndarray, folds: list) -> list[Validation]:
    """Mean validation accuracy (and margin, with a ``config.selection`` that uses it) of classifier ``name``
    at each parameter set of ``grid`` (:func:`decision_grid`).

    ``views[k]`` (n, D) are the training split's clip vectors that fold k trains and validates on (the same
    matrix for every fold unless the features are refitted per fold).  DNP-DL's τ and ω are decision
    parameters: its dictionary is learnt once per fold and every (τ, ω) decides over it
    (:meth:`DNPDL.with_decision`), the same predictions as a fit per value.
    """
    margins = config.selection != "accuracy"
    if name != "dnp-dl" or not folds:
        return [_cv_accuracy(make_classifier(name, config, **params), views, y, folds, margins) for params in grid]
    scores = np.zeros((len(grid), 2))
    for X, (tr, va) in zip(views, folds):
        model = make_classifier(name, config, **grid[0]).fit(X[tr], y[tr])
        for k, params in enumerate(grid):
            decider = model.with_decision(X[tr], y[tr], **params) if k else model
            scores[k] += _validated(decider, X[va], y[va], margins)
    return [Validation(*row) for row in (scores / len(folds)).tolist()]


@dataclass
class SplitData:
    """Frame features and encodings of one split, computed once and shared by all methods."""

    split: Split
    variant: dict
    labels: np.ndarray
    subjects: np.ndarray
    frames: list[np.ndarray]
    featurize_s: float
    augmented: np.ndarray
    # (kind, w, pyramid, codebook blocks, number of codebooks)
    encodings: dict[tuple[str, int, bool, str, int], np.ndarray] = field(default_factory=dict)
    encode_s: dict[int, float] = field(default_factory=dict)
    # The featurizer's LPP neighbourhood k, which no grid searches.
    lpp_n_neighbors: int | None = None

    @property
    def y_train(self) -> np.ndarray:
        return self.labels[list(self.split.train)]

    @property
    def y_test(self) -> np.ndarray:
        return self.labels[list(self.split.test)]


def encode_clips(codes: Sequence[np.ndarray], n_words: int, kind: str, adjacency: str, pyramid: bool) -> np.ndarray:
    """Clip vectors (n, D): the encoding of each whole sequence, or with ``pyramid`` [whole, first half, second half].

    Pyramid parts are each L1-normalised and the concatenation divided by 3, so it still sums to 1.
    """
    whole = encode_codewords(codes, n_words, kind=kind, adjacency=adjacency)
    if not pyramid:
        return whole
    halves = [encode_codewords([c[:len(c) // 2] for c in codes], n_words, kind=kind, adjacency=adjacency),
              encode_codewords([c[len(c) // 2:] for c in codes], n_words, kind=kind, adjacency=adjacency)]
    return np.hstack([whole, *halves]) / 3.0


def encode_channels(channels: Sequence[Sequence[np.ndarray]], n_words: int, kind: str, adjacency: str,
                    pyramid: bool) -> np.ndarray:
    """Clip vectors (n, D) of several codeword channels: each channel's :func:`encode_clips` side by side.

    ``channels[g][i]`` is clip i's codeword sequence over channel g's codebook.  The concatenation is
    divided by the number of channels, so a vector still sums to 1 and every channel weighs alike.
    """
    return np.hstack([encode_clips(codes, n_words, kind, adjacency, pyramid) for codes in channels]) / len(channels)


def idf_weighted(vectors: np.ndarray, train: Sequence[int]) -> np.ndarray:
    """Clip vectors (n, D) times each dimension's inverse document frequency over rows ``train``, rows
    rescaled to sum to 1."""
    df = np.count_nonzero(vectors[train] > 0, axis=0)
    weighted = vectors * (np.log((1.0 + len(train)) / (1.0 + df)) + 1.0)
    sums = weighted.sum(axis=1, keepdims=True)
    return weighted / np.where(sums > 0, sums, 1.0)


def _codeword_channels(train_frames: np.ndarray, frames: Sequence[np.ndarray], columns: list[np.ndarray],
                       n_words: int, random_state: int) -> list[list[np.ndarray]]:
    """Per column group, a codebook fitted on those columns of the training frames and every clip's codewords."""
    channels = []
    for cols in columns:
        codebook = Codebook(n_words=n_words, random_state=random_state).fit(train_frames[:, cols])
        channels.append([codebook.predict(f[:, cols]) for f in frames])
    return channels


def _timed_channels(shared: tuple, n_words: int, seed: int, blocks: str) -> tuple[list[list[np.ndarray]], float]:
    """:func:`_codeword_channels` of codebook blocks ``blocks`` at k-means seed ``seed`` (added to the
    evaluation's ``random_state``), and its time: one job of :func:`prepare_split`'s ``shared_map``."""
    train_frames, frames, columns, random_state = shared
    start = time.perf_counter()
    channels = _codeword_channels(train_frames, frames, columns[blocks], n_words, random_state + seed)
    return channels, time.perf_counter() - start


def _codebook_columns(featurizer: FrameFeaturizer, blocks: str) -> list[np.ndarray]:
    """The column groups of codebook-blocks value ``blocks``: all columns together for "off"."""
    if blocks not in CODEBOOK_BLOCKS:
        raise ValueError(f"codebook blocks {blocks!r}; known: {', '.join(CODEBOOK_BLOCKS)}")
    if blocks == "off":
        return [np.arange(featurizer.n_features_out)]
    return featurizer.column_groups(blocks)


def prepare_split(clips: Sequence[Clip], split: Split, config: EvalConfig, kinds: set[str],
                  n_original: int | None = None, variant: dict | None = None) -> SplitData:
    """Fit the featurizer of one feature variant on the training clips and encode every clip for every grid size.

    Clips from index ``n_original`` on are augmented copies (mirrored, resampled): they
    train but never validate.  ``variant`` holds FrameFeaturizer parameters
    (one of :meth:`EvalConfig.feature_variants`; None: the first).
    """
    variant = config.feature_variants()[0] if variant is None else variant
    start = time.perf_counter()
    train = [clips[i] for i in split.train]
    featurizer = FrameFeaturizer(
        train[0].layout, n_components=config.n_components, max_lpp_samples=config.max_lpp_samples,
        velocity=config.velocity, standardize=config.standardize, random_state=config.random_state, **variant,
    ).fit(train)
    frames = [featurizer.transform_clip(c) for c in clips]
    n_original = len(clips) if n_original is None else n_original
    data = SplitData(split, variant, np.asarray([c.label for c in clips]), np.asarray([c.subject for c in clips]),
                     frames, time.perf_counter() - start, np.arange(len(clips)) >= n_original,
                     lpp_n_neighbors=featurizer.n_neighbors)
    train_frames = np.concatenate([frames[i] for i in split.train])
    columns = {blocks: _codebook_columns(featurizer, blocks) for blocks in config.codebook_blocks_grid}
    # Several k-means seeds, their encodings side by side (divided by their number, so a vector still sums
    # to 1): a frame near a cell border falls in different words of different codebooks, which smooths
    # the sparse histograms of short clips.
    words = config.word_grid if kinds else ()
    fits = [(w, seed, blocks) for w in words for seed in range(max(config.codebooks_grid)) for blocks in columns]
    fitted = shared_map(_timed_channels, (train_frames, frames, columns, config.random_state), fits, config.workers)
    channels = {fit: result[0] for fit, result in zip(fits, fitted)}
    for w in words:
        start = time.perf_counter()
        keys = [(kind, w, pyramid, blocks) for kind in kinds for pyramid in config.pyramid_grid
                for blocks in config.codebook_blocks_grid]
        parts = {key: [encode_channels(channels[(w, seed, key[3])], w, key[0], config.adjacency, key[2])
                       for seed in range(max(config.codebooks_grid))] for key in keys}
        for key in keys:
            for n in config.codebooks_grid:
                vectors = np.hstack(parts[key][:n]) / n
                data.encodings[(*key, n)] = idf_weighted(vectors, list(split.train)) if config.idf else vectors
        # The k-means fits' own time, wherever they ran: what fitting this w costs on one core.
        kmeans_s = sum(seconds for (fit_w, _, _), (_, seconds) in zip(fits, fitted) if fit_w == w)
        data.encode_s[w] = time.perf_counter() - start + kmeans_s
    return data


def class_guided_ranking(class_order: np.ndarray, library_labels: np.ndarray, chi2: np.ndarray) -> np.ndarray:
    """Library order: clips of the best-ranked class first (each class by χ²), as the paper retrieves.

    Parameters
    ----------
    class_order : (C,) str, classes from most to least likely
    library_labels : (n,) str
    chi2 : (n,) χ² distances of the query to each library clip
    """
    rank_of = {label: r for r, label in enumerate(class_order)}
    class_rank = np.asarray([rank_of.get(label, len(rank_of)) for label in library_labels])
    return np.lexsort((chi2, class_rank))


def _retrieval_scores(
    test_vectors: np.ndarray, train_vectors: np.ndarray, y_test: np.ndarray, y_train: np.ndarray,
    class_orders: np.ndarray | None,
) -> tuple[float, float, tuple[np.ndarray, np.ndarray]]:
    """mAP, precision@10 and the mean precision-recall curve of test queries over the training library.

    With ``class_orders`` (per query, classes from most to least likely: :func:`_class_orders`) the library is
    ranked by :func:`class_guided_ranking`, every clip of the first class before any of the next (DESIGN §4
    step 10); without, by χ² alone.  Guided, a query the classifier names right ranks all its class first
    (average precision 1 whatever the χ² order), so mAP mostly follows accuracy.  Precision@10 is at most
    ``n / 10`` for a class of ``n < 10`` library clips.
    """
    aps, p10s = [], []
    recall_grid = np.linspace(0, 1, 21)
    precision_at_recall = []
    for q, h in enumerate(test_vectors):
        d = chi2_distances(h, train_vectors)
        order = np.argsort(d, kind="stable") if class_orders is None else class_guided_ranking(
            class_orders[q], y_train, d
        )
        relevant = y_train[order] == y_test[q]
        aps.append(average_precision(relevant))
        p10s.append(relevant[:10].mean())
        hits = np.cumsum(relevant)
        precision = hits / np.arange(1, len(relevant) + 1)
        recall = hits / max(1, relevant.sum())
        # Interpolated precision: the best precision at any recall at least r.
        interp = np.maximum.accumulate(precision[::-1])[::-1]
        precision_at_recall.append([interp[np.searchsorted(recall, r)] if r <= recall[-1] else 0.0
                                    for r in recall_grid])
    return float(np.mean(aps)), float(np.mean(p10s)), (recall_grid, np.mean(precision_at_recall, axis=0))


def _class_orders(model, X: np.ndarray) -> np.ndarray | None:
    """Classes from most to least likely per row, where the classifier ranks classes: a 1-NN classifier ranks
    only its predicted class (the other classes' clips follow by χ² alone), an SVM or DNP-DL every class by its
    scores."""
    if isinstance(model, KNeighborsClassifier):
        predicted = model.predict(X)
        return np.asarray([[p] for p in predicted])
    scores = model.decision_function(X)
    if scores.ndim == 1:  # binary SVC
        scores = np.stack([-scores, scores], axis=1)
    return model.classes_[np.argsort(-scores, axis=1)]


def split_folds(data: SplitData, config: EvalConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    """The (train, validation) folds of a prepared split's training clips, indices into them; augmented
    copies never validate."""
    train = list(data.split.train)
    augmented = data.augmented[train]
    # The copies follow the originals, one block of them per augmentation in the originals' order
    # (augmentation.with_augmented_training): each takes its original's group, or with one group per clip a
    # validation clip's mirrored copy trained beside it.
    n_original = int((~augmented).sum())
    if augmented[:n_original].any():
        raise ValueError("augmented copies must follow the original training clips")
    copies_of = np.arange(len(train)) % max(n_original, 1)
    groups = data.subjects[train] if config.cv_by_subject else copies_of
    if augmented.any() and len(np.unique(groups)) < 2:
        groups = copies_of  # one subject: its folds are not grouped at all, and must still keep copies together
    return [(tr, va[~augmented[va]])
            for tr, va in _repeated_cv_folds(data.y_train, groups, config.cv_folds, config.cv_repeats,
                                             config.random_state)]


def prepare_folds(clips: Sequence[Clip], split: Split, config: EvalConfig, kinds: set[str],
                  first: SplitData) -> list[list[SplitData]]:
    """Per validation fold of ``split``, per feature variant: its training clips prepared by featurizer and
    codebooks fitted on the fold's training part only (``EvalConfig.cv_refit``).

    Each returned :class:`SplitData` holds the training split's clips in order, so its rows are indexed
    as the folds of :func:`split_folds` index them.
    """
    train_clips = [clips[i] for i in split.train]
    return [[prepare_split(train_clips, Split(split.subset, tuple(tr), tuple(va), split.seed), config, kinds,
                           variant=variant) for variant in config.feature_variants()]
            for tr, va in split_folds(first, config)]


def encoding_keys(kind: str, config: EvalConfig) -> list[tuple[str, int, bool, str, int]]:
    """The encodings of one kind a method chooses among, in the order ties are settled (the first wins)."""
    return [(kind, w, pyramid, blocks, n) for w in config.word_grid for pyramid in config.pyramid_grid
            for blocks in config.codebook_blocks_grid for n in config.codebooks_grid]


def _candidate_scores(shared: tuple, v: int, key: tuple[str, int, bool, str, int]) -> list[Validation]:
    """Validation accuracy (and margin) of each decision-grid point with feature variant ``v`` and encoding
    ``key``: one job of :func:`run_encoding_method`'s ``shared_map``."""
    variants, refitted, classifier, config, grid, folds = shared
    train = list(variants[0].split.train)
    views = ([fold[v].encodings[key] for fold in refitted] if refitted is not None
             else [variants[v].encodings[key][train]] * len(folds))
    return _cv_accuracies(classifier, config, grid, views, variants[0].y_train, folds)


@dataclass
class Choice:
    """A candidate of an encoding method: feature variant (an index into the split's variants), encoding key
    (:func:`encoding_keys`) and classifier parameters, with the validation accuracy that chose it and its
    mean validation margin (NaN unless ``EvalConfig.selection`` uses it)."""

    variant: int
    key: tuple[str, int, bool, str, int]
    params: dict
    cv_accuracy: float
    cv_margin: float = float("nan")


def validation_scores(variants: Sequence[SplitData], method: str, config: EvalConfig,
                      refitted: Sequence[Sequence[SplitData]] | None = None) -> list[Choice]:
    """Every candidate (feature variant, w, pyramid, codebook blocks, codebooks, classifier parameters) of
    ``method`` with its cross-validation accuracy on the training split, in the order ties are settled.

    ``variants`` are the same split prepared with each feature variant, so every variant is
    validated on the same folds; ``refitted`` (:func:`prepare_folds`), when given, are what each fold
    trains and validates on instead.
    """
    kind, classifier = method.split("+", 1)
    first = variants[0]
    grid = decision_grid(classifier, config)
    folds = split_folds(first, config)
    if not folds:
        log.warning("%s %s: the training clips make no validation folds (a class with one clip, or one subject "
                    "with a class of one clip), so nothing is validated and the first of the candidates is "
                    "taken", first.split.subset, method)
    candidates = [(v, key) for v in range(len(variants)) for key in encoding_keys(kind, config)]
    shared = (variants, refitted, classifier, config, grid, folds)
    choices = []
    for (v, key), scores in zip(candidates, shared_map(_candidate_scores, shared, candidates, config.workers)):
        for params, score in zip(grid, scores):
            log.debug("%s %s %s %s %s: cv %.3f margin %.4f", first.split.subset, method, variants[v].variant,
                      key[1:], params, score.accuracy, score.margin)
            choices.append(Choice(v, key, params, score.accuracy, score.margin))
    return choices


SELECTIONS = ("accuracy", "accuracy-margin", "margin")


def best_index(choices: Sequence[Choice], selection: str = "accuracy") -> int:
    """Which candidate ``selection`` (:attr:`EvalConfig.selection`) chooses: the highest validation accuracy,
    of equals the first ("accuracy") or the largest validation margin ("accuracy-margin"), or the largest
    margin ("margin"); the first of equals, and by accuracy alone where margins are NaN."""
    if selection not in SELECTIONS:
        raise ValueError(f"unknown selection {selection!r}; known: {', '.join(SELECTIONS)}")
    accuracy = np.array([c.cv_accuracy for c in choices])
    margins = np.array([c.cv_margin for c in choices])
    best = int(np.argmax(accuracy))
    if selection == "accuracy" or np.isnan(margins).all():
        return best
    if selection == "margin":
        return int(np.nanargmax(margins))
    tied = np.flatnonzero(np.isclose(accuracy, accuracy[best], rtol=0.0, atol=1e-9))
    return best if np.isnan(margins[tied]).all() else int(tied[np.nanargmax(margins[tied])])


def shared_choices(per_split: Sequence[Sequence[Choice]]) -> list[Choice]:
    """Each candidate of several splits' :func:`validation_scores` (the same candidates in the same order)
    with its validation accuracy averaged over the splits."""
    return [replace(row[0], cv_accuracy=float(np.mean([c.cv_accuracy for c in row])),
                    cv_margin=float(np.mean([c.cv_margin for c in row]))) for row in zip(*per_split)]


def fit_choice(variants: Sequence[SplitData], method: str, config: EvalConfig, choice: Choice,
               **extra_params: Any) -> MethodRun:
    """``method`` with the candidate ``choice`` fitted on the split's training clips and tested
    (``extra_params`` join the chosen parameters in the run's ``params``)."""
    classifier = method.split("+", 1)[1]
    data, key = variants[choice.variant], choice.key
    train, test = list(data.split.train), list(data.split.test)
    w, pyramid, blocks, n_codebooks = key[1:]
    vectors = data.encodings[key]
    start = time.perf_counter()
    model = make_classifier(classifier, config, **choice.params).fit(vectors[train], data.y_train)
    fit_s = time.perf_counter() - start + data.featurize_s + data.encode_s[w]
    start = time.perf_counter()
    y_pred = model.predict(vectors[test])
    predict_s = time.perf_counter() - start
    mean_ap, p10, curve = _retrieval_scores(vectors[test], vectors[train], data.y_test, data.y_train,
                                            _class_orders(model, vectors[test]))
    unguided_ap = _retrieval_scores(vectors[test], vectors[train], data.y_test, data.y_train, None)[0]
    chosen = {**data.variant, "n_words": w, "pyramid": pyramid, "codebook_blocks": blocks, "codebooks": n_codebooks,
              **choice.params}
    params = {**chosen, "cv_accuracy": choice.cv_accuracy, **extra_params}
    if not np.isnan(choice.cv_margin):
        params["cv_margin"] = choice.cv_margin
    params["chosen"] = sorted(chosen)
    params["fixed"] = fixed_params(classifier, model, data)
    return MethodRun(method, data.split.subset, data.split.seed, float(np.mean(y_pred == data.y_test)),
                     mean_ap, p10, fit_s, predict_s, params, list(data.y_test), list(y_pred), curve, unguided_ap)


# What a run's fit_s and predict_s cover, which differs by method; the JSON rows carry it as "timing".
TIMING_NOTES = {
    "codebook": "fit_s: the split's frame featurizer fitted and every clip's frame features (train and test), the "
                "k-means codebooks at the chosen w (every seed and codebook-blocks value of the grid) and every "
                "clip's encodings at that w, and the classifier's fit on the training vectors; not the "
                "cross-validation. predict_s: the classifier's predict on the test vectors only (their features "
                "and encodings are in fit_s)",
    "dtw": "fit_s: the split's frame featurizer fitted and every clip's frame features (train and test), and "
           "storing the training sequences. predict_s: every test-to-training (derivative) DTW distance and the "
           "nearest one's label",
}


def timing_note(method: str) -> str:
    """What ``fit_s`` and ``predict_s`` of ``method``'s runs cover (:data:`TIMING_NOTES`)."""
    return TIMING_NOTES["codebook" if "+" in method else "dtw"]


# DNP-DL's parameters no grid searches (τ and ω are chosen): the objective's weights, the atoms, the input power.
FIXED_DNPDL = ("n_atoms", "eta", "lambda1", "lambda2", "lambda3", "input_power", "code_iter")


def fixed_params(classifier: str, model: Any, data: SplitData) -> dict[str, Any]:
    """The values a run used that no cross-validation chose: the LPP neighbourhood k of its frame features
    and, for DNP-DL, :data:`FIXED_DNPDL` (``n_atoms`` None: min(class size, 20) atoms per class, as
    :class:`~tabow.models.dictionary.DNPDL` says)."""
    fixed: dict[str, Any] = {"lpp_n_neighbors": data.lpp_n_neighbors}
    if classifier == "dnp-dl":
        settings = model.get_params()
        fixed.update({name: settings[name] for name in FIXED_DNPDL})
    return fixed


def run_encoding_method(variants: Sequence[SplitData], method: str, config: EvalConfig,
                        refitted: Sequence[Sequence[SplitData]] | None = None) -> MethodRun:
    """Choose (feature variant, w, pyramid, codebook blocks, codebooks, C) by cross-validation on the training
    split (:func:`validation_scores`), refit, test."""
    choices = validation_scores(variants, method, config, refitted)
    return fit_choice(variants, method, config, choices[best_index(choices, config.selection)])


def run_dtw_method(data: SplitData, clips: Sequence[Clip], method: str, config: EvalConfig) -> MethodRun:
    """1-NN (derivative) DTW on the LPP frame features, downsampled to ``dtw_fps``."""
    train, test = list(data.split.train), list(data.split.test)
    step = [max(1, round(clips[i].fps / config.dtw_fps)) for i in range(len(clips))]
    seqs = [f[::s] for f, s in zip(data.frames, step)]
    model = DTWNearestNeighbor(derivative=method == "ddtw-1nn", window=config.dtw_window)
    start = time.perf_counter()
    model.fit([seqs[i] for i in train], data.y_train)
    fit_s = time.perf_counter() - start + data.featurize_s
    start = time.perf_counter()
    distances = model.distances([seqs[i] for i in test])
    y_pred = data.y_train[np.argmin(distances, axis=1)]
    predict_s = time.perf_counter() - start
    aps, p10s = [], []
    for q in range(len(test)):
        relevant = data.y_train[np.argsort(distances[q], kind="stable")] == data.y_test[q]
        aps.append(average_precision(relevant))
        p10s.append(relevant[:10].mean())
    params = {**data.variant, "window": config.dtw_window, "fps": config.dtw_fps, "chosen": [],
              "fixed": fixed_params(method, model, data)}
    return MethodRun(method, data.split.subset, data.split.seed, float(np.mean(y_pred == data.y_test)),
                     float(np.mean(aps)), float(np.mean(p10s)), fit_s, predict_s, params,
                     list(data.y_test), list(y_pred))


def evaluate(
    clips: Sequence[Clip],
    splits: Sequence[Split],
    methods: Sequence[str] = METHODS,
    config: EvalConfig | None = None,
    progress: Callable[[str], None] | None = None,
) -> list[MethodRun]:
    """Run every method on every split, a split's k-means fits and validation candidates in ``config.workers``
    processes (with ``config.shared_choice``, each method's candidate chosen once over all splits)."""
    config = config or EvalConfig()
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"unknown methods {unknown}; known: {', '.join(METHODS)}")
    if config.selection not in SELECTIONS:
        raise ValueError(f"unknown selection {config.selection!r}; known: {', '.join(SELECTIONS)}")
    kinds = {m.split("+")[0] for m in methods if "+" in m}
    say = progress or (lambda message: None)
    with one_thread():
        if config.shared_choice:
            return _evaluate_shared(clips, splits, methods, kinds, config, say)
        return [run for k, split in enumerate(splits)
                for run in _evaluate_split(_prepare(clips, split, f"split {k + 1}/{len(splits)}", kinds, config,
                                                    say), methods, config, say)]


@dataclass
class _PreparedSplit:
    """One split's features as :func:`_prepare` makes them, named for progress messages."""

    name: str
    clips: list[Clip]
    variants: list[SplitData]
    refitted: list[list[SplitData]] | None


def _prepare(clips: Sequence[Clip], split: Split, name: str, kinds: set[str], config: EvalConfig,
             say: Callable[[str], None]) -> _PreparedSplit:
    """One split's features, once for all methods: per feature variant, and per validation fold if refitted."""
    seed = "" if split.seed is None else f" seed {split.seed}"
    name = f"{name} {split.subset}{seed}"
    say(f"{name}: features")
    split_clips, split = with_augmented_training(clips, split, config.mirror_train, config.speed_factors)
    variants = config.feature_variants() if kinds else config.feature_variants()[:1]
    prepared = [prepare_split(split_clips, split, config, kinds, len(clips), v) for v in variants]
    refitted = None
    if config.cv_refit and kinds:
        say(f"{name}: features per validation fold")
        refitted = prepare_folds(split_clips, split, config, kinds, prepared[0])
    return _PreparedSplit(name, split_clips, prepared, refitted)


def _logged(run: MethodRun) -> MethodRun:
    seed = "" if run.seed is None else f" seed {run.seed}"
    log.info("%s %s%s: accuracy %.3f map %.3f", run.subset, run.method, seed, run.accuracy, run.map)
    return run


def _evaluate_split(prepared: _PreparedSplit, methods: Sequence[str], config: EvalConfig,
                    say: Callable[[str], None]) -> list[MethodRun]:
    """Every method on one prepared split, each method's grid validated on it."""
    runs = []
    for method in methods:
        say(f"{prepared.name}: {method}")
        if "+" in method:
            run = run_encoding_method(prepared.variants, method, config, prepared.refitted)
        else:
            run = run_dtw_method(prepared.variants[0], prepared.clips, method, config)
        runs.append(_logged(run))
    return runs


def _evaluate_shared(clips: Sequence[Clip], splits: Sequence[Split], methods: Sequence[str], kinds: set[str],
                     config: EvalConfig, say: Callable[[str], None]) -> list[MethodRun]:
    """Every method on every split, each encoding method's candidate the one of best validation accuracy
    averaged over the splits; runs in the order :func:`evaluate` gives them without a shared choice."""
    prepared = [_prepare(clips, split, f"split {k + 1}/{len(splits)}", kinds, config, say)
                for k, split in enumerate(splits)]
    runs: dict[tuple[int, str], MethodRun] = {}
    for method in methods:
        if "+" not in method:
            for k, p in enumerate(prepared):
                say(f"{p.name}: {method}")
                runs[k, method] = _logged(run_dtw_method(p.variants[0], p.clips, method, config))
            continue
        per_split = []
        for p in prepared:
            say(f"{p.name}: {method} (validation)")
            per_split.append(validation_scores(p.variants, method, config, p.refitted))
        combined = shared_choices(per_split)
        index = best_index(combined, config.selection)
        for k, p in enumerate(prepared):
            runs[k, method] = _logged(fit_choice(p.variants, method, config, per_split[k][index],
                                                 shared_cv_accuracy=combined[index].cv_accuracy))
    return [runs[k, method] for k in range(len(prepared)) for method in methods]
