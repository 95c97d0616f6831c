"""The MSRC-12 protocol's parameters: what ``tabow eval msrc12``'s folds train on and choose among on their
development persons (:mod:`~tabow.tools.msrc12_eval` runs them)."""

from __future__ import annotations

from dataclasses import dataclass, field

from .stream_eval import FrameFeatures, StreamEvalConfig


@dataclass
class Msrc12Config(StreamEvalConfig):
    """The MSRC-12 folds' parameters beside those every stream protocol shares (all in the JSON's ``config``).

    Attributes
    ----------
    tolerance_s : float
        A detection matches an action point of its gesture when
        ``|t_detection - t_action_point| <= tolerance_s``.
    folds : int
        Leave-persons-out folds over the persons present.
    before_s, after_s : float
        A training gesture instance is the span ``[ap - before_s, ap + after_s]``.
    background_margin_s : float
        Frames farther than this from every action point train the background class.
        At 1.0 s the development F1 (distances only, τ 0.01, veto on) read 0.756 (fold 0) and 0.784
        (fold 1) against 0.742 and 0.796 at 1.5 s (commit ``f4a8b1e``), so 1.5 stays.
    instance_shifts_s : tuple of float
        Each action point also gives its instance span moved by these offsets (timing jitter).
        Default none: with -0.2 and 0.2 s the development F1 (distances only, τ 0.01, veto on) fell
        from 0.742 to 0.710 (fold 0) and from 0.796 to 0.772 (fold 1) at commit ``f4a8b1e``.
    speed_factors : tuple of float
        Each training clip also gives copies performed this many times as fast
        (:func:`~tabow.tools.augmentation.resample_speed`), since persons differ much in speed.  Default
        none: with 0.8 and 1.25 the same development F1 read 0.728 (fold 0) and 0.797 (fold 1), against 0.742 and 0.796.
    max_per_class : tuple of int
        Candidate caps on the training instances per class (drawn at random), chosen with
        the null threshold on the development persons (ties: the smaller); the cap bounds the training
        time of a fold (measured back to back in one run: 9.4 s at 150 per class, 14.6 s at 300).
        Without ``null_thresholds`` the first is used.  Default 300 alone: with 150 and 300 as
        candidates every fold chose 300 on its development persons (commit ``a1f3927``), and each
        candidate costs a bundle per feature candidate; 1000 (no cap) read 0.832 / 0.875 on the
        development persons of folds 1 and 2 against 0.861 / 0.858 (commit ``454856f``).
    null_thresholds : tuple of float
        Candidate null-rejection thresholds; each fold picks the one of best action-point F1
        on a development split of its own training persons (a fifth of them, ``dev_streams`` streams
        at most), then trains on all of them.  Empty: keep the threshold ``train_bundle`` calibrates.
        The rejection score of a 13-class MSRC-12 decision at τ = 0.001 is small (median 0.03-0.07
        on development persons), hence candidates up to 0.1.  These are the candidates of every τ
        without its own in ``tau_null_thresholds``.
    taus : tuple of float
        Candidate DNP-DL τ of the live decisions (the l1 weight of the query code), chosen
        with the null threshold on the same development persons (ties: the earlier in this order).
        τ is a decision parameter, so a candidate costs a re-coding of the training windows and a
        replay of the development streams per bundle, not a bundle.  Only with ``null_thresholds``;
        otherwise the τ of ``train``.  With 0.001 and 0.01 every fold chose 0.01 (thresholds 0.15-0.3)
        and the five folds reached action-point F1 0.758 against 0.745 at 0.001 alone (commit ``c28f59a``).
    tau_null_thresholds : dict of float to tuple of float
        The null-threshold candidates of a τ whose rejection score lies elsewhere.  A
        sparser code (larger τ) puts more of itself on one class: at τ = 0.01 the score's median on
        development persons is 0.12-0.22 (0.03-0.07 at τ = 0.001) and its 90th percentile 0.5-0.84,
        and the best development threshold was 0.2-0.3, hence candidates 0.1-0.5.
    code_iters : tuple of int
        Candidate FISTA steps per live decision (the engine's ``code_iter``), chosen with the
        null threshold on the same development persons (ties: the fewer steps).  Only with
        ``null_thresholds``; otherwise the engine's default.  Default 30 alone: with 8 and 30 as
        candidates every fold chose 30 (commit ``a1f3927``), and each costs a replay of the
        development streams per bundle.
    dnpdl_atoms : tuple of int or None
        Candidate DNP-DL atoms per class (None: the default size), chosen with the null
        threshold on the same development persons (ties: the earlier).  Each costs a bundle per cap and
        features.  Default the default size and 40: on the development splits of folds 1 and 2, 40 atoms
        reached F1 0.782 / 0.804 against 0.742 / 0.796 (distances only, τ 0.01, veto on), and as a
        candidate four folds of five chose it: action-point F1 0.782 against 0.769 (commit ``47bebd0``).
    still_quantile : float or None
        The lead bundle's stillness threshold is this quantile of the 1 s pose spreads of the
        gesture instances it trains on (the training clips other than background), and the development
        persons choose it kept or off beside the null threshold.  Costs no replay: every decision says
        whether it was still.  None: no stillness threshold.  On fold 1's development persons (τ 0.001,
        veto on) 0.01 / 0.05 read 0.817 / 0.823 against 0.807 without (``experiments/msrc_stillness.py``).
    action_delay_target_s : float or None
        After the choice, each gesture whose detections on the development persons come
        earlier than this (their median time from the nearest action point, within 2 s of one) has its
        ``action`` events reported that much later (the engine's ``action_delays``), so its median
        lands here.  None (the default): no delays.  A confidence peaks when the 1 s window covers the
        performance best, which for a bow comes before its action point (on the development persons of
        folds 1 and 2 its median detection is 0.56 / 0.21 s early, and no other gesture's is early), and
        a bow detected over 1 s early is a miss and a false alarm at once.  With the candidate every fold
        chose, on those persons (F1 0.861 / 0.858 without), targets of 0 / 0.2 / 0.4 s read 0.875 / 0.875
        / 0.859 and 0.862 / 0.867 / 0.858 with delays measured on the same persons, but 0.870 / 0.869 /
        0.854 and 0.852 / 0.844 / 0.828 cross-fitted (each half of the persons read with the delays of
        the other half): measured on two persons the delays do not carry to others
        (``experiments/msrc_action_delays.py``).
    end_action_margin : float or None
        After the choice, each gesture whose F1 on the development persons with its ``action`` events at
        the ends of its segments (the engine's ``end_actions``) beats that at its confidence peaks by more
        than this margin has them there.  None (the default): every gesture at its peaks.  A bow's
        confidence peaks before its action point by a time that varies; on the 20 rotated development
        persons Bow alone read higher at its ends in every fold (mean best F1 0.861 against 0.855 at
        margin 0.02), but the whole protocol with it read F1 0.838 against 0.839 (four folds took Bow):
        the test persons' bows peak on time (``experiments/msrc_end_actions.py``, commit ``70da104``).
    concentration_powers : tuple of float
        Candidates of the engine's ``concentration_power`` (the decision's confidence is the
        margin of its class scores times the code concentration to this power), chosen with the null
        threshold on the same development persons (ties: the earlier).  Costs no replay: every decision
        carries its scores and concentration (exact with one window length, the protocol's; see
        ``smooth_again``).  Default 1 (the rejection score) and 0 (the margin
        alone): on the development persons of folds 1 and 2 at τ 0.001 the margin alone read
        F1 0.860 / 0.858 against 0.823 / 0.841, at τ 0.01 0.840 / 0.839 against 0.829 / 0.872
        (the ensemble with 40 atoms, best over threshold, veto and stillness; ``experiments/msrc_power.py``);
        as a candidate four folds of five chose the margin alone, and action-point F1 reached 0.839
        against 0.832 (commit ``93e8fc2``).
    power_null_thresholds : dict of float to tuple of float
        The null-threshold candidates of a concentration power other than 1 (at every τ; a
        power without its own takes the τ's); the margin alone is larger than its product with the
        concentration (best development thresholds 0.25 at τ 0.001, 0.5-0.6 at τ 0.01).
    neighbor_vetoes : tuple of bool
        Candidates of the engine's ``neighbor_veto`` (the χ² nearest training instance of the
        winning window must be of the classifier's best class), chosen with the null threshold on the
        same development persons (ties: the earlier).  Costs no replay: every decision carries its
        neighbours.  Default off and on: over the five folds the veto was chosen in four and action-point
        F1 reached 0.769 against 0.758 without it as a candidate (commit ``a250e6a``).
    body_components, velocity_spans : tuple of int, tuple of float
        Candidate frame features, every combination of :class:`TrainConfig`'s
        ``body_components`` and ``velocity_span_s``, chosen with the null threshold on the same
        development persons (ties: the earlier in this order).  Each costs a bundle per cap.
        Without ``null_thresholds`` the first of each.  Default: the distances-only features and the
        body-frame block of 8 PCA dimensions, both with a 0.2 s velocity span; over the five folds
        these candidates reached action-point F1 0.745 against 0.721 for the distances-only features
        alone (the body block chosen in two folds).
    heading_components, accelerations : tuple of int, tuple of bool
        Further frame-feature candidates (``TrainConfig.heading_components`` and
        ``acceleration``), combined with every body block and span; default off.
    feature_ensembles : tuple of bool
        Candidates of deciding with one frame-feature variant (False) or with all of them
        together (True: one bundle per variant at the same cap, atoms and τ, an engine ensemble whose
        decisions average the bundles' class scores, see ``StreamRecognizer``'s ``members``), chosen
        with the null threshold on the same development persons (ties: the earlier).  An ensemble
        candidate costs a replay per cap, atoms size and τ, and the fold a bundle per variant.  Default
        both: every fold chose the ensemble, and action-point F1 reached 0.809 against 0.782 without it
        (commit ``70984c7``; on the development persons of folds 1 and 2, 0.807 / 0.862 against
        0.792 / 0.828 for the best single variant).
    member_window_lengths_s : tuple of float
        Further window lengths for the ensemble candidates: each frame-feature variant is also trained with
        windows of each of these lengths alone, and those bundles join the ensemble as members coding windows
        of their own length (a multi-scale ensemble; the lead bundle keeps the 1 s windows, stillness and
        neighbours).  Default none: with 1.25 the 20 rotated development persons read F1 0.859 against 0.855,
        but the whole protocol's folds 1 and 2 read 0.864 / 0.792 against 0.869 / 0.807 (commit ``15dfe38``).
    dev_persons : tuple of int
        The development persons among the training persons (empty: the last fifth of them).
    dev_rotation : bool
        Whether each fold of :func:`~tabow.tools.msrc12_eval.evaluate_msrc12` chooses on four (a fifth
        of its training persons) of the next fold's test persons, spread over them
        (:func:`~tabow.tools.msrc12_eval.rotated_dev_persons`), so the five folds choose on 20 different
        persons, instead of the last fifth of its training persons, which holds four of persons 26-30 in
        every fold: the five folds choose on nearly the same four persons, three of whom (26, 27 and 30)
        wind twice in a Wind it up performance, as 7 of the 30 persons do
        (``experiments/msrc_wind_pairs.py``).  Default off: rotated, the whole protocol read F1 0.836
        against 0.839 (fold F1 0.861 / 0.790 / 0.864 / 0.835 / 0.835; commit ``4fce689``), so the
        protocol's figure stays the one its folds chose on the last fifth.  An experiment that judges
        a change on several folds' development persons gets 20 persons with it, not five.
    """

    tolerance_s: float = 1.0
    folds: int = 5
    before_s: float = 1.2
    after_s: float = 0.3
    background_margin_s: float = 1.5
    instance_shifts_s: tuple[float, ...] = ()
    speed_factors: tuple[float, ...] = ()
    max_per_class: tuple[int, ...] = (300,)
    null_thresholds: tuple[float, ...] = (0.02, 0.03, 0.04, 0.05, 0.06, 0.08, 0.1)
    taus: tuple[float, ...] = (0.001, 0.01)
    tau_null_thresholds: dict = field(default_factory=lambda: {0.01: (0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5)})
    code_iters: tuple[int, ...] = (30,)
    dnpdl_atoms: tuple[int | None, ...] = (None, 40)
    neighbor_vetoes: tuple[bool, ...] = (False, True)
    concentration_powers: tuple[float, ...] = (1.0, 0.0)
    power_null_thresholds: dict = field(default_factory=lambda: {0.0: (0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6)})
    still_quantile: float | None = 0.05
    action_delay_target_s: float | None = None
    end_action_margin: float | None = None
    body_components: tuple[int, ...] = (0, 8)
    velocity_spans: tuple[float, ...] = (0.2,)
    heading_components: tuple[int, ...] = (0,)
    accelerations: tuple[bool, ...] = (False,)
    feature_ensembles: tuple[bool, ...] = (False, True)
    member_window_lengths_s: tuple[float, ...] = ()
    dev_streams: int = 100
    dev_persons: tuple[int, ...] = ()
    dev_rotation: bool = False

    def thresholds_at(self, tau: float, power: float = 1.0) -> tuple[float, ...]:
        """The null-threshold candidates of decisions at ``tau`` and concentration power ``power``, in
        increasing order."""
        if power != 1.0 and power in self.power_null_thresholds:
            return tuple(sorted(self.power_null_thresholds[power]))
        return tuple(sorted(self.tau_null_thresholds.get(tau, self.null_thresholds)))

    def feature_candidates(self) -> list[FrameFeatures]:
        """The MSRC-12 frame-feature candidates in tie-breaking order."""
        return [FrameFeatures(b, v, h, a) for b in dict.fromkeys(self.body_components)
                for v in dict.fromkeys(self.velocity_spans) for h in dict.fromkeys(self.heading_components)
                for a in dict.fromkeys(self.accelerations)]
