"""What LPP adds over plain PCA: the distance block projected onto its principal axes instead.

    python experiments/msr_projection.py eval msr-action3d --data ../shared/data \\
        --protocol as-cross-subject --methods ta-bow+dnp-dl --json msr-pca.json   # ~20 min

Runs ``tabow eval`` (any of its arguments) with the featurizer's LPP step (DESIGN §4.4) replaced by the PCA
that LPP itself starts from, cut to the same output dimension: the pairwise distances' top principal axes
instead of the directions that keep each frame's k nearest training frames near. Everything after the
projection (standardisation, rates, the other blocks, codebooks, the grids) is unchanged, so the difference
is the step's own. The same PCA sample (the stratified LPP subsample) is used.
"""

from __future__ import annotations

import sys

import numpy as np
from sklearn.utils import check_random_state
from sklearn.utils.validation import check_array

import tabow.models.frames as frames
from tabow.models.lpp import LocalityPreservingProjection, _pca_basis, stratified_subsample
from tabow.tools.cli import main


class PrincipalProjection(LocalityPreservingProjection):
    """The PCA step of :class:`LocalityPreservingProjection` alone, ``n_components`` axes kept."""

    def fit(self, X, groups=None):
        X = check_array(X, dtype=np.float64)
        self._validate(len(X))
        idx = stratified_subsample(len(X), self.max_samples, groups, check_random_state(self.random_state))
        x = X[idx]
        self.mean_ = x.mean(axis=0)
        basis, self.pca_energy_kept_ = _pca_basis(x - self.mean_, 1.0, 0)
        d = basis.shape[1] if self.n_components is None else min(self.n_components, basis.shape[1])
        self.components_ = basis[:, :d]
        self.eigenvalues_ = np.zeros(d)
        self.n_pca_components_, self.n_fit_samples_, self.kernel_width_ = d, len(idx), 0.0
        return self


if __name__ == "__main__":
    frames.LocalityPreservingProjection = PrincipalProjection
    sys.exit(main(sys.argv[1:]))
