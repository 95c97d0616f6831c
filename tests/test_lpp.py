"""Locality Preserving Projection: neighbourhoods, PCA energy, scale, subsampling."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.datasets import make_swiss_roll
from sklearn.manifold import trustworthiness
from sklearn.utils.estimator_checks import parametrize_with_checks

from tabow.models.lpp import LocalityPreservingProjection, stratified_subsample


@pytest.fixture(scope="module")
def rolled_sheet() -> np.ndarray:
    """A 2-D sheet (swiss-roll coordinates) plus 8 noise dimensions, rotated into 10-D."""
    rng = np.random.default_rng(0)
    sheet, _ = make_swiss_roll(1000, random_state=0)
    data = np.hstack([sheet[:, [0, 2]], rng.normal(scale=3.0, size=(1000, 8))])
    return data @ np.linalg.qr(rng.normal(size=(10, 10)))[0]


def test_preserves_neighbourhoods_better_than_random_projections(rolled_sheet):
    lpp = LocalityPreservingProjection(n_components=2, n_neighbors=10).fit(rolled_sheet)
    kept = trustworthiness(rolled_sheet, lpp.transform(rolled_sheet), n_neighbors=10)
    rng = np.random.default_rng(1)
    random = [trustworthiness(rolled_sheet, rolled_sheet @ rng.normal(size=(10, 2)), n_neighbors=10) for _ in range(5)]
    assert kept > max(random) + 0.03


def test_shapes_energy_and_linear_map(rolled_sheet):
    lpp = LocalityPreservingProjection(n_components=3, n_neighbors=10, pca_energy=0.9).fit(rolled_sheet)
    assert lpp.components_.shape == (10, 3) and lpp.mean_.shape == (10,)
    centred = rolled_sheet - rolled_sheet.mean(axis=0)
    variance = np.linalg.svd(centred, compute_uv=False) ** 2
    share = np.cumsum(variance) / variance.sum()
    assert lpp.n_pca_components_ == np.searchsorted(share, 0.9) + 1
    assert 0.9 <= lpp.pca_energy_kept_ < 0.9 + variance[lpp.n_pca_components_ - 1] / variance.sum()
    assert np.all(np.diff(lpp.eigenvalues_) >= 0)
    x = rolled_sheet[:7]
    np.testing.assert_allclose(lpp.transform(x), (x - lpp.mean_) @ lpp.components_)
    everything = LocalityPreservingProjection(n_neighbors=10, pca_energy=1.0).fit(rolled_sheet)
    assert everything.components_.shape == (10, 10)


def test_kernel_width_follows_data_scale(rolled_sheet):
    small = LocalityPreservingProjection(2, n_neighbors=10).fit(rolled_sheet)
    large = LocalityPreservingProjection(2, n_neighbors=10).fit(rolled_sheet * 10)
    assert large.kernel_width_ == pytest.approx(100 * small.kernel_width_)
    # Eigenvectors are normalised to unit D-weighted variance, so the output does not depend on the scale.
    np.testing.assert_allclose(large.transform(rolled_sheet * 10), small.transform(rolled_sheet), rtol=1e-6,
                               atol=1e-9)
    fixed = LocalityPreservingProjection(2, n_neighbors=10, kernel_width=3.7).fit(rolled_sheet)
    assert fixed.kernel_width_ == 3.7


def test_refit_is_deterministic(rolled_sheet):
    first = LocalityPreservingProjection(2, n_neighbors=10, max_samples=500, random_state=3).fit(rolled_sheet)
    second = LocalityPreservingProjection(2, n_neighbors=10, max_samples=500, random_state=3).fit(rolled_sheet)
    np.testing.assert_array_equal(first.components_, second.components_)


def test_stratified_subsample_keeps_every_group(rolled_sheet):
    groups = np.repeat(np.arange(4), [700, 200, 95, 5])
    lpp = LocalityPreservingProjection(2, n_neighbors=10, max_samples=100).fit(rolled_sheet, groups)
    assert lpp.n_fit_samples_ <= 100
    idx = stratified_subsample(1000, 100, groups, np.random.RandomState(0))
    counts = np.bincount(groups[idx], minlength=4)
    np.testing.assert_array_equal(counts, [70, 20, 9, 1])
    assert len(np.unique(idx)) == len(idx)
    np.testing.assert_array_equal(stratified_subsample(50, 100, None, np.random.RandomState(0)), np.arange(50))


def test_bad_parameters(rolled_sheet):
    with pytest.raises(ValueError, match="more than n_neighbors"):
        LocalityPreservingProjection(n_neighbors=30).fit(rolled_sheet[:20])
    with pytest.raises(ValueError, match="pca_energy"):
        LocalityPreservingProjection(pca_energy=1.5).fit(rolled_sheet)
    with pytest.raises(ValueError, match="n_components must be None or a positive integer, got 0"):
        LocalityPreservingProjection(n_components=0).fit(rolled_sheet)
    with pytest.raises(ValueError, match="y has 3 entries"):
        LocalityPreservingProjection(n_neighbors=5).fit(rolled_sheet, [0, 1, 2])
    lpp = LocalityPreservingProjection(2, n_neighbors=10).fit(rolled_sheet)
    with pytest.raises(ValueError, match="is expecting 10 features"):
        lpp.transform(rolled_sheet[:, :5])


def test_pca_keeps_at_least_n_components_axes(rolled_sheet):
    centred = rolled_sheet - rolled_sheet.mean(axis=0)
    variance = np.linalg.svd(centred, compute_uv=False) ** 2
    assert variance[0] / variance.sum() > 0.3  # so 30 % energy alone would keep a single axis
    lpp = LocalityPreservingProjection(n_components=5, n_neighbors=10, pca_energy=0.3).fit(rolled_sheet)
    assert lpp.n_pca_components_ == 5
    assert lpp.transform(rolled_sheet).shape == (1000, 5)
    assert lpp.pca_energy_kept_ == pytest.approx(variance[:5].sum() / variance.sum())


# scikit-learn's own checks of the estimator contract (fit validates and returns self, unfitted use raises
# NotFittedError, n_features_in_, no parameter changed by fit, pipelines, pickling, ...).
@parametrize_with_checks([LocalityPreservingProjection(n_components=2, n_neighbors=3)])
def test_sklearn_estimator_checks(estimator, check) -> None:
    check(estimator)
