"""Sparse-code classification over a class-structured dictionary (paper eq. 24–26).

A query h is coded over the whole dictionary,
v = argmin_v ‖h − Dv‖² + τ‖v‖₁, and scored per class by
e_i = ‖h − D_i v_i‖² + ω‖v − m_i‖², where D_i and v_i are the class's atoms
and their coefficients and m_i is the class's mean training code. The class
is argmin_i e_i. Everything that does not depend on the query (the Gram
matrix, its Lipschitz constant, the class indicator) is computed once, so a
live caller coding one window many times per second pays only the FISTA
iterations.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from .lasso import fista, rows_product

__all__ = ["SparseCodeClassifier", "soft_threshold"]


@njit(cache=True, nogil=True)
def _class_residuals(x_sq, correlations, V, gram, class_atoms, class_starts, means, mean_sq, omega, out):
    """e_ic = ‖x_i‖² − 2 Σ_{m∈c} (x_i·d_m) v_im + v_ic G_cc v_ic + ω ‖v_i − m_c‖², expanded.

    ``class_atoms[class_starts[c]:class_starts[c + 1]]`` are class c's atoms.  Only the
    non-zero coefficients of the sparse code are visited, and of the Gram matrix only the
    entries inside a class's block: a live decision reads a tenth of it, not all of it.
    """
    n = V.shape[0]
    C = means.shape[0]
    to_mean = np.empty(C)
    for i in range(n):
        v_sq = 0.0
        for c in range(C):
            to_mean[c] = mean_sq[c]
        for c in range(C):
            fit = 0.0
            for a in range(class_starts[c], class_starts[c + 1]):
                m = class_atoms[a]
                v = V[i, m]
                if v == 0.0:
                    continue
                energy = 0.0
                for b in range(class_starts[c], class_starts[c + 1]):
                    energy += gram[m, class_atoms[b]] * V[i, class_atoms[b]]
                fit += v * (energy - 2.0 * correlations[i, m])
                v_sq += v * v
                for k in range(C):
                    to_mean[k] -= 2.0 * means[k, m] * v
            # The expanded squares can dip a rounding error below zero.
            out[i, c] = max(x_sq[i] + fit, 0.0)
        for c in range(C):
            out[i, c] += omega * max(to_mean[c] + v_sq, 0.0)


# Rows are coded in blocks of this many: a block's iterates (five (rows, K) buffers) stay in the
# L2 cache between the product and the element-wise steps, which made coding 1,570 training
# windows a third faster than one pass over all rows, and a block of easy rows stops on its own
# test instead of iterating as long as the hardest row anywhere.
BLOCK_ROWS = 128


def soft_threshold(Z: np.ndarray, threshold: float) -> np.ndarray:
    """Proximal operator of ``threshold``·‖·‖₁, element-wise."""
    return Z - np.clip(Z, -threshold, threshold)


def _as_2d_float(name: str, value: np.ndarray, ndim: int) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.ndim != ndim:
        raise ValueError(f"{name} must be {ndim}-D; got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return array


@dataclass(eq=False)
class SparseCodeClassifier:
    """Eq. 24–26 classifier built from a learned dictionary's arrays.

    Parameters
    ----------
    dictionary : ndarray of shape (D, K)
        Atoms as columns (unit norm after DNP-DL training).
    atom_classes : ndarray of shape (K,)
        Index into ``classes`` of the class owning each atom.
    class_mean_codes : ndarray of shape (C, K)
        m_i: each class's mean training code over the whole dictionary.
    classes : ndarray of shape (C,)
        Class labels, in the order of ``class_mean_codes``.
    tau : float
        τ, the l1 weight of the query coder.
    omega : float
        ω, the weight of the distance to the class mean code.
    max_iter : int
        FISTA iteration cap of :meth:`sparse_code`.  At τ = 0.001 on a large overcomplete dictionary the
        cap, not ``tol``, ends the solve, short of the lasso's minimum (README, *Where we lose*).
    tol : float
        FISTA stops once max |Δv| ≤ tol · max(1, max |v|) over all rows.
    input_power : float
        Queries are raised element-wise to this power before coding (0.5: the
        Hellinger map of a histogram), the same map the dictionary was learned on.
    """

    dictionary: np.ndarray
    atom_classes: np.ndarray
    class_mean_codes: np.ndarray
    classes: np.ndarray
    tau: float = 0.001
    omega: float = 0.05
    max_iter: int = 500
    tol: float = 1e-7
    input_power: float = 1.0
    gram_: np.ndarray = field(init=False, repr=False)
    dictionary32_: np.ndarray = field(init=False, repr=False)
    class_atoms_: np.ndarray = field(init=False, repr=False)
    class_starts_: np.ndarray = field(init=False, repr=False)
    mean_code_sq_: np.ndarray = field(init=False, repr=False)
    lipschitz_: float = field(init=False, repr=False)
    step_gram_: np.ndarray = field(init=False, repr=False)
    step_gram32_: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.dictionary = _as_2d_float("dictionary", self.dictionary, 2)
        self.class_mean_codes = _as_2d_float("class_mean_codes", self.class_mean_codes, 2)
        self.atom_classes = np.asarray(self.atom_classes, dtype=np.intp)
        self.classes = np.asarray(self.classes)
        n_atoms = self.dictionary.shape[1]
        n_classes = self.classes.shape[0]
        if self.atom_classes.shape != (n_atoms,):
            raise ValueError(
                f"atom_classes must have shape ({n_atoms},) to match the dictionary; "
                f"got {self.atom_classes.shape}"
            )
        if self.atom_classes.size and (self.atom_classes.min() < 0 or self.atom_classes.max() >= n_classes):
            raise ValueError(f"atom_classes must index the {n_classes} classes")
        if self.class_mean_codes.shape != (n_classes, n_atoms):
            raise ValueError(
                f"class_mean_codes must have shape ({n_classes}, {n_atoms}); "
                f"got {self.class_mean_codes.shape}"
            )
        if not self.tau >= 0 or not self.omega >= 0:
            raise ValueError(f"tau and omega must be >= 0; got {self.tau!r}, {self.omega!r}")
        self.gram_ = self.dictionary.T @ self.dictionary
        self.class_atoms_ = np.argsort(self.atom_classes, kind="stable").astype(np.intp)
        self.class_starts_ = np.searchsorted(self.atom_classes[self.class_atoms_], np.arange(n_classes + 1))
        self.mean_code_sq_ = np.einsum("ij,ij->i", self.class_mean_codes, self.class_mean_codes)
        # A live decision correlates in single precision: half the bytes of the dictionary to
        # bring into the cache, which on this VM is cold at every frame.
        self.dictionary32_ = self.dictionary.astype(np.float32)
        self.lipschitz_ = 2.0 * float(np.linalg.eigvalsh(self.gram_)[-1]) if n_atoms else 0.0
        # The gradient step's matrix, 2/L · DᵀD, so an iteration is one product.
        self.step_gram_ = self.gram_ * (2.0 / self.lipschitz_) if self.lipschitz_ else self.gram_
        self.step_gram32_ = self.step_gram_.astype(np.float32)

    @property
    def n_features(self) -> int:
        return self.dictionary.shape[0]

    def _check(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        if X.ndim == 1:
            X = X[None, :]
        if X.ndim != 2 or X.shape[1] != self.n_features:
            raise ValueError(f"expected input of shape (n, {self.n_features}); got {X.shape}")
        if self.input_power != 1.0:
            X = np.power(np.maximum(X, 0.0), self.input_power)
        return X

    def sparse_code(self, X: np.ndarray, warm_start: np.ndarray | None = None, max_iter: int | None = None,
                    tol: float | None = None) -> np.ndarray:
        """Lasso codes of the rows of ``X``: argmin_v ‖h − Dv‖² + τ‖v‖₁.

        Parameters
        ----------
        X : ndarray of shape (n, D) or (D,)
            Queries, one per row.
        warm_start : ndarray of shape (n, K), optional
            Initial codes (for example the previous window's code).
        max_iter, tol : optional
            Override the instance's FISTA budget for this call: a live caller
            that warm-starts from the previous decision needs far fewer
            iterations than a cold, exact solve.

        Returns
        -------
        V : ndarray of shape (n, K)
        """
        X = self._check(X)
        return self._code(X @ self.dictionary, warm_start, max_iter, tol)

    def code_and_residuals(self, X: np.ndarray, warm_start: np.ndarray | None = None, max_iter: int | None = None,
                           tol: float | None = None, single: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Codes (as :meth:`sparse_code`) and class residuals (as :meth:`residuals_from_codes`) in one pass.

        The queries are checked and correlated with the dictionary once, which a
        live decision would otherwise pay twice.  With ``single``, the FISTA
        iterations run in float32: a live decision's few-row products with the
        Gram matrix are about 5× faster in single precision on this machine's
        BLAS, and a budget of a few warm-started steps is far coarser than
        float32 rounding; the correlation runs in float32 too.  The residuals
        are always float64.

        Returns
        -------
        V : ndarray of shape (n, K)
        E : ndarray of shape (n, C)
        """
        X = self._check(X)
        if single:
            correlations = rows_product(X.astype(np.float32), self.dictionary32_)
        else:
            correlations = rows_product(X, self.dictionary)
        V = self._code(correlations, warm_start, max_iter, tol, np.float32 if single else np.float64)
        return V, self._residuals(X, correlations, V)

    def _code(self, correlations: np.ndarray, warm_start: np.ndarray | None, max_iter: int | None,
              tol: float | None, dtype: type = np.float64) -> np.ndarray:
        if warm_start is None:
            V = np.zeros(correlations.shape, dtype=dtype)
        else:
            V = np.array(warm_start, dtype=dtype).reshape(correlations.shape)
        return self._fista(V, correlations, self.max_iter if max_iter is None else max_iter,
                           self.tol if tol is None else tol)

    def _fista(self, V: np.ndarray, correlations: np.ndarray, max_iter: int, tol: float) -> np.ndarray:
        """FISTA from codes ``V`` (n, K) with ``correlations`` X·D (n, K), one block of rows at a time.

        The rows are independent problems, so each block of :data:`BLOCK_ROWS`
        rows runs its own iterations and convergence test.
        """
        if self.lipschitz_ == 0.0:
            return np.zeros_like(V)
        if V.shape[0] <= BLOCK_ROWS:
            return self._fista_block(V, correlations, max_iter, tol)
        out = np.empty_like(V)
        for start in range(0, V.shape[0], BLOCK_ROWS):
            rows = slice(start, start + BLOCK_ROWS)
            out[rows] = self._fista_block(V[rows], correlations[rows], max_iter, tol)
        return out

    def _fista_block(self, V: np.ndarray, correlations: np.ndarray, max_iter: int, tol: float) -> np.ndarray:
        """FISTA on one block of rows until its largest change is within ``tol`` or ``max_iter`` steps.

        In the precision of ``V`` (float64, or float32 for a live decision).
        """
        step_gram = self.step_gram32_ if V.dtype == np.float32 else self.step_gram_
        return fista(np.array(V, order="C"), correlations, step_gram, self.lipschitz_, self.tau, int(max_iter), tol)

    def residuals_from_codes(self, X: np.ndarray, V: np.ndarray) -> np.ndarray:
        """e_i = ‖h − D_i v_i‖² + ω‖v − m_i‖² for given codes.

        Parameters
        ----------
        X : ndarray of shape (n, D)
        V : ndarray of shape (n, K)

        Returns
        -------
        E : ndarray of shape (n, C)
        """
        X = self._check(X)
        return self._residuals(X, X @ self.dictionary, np.asarray(V, dtype=np.float64))

    def _residuals(self, X: np.ndarray, correlations: np.ndarray, V: np.ndarray) -> np.ndarray:
        """Residuals of checked queries ``X`` given their correlations X·D and codes ``V``."""
        E = np.empty((V.shape[0], self.classes.shape[0]))
        _class_residuals(np.einsum("ij,ij->i", X, X), np.ascontiguousarray(correlations), np.ascontiguousarray(V),
                         self.gram_, self.class_atoms_, self.class_starts_, self.class_mean_codes,
                         self.mean_code_sq_, self.omega, E)
        return E

    def residuals(self, X: np.ndarray, warm_start: np.ndarray | None = None) -> np.ndarray:
        """Class residuals e_i of the rows of ``X`` (codes from :meth:`sparse_code`).

        Returns
        -------
        E : ndarray of shape (n, C)
        """
        return self.code_and_residuals(X, warm_start)[1]

    def predict(self, X: np.ndarray) -> np.ndarray:
        """classes[argmin_i e_i], shape (n,)."""
        return self.classes[np.argmin(self.residuals(X), axis=1)]

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        """−E, shape (n, C): larger is more likely."""
        return -self.residuals(X)

    @staticmethod
    def confidence_from_residuals(E: np.ndarray) -> np.ndarray:
        """Relative margin (e_second − e_best) / e_second, in [0, 1], shape (n,).

        0 when the two best classes tie (or only one class exists), 1 when the
        best class explains the query exactly and the runner-up does not.
        """
        E = np.asarray(E, dtype=np.float64)
        if E.shape[1] < 2:
            return np.zeros(E.shape[0])
        two = np.partition(E, 1, axis=1)[:, :2]
        best, second = two[:, 0], two[:, 1]
        with np.errstate(invalid="ignore", divide="ignore"):
            margin = np.where(second > 0, (second - best) / second, 0.0)
        return np.clip(margin, 0.0, 1.0)

    def confidence(self, X: np.ndarray) -> np.ndarray:
        """Relative residual margin of the winning class, shape (n,); see
        :meth:`confidence_from_residuals`."""
        return self.confidence_from_residuals(self.residuals(X))

    @staticmethod
    def proba_from_residuals(E: np.ndarray) -> np.ndarray:
        """Inverse-residual scores p_i ∝ 1/e_i, rows summing to 1, shape (n, C).

        Rank-preserving (argmax p = argmin e) but not calibrated; a class with
        e_i = 0 takes all the mass (shared among ties).
        """
        E = np.asarray(E, dtype=np.float64)
        exact = E <= 0
        with np.errstate(divide="ignore"):
            scores = np.where(exact.any(axis=1, keepdims=True), exact.astype(float), 1.0 / E)
        return scores / scores.sum(axis=1, keepdims=True)

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Inverse-residual class scores, shape (n, C); see :meth:`proba_from_residuals`."""
        return self.proba_from_residuals(self.residuals(X))
