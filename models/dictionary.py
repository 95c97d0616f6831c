"""DNP-DL: Fisher discrimination dictionary learning with an INN neighbourhood term.

Liu et al., THMS 2017, eq. 15–23: FDDL (Yang, Zhang, Feng & Zhang, IJCV 2014)
plus λ3·Σ_i tr(V_i L_i V_iᵀ), with L_i the INN Laplacian of class i
(:mod:`.inn`). With rows as samples (A_i: class i's vectors, V_i: their codes
over the whole dictionary W = [W_1 … W_C], V_i^j: the part on W_j) the
objective is

    J = Σ_i ‖A_i − V_i Wᵀ‖² + ‖A_i − V_i^i W_iᵀ‖² + Σ_{j≠i} ‖V_i^j W_jᵀ‖²
        + λ1‖V‖₁ + λ2 f(V) + λ3 Σ_i tr(V_iᵀ L_i V_i),

    f(V) = tr S_W − tr S_B + η‖V‖²
         = Σ_i ‖V_i − M_i‖² − Σ_i n_i‖m_i − m‖² + η‖V‖².

FDDL writes the per-class Fisher term with n_i copies of every class mean,
which matches f only for balanced classes; here the coding step uses the exact
gradient of f with respect to V_i, 2[(1+η)V_i − 2M_i + M], so the objective
that is minimised is the one that is logged, and block coordinate descent
makes it fall monotonically:

(a) per class, monotone FISTA (Beck & Teboulle 2009) on V_i with the step from
    the Lipschitz constant 2[λmax(G + G_blockdiag) + λ2(1+η) + λ3 λmax(L_i)];
(b) per class, atom by atom, the exact minimiser over a unit-norm atom
    (Yang et al., ICIP 2010): with the other atoms fixed the objective is
    const − 2⟨w_l, z_l⟩, so w_l = z_l/‖z_l‖. An atom nobody uses is moved to
    the direction of the class's worst-reconstructed sample, which leaves J
    unchanged because its codes are zero.
"""

from __future__ import annotations

import copy
import logging
from dataclasses import dataclass
from numbers import Integral

import numpy as np
import scipy.sparse as sp
from numba import njit
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.utils import check_random_state
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import check_is_fitted, validate_data

from .classifier import SparseCodeClassifier
from .inn import inn_laplacian

__all__ = ["DECISION_PARAMS", "DNPDL", "MAX_ATOMS", "fisher_term"]

logger = logging.getLogger(__name__)

# Parameters of the classifier only (eq. 24–26): the dictionary is learnt without them.
DECISION_PARAMS = ("tau", "omega", "code_iter")

# Atoms per class when n_atoms is None: enough for the within-class variety of
# TA-BoW histograms while keeping the K×K coding cost small.
DEFAULT_ATOM_CAP = 20
# Atoms of a whole dictionary (atoms per class x classes) a fit may ask for.  The fit keeps (n, K) codes and
# (K, K) Gram matrices for K atoms: K = 2,000 over 2,000 windows peaked at 0.5 GiB, and the memory grows with
# K squared (100,000 asked of MSR-Action3D was killed at 11.8 GB), so beyond this a fit would not fit.
MAX_ATOMS = 4096


@dataclass
class _ClassBlock:
    """One class's fixed training data for the alternation."""

    rows: np.ndarray  # (n_i,) indices into the training set
    atoms: np.ndarray  # (K_i,) indices into the dictionary's columns
    laplacian: sp.csr_array  # (n_i, n_i)
    laplacian_bound: float  # ≥ λmax(L_i) (Gershgorin)


@njit(cache=True, nogil=True)
def _apply(Z, H, indptr, indices, data, out):
    """out = Z·H + S·Z, the linear part of the code step.

    Z, out: (n, K); H: (K, K); S: (n, n) in CSR form (indptr, indices, data).
    """
    np.dot(Z, H, out)  # BLAS: the one part worth a library call
    n, K = Z.shape
    row = np.empty(K)
    for i in range(n):
        # S·Z's row i summed first, then added, as SciPy's CSR product and NumPy's += would.
        row[:] = 0.0
        for p in range(indptr[i], indptr[i + 1]):
            weight, j = data[p], indices[p]
            for k in range(K):
                row[k] += weight * Z[j, k]
        for k in range(K):
            out[i, k] += row[k]


@njit(cache=True, nogil=True)
def _value(Z, AZ, B, other_sum, n_total, l1, l2):
    """⟨A(Z), Z⟩ − 2⟨B, Z⟩ + λ2 r(s) + λ1‖Z‖₁ (see :meth:`DNPDL._code_class`).

    Z, AZ = A(Z), B: (n, K); other_sum: (K,).
    """
    n, K = Z.shape
    inner, linear, absolute = 0.0, 0.0, 0.0
    class_sum = np.zeros(K)
    for i in range(n):
        for k in range(K):
            z = Z[i, k]
            inner += AZ[i, k] * z
            linear += B[i, k] * z
            absolute += abs(z)
            class_sum[k] += z
    rest_total, rest_class = 0.0, 0.0
    for k in range(K):
        total = class_sum[k] + other_sum[k]
        rest_total += total * total
        rest_class += class_sum[k] * class_sum[k]
    return inner - 2.0 * linear + l2 * (rest_total / n_total - 2.0 * rest_class / n) + l1 * absolute


@njit(cache=True, nogil=True)
def _code_class_fista(V0, H, B, indptr, indices, data, other_sum, n_total, lipschitz, l1, l2, n_iter):
    """Monotone FISTA of :meth:`DNPDL._code_class`, each point carried with A(point).

    V0, B: (n, K); H: (K, K); λ3 L_i in CSR form (indptr, indices, data); other_sum: (K,).
    Returns the codes, (n, K). Compiled: one BLAS product an iteration, everything else in
    fused loops (NumPy needed some twenty calls and passes).
    """
    n, K = V0.shape
    step = 1.0 / lipschitz
    shrink = step * l1
    descent = -2.0 * step
    x, ax = V0.copy(), np.empty_like(V0)
    _apply(x, H, indptr, indices, data, ax)
    best = _value(x, ax, B, other_sum, n_total, l1, l2)
    y, ay = x.copy(), ax.copy()
    z, az = np.empty_like(V0), np.empty_like(V0)
    class_sum, fisher_row = np.empty(K), np.empty(K)
    t = 1.0
    for _ in range(n_iter):
        class_sum[:] = 0.0
        for i in range(n):
            for k in range(K):
                class_sum[k] += y[i, k]
        for k in range(K):
            fisher_row[k] = (2.0 * step * l2) * ((class_sum[k] + other_sum[k]) / n_total - (2.0 / n) * class_sum[k])
        # z = soft threshold of y − step·∇, ∇ = 2(A(y) − B) + 2λ2[(s + o)/N − 2s/n_i].
        for i in range(n):
            for k in range(K):
                v = (ay[i, k] - B[i, k]) * descent + y[i, k] - fisher_row[k]
                z[i, k] = v - shrink if v > shrink else (v + shrink if v < -shrink else 0.0)
        _apply(z, H, indptr, indices, data, az)
        z_value = _value(z, az, B, other_sum, n_total, l1, l2)
        t_next = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * t * t))
        # y = x + (t/t')(z − x) + ((t − 1)/t')(x − x_prev), and x_prev = x unless z is the new x, so one of
        # the two differences is zero.
        if z_value <= best:
            c = (t - 1.0) / t_next
            for i in range(n):
                for k in range(K):
                    y[i, k] = z[i, k] + c * (z[i, k] - x[i, k])
                    ay[i, k] = az[i, k] + c * (az[i, k] - ax[i, k])
            x, z = z, x  # the old x's buffer takes the next z
            ax, az = az, ax
            best = z_value
        else:
            c = t / t_next
            for i in range(n):
                for k in range(K):
                    y[i, k] = x[i, k] + c * (z[i, k] - x[i, k])
                    ay[i, k] = ax[i, k] + c * (az[i, k] - ax[i, k])
        t = t_next
    return x


def fisher_term(V: np.ndarray, labels: np.ndarray, eta: float) -> float:
    """f(V) = tr S_W − tr S_B + η‖V‖² of codes ``V`` (n, K) with class indices ``labels`` (n,)."""
    overall = V.mean(axis=0)
    value = eta * np.vdot(V, V)
    for c in np.unique(labels):
        V_c = V[labels == c]
        mean = V_c.mean(axis=0)
        value += np.sum((V_c - mean) ** 2) - V_c.shape[0] * np.sum((mean - overall) ** 2)
    return float(value)


class DNPDL(ClassifierMixin, BaseEstimator):
    """Discriminative Neighbourhood Preserving Dictionary Learning classifier.

    Parameters
    ----------
    n_atoms : int or None
        Atoms per class, at most the class's size (an atom per training vector spans it already);
        None gives min(class size, 20).  A value whose atoms times classes exceed :data:`MAX_ATOMS` is
        refused.
    eta : float
        η, weight of ‖V‖² inside the Fisher term (η ≥ 1 keeps it convex).
    lambda1, lambda2, lambda3 : float
        Weights of ‖V‖₁, of the Fisher term and of the INN Laplacian term.
        lambda3 = 0 is FDDL.
    inn_steps, inn_lambda, inn_eps : int, float, float
        K, λ and ε of the within-class INN graph.
    max_iter : int
        Cap on alternations of (codes, dictionary).
    tol : float
        Stop when the objective's relative change falls below ``tol``.
    fista_iter : int
        Monotone-FISTA iterations per class and alternation (warm-started).
    init : {"pca", "random"}
        Initial sub-dictionaries: the class's leading principal directions
        (uncentred SVD) or random unit columns.
    tau, omega : float
        τ and ω of the classifier (eq. 24–26), see :class:`SparseCodeClassifier`.
    code_iter : int
        FISTA iteration cap of the classifier's query coder.
    random_state : int, RandomState or None
        Seeds random initialisation and dead-atom replacement.

    Attributes
    ----------
    dictionary_ : ndarray of shape (D, K)
        Unit-norm atoms, grouped by class.
    atom_classes_ : ndarray of shape (K,)
        Index into ``classes_`` of each atom's class.
    classes_ : ndarray of shape (C,)
    class_mean_codes_ : ndarray of shape (C, K)
        m_i, the mean classifier code (τ-lasso) of each class's training data.
    codes_ : ndarray of shape (n, K)
        The DNP-DL training codes V, in training order.
    objective_ : list of float
        J after every alternation.
    n_iter_ : int
    converged_ : bool
        Whether the objective's relative change fell to ``tol``; False when ``max_iter`` ended the fit.
    classifier_ : SparseCodeClassifier
    """

    def __init__(
        self,
        n_atoms: int | None = None,
        eta: float = 1.0,
        lambda1: float = 0.005,
        lambda2: float = 0.05,
        lambda3: float = 0.05,
        inn_steps: int = 5,
        inn_lambda: float = 0.5,
        inn_eps: float = 1e-5,
        max_iter: int = 20,
        tol: float = 1e-4,
        fista_iter: int = 10,
        init: str = "pca",
        tau: float = 0.001,
        omega: float = 0.05,
        code_iter: int = 500,
        input_power: float = 1.0,
        random_state: int | np.random.RandomState | None = 0,
    ) -> None:
        self.n_atoms = n_atoms
        self.eta = eta
        self.lambda1 = lambda1
        self.lambda2 = lambda2
        self.lambda3 = lambda3
        self.inn_steps = inn_steps
        self.inn_lambda = inn_lambda
        self.inn_eps = inn_eps
        self.max_iter = max_iter
        self.tol = tol
        self.fista_iter = fista_iter
        self.init = init
        self.tau = tau
        self.omega = omega
        self.code_iter = code_iter
        self.input_power = input_power
        self.random_state = random_state

    # ----------------------------------------------------------------- fitting

    def _check_params(self) -> None:
        if self.n_atoms is not None and (not isinstance(self.n_atoms, Integral) or self.n_atoms < 1):
            raise ValueError(f"n_atoms must be None or a positive integer; got {self.n_atoms!r}")
        for name in ("eta", "lambda1", "lambda2", "lambda3", "tol", "tau", "omega"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0; got {getattr(self, name)!r}")
        for name in ("max_iter", "fista_iter", "code_iter"):
            value = getattr(self, name)
            if not isinstance(value, Integral) or value < 1:
                raise ValueError(f"{name} must be a positive integer; got {value!r}")
        if self.init not in ("pca", "random"):
            raise ValueError(f"init must be 'pca' or 'random'; got {self.init!r}")
        # 0 maps every vector to ones (no class told apart), a negative power inverts the counts.
        if not (np.isfinite(self.input_power) and self.input_power > 0):
            raise ValueError(f"input_power must be finite and > 0; got {self.input_power!r}")

    def fit(self, X: np.ndarray, y: np.ndarray) -> "DNPDL":
        """Learn the dictionary from vectors ``X`` (n, D) with labels ``y`` (n,).

        Returns
        -------
        self
        """
        self._check_params()
        X, y = validate_data(self, X, y, dtype=np.float64, ensure_all_finite=True)
        raw = X
        if self.input_power != 1.0:
            # Learn on the same map the classifier applies to queries (see SparseCodeClassifier.input_power).
            X = np.power(np.maximum(X, 0.0), self.input_power)
        check_classification_targets(y)
        self.classes_, labels = np.unique(y, return_inverse=True)
        if self.classes_.size < 2:
            raise ValueError(f"DNPDL needs at least 2 classes; got {self.classes_.size} class")
        rng = check_random_state(self.random_state)

        if self.n_atoms is not None and self.n_atoms * self.classes_.size > MAX_ATOMS:
            raise ValueError(f"n_atoms {self.n_atoms} x {self.classes_.size} classes = "
                             f"{self.n_atoms * self.classes_.size:,} atoms, over the {MAX_ATOMS:,} a dictionary "
                             "may hold (its memory grows with their square)")
        blocks = self._class_blocks(X, labels)
        W = np.hstack([self._initial_atoms(X[b.rows], b.atoms.size, rng) for b in blocks])
        self.atom_classes_ = np.concatenate([np.full(b.atoms.size, c) for c, b in enumerate(blocks)])
        own = self.atom_classes_[None, :] == labels[:, None]
        V = np.zeros((X.shape[0], W.shape[1]))

        self.objective_ = []
        AW = X @ W
        for iteration in range(1, self.max_iter + 1):
            V = self._update_codes(V, W, AW, own, labels, blocks)
            W = self._update_dictionary(X, V, W, blocks, rng)
            AW = X @ W
            self.objective_.append(self._objective(X, AW, V, W, own, labels, blocks))
            logger.debug("DNP-DL iteration %d: objective %.6g", iteration, self.objective_[-1])
            if iteration > 1 and self._converged():
                break
        self.n_iter_ = iteration
        self.converged_ = iteration > 1 and self._converged()
        # The cap, not the tolerance, ends most fits (real MSR-Action3D windows still fell 0.6 % an iteration
        # at 20): say which, so a longer fit is a choice someone can make.
        logger.info(
            "DNP-DL fitted %d atoms for %d classes in %d iterations (objective %.6g; %s)",
            W.shape[1], self.classes_.size, self.n_iter_, self.objective_[-1],
            "converged" if self.converged_ else f"stopped at max_iter, last relative change {self._change():.2g}",
        )
        self.dictionary_ = W
        self.codes_ = V
        self._build_classifier(raw, labels)
        return self

    def _converged(self) -> bool:
        return self._change() <= self.tol

    def _change(self) -> float:
        """The objective's relative change over the last iteration (inf after one)."""
        if len(self.objective_) < 2:
            return float("inf")
        previous, current = self.objective_[-2], self.objective_[-1]
        return abs(previous - current) / max(abs(previous), np.finfo(float).tiny)

    def _class_blocks(self, X: np.ndarray, labels: np.ndarray) -> list[_ClassBlock]:
        blocks, start, capped = [], 0, []
        for c in range(self.classes_.size):
            rows = np.flatnonzero(labels == c)
            # Atoms beyond a class's vectors add no span, only time and memory: 50 atoms per class of
            # MSR-Action3D's s01 took 64 s and 316 MB where its sizes took 10 s.
            size = min(rows.size, DEFAULT_ATOM_CAP if self.n_atoms is None else int(self.n_atoms))
            if self.n_atoms is not None and size < self.n_atoms:
                capped.append(f"{self.classes_[c]} {size}")
            L = inn_laplacian(X[rows], self.inn_steps, self.inn_lambda, self.inn_eps, as_sparse=True)
            bound = 2.0 * float(L.diagonal().max(initial=0.0))
            blocks.append(_ClassBlock(rows, np.arange(start, start + size), L, bound))
            start += size
        if capped:
            logger.info("DNP-DL: %d atoms per class asked, %d classes have fewer training vectors and take one "
                        "atom per vector: %s", self.n_atoms, len(capped), ", ".join(capped))
        return blocks

    def _initial_atoms(self, A: np.ndarray, size: int, rng: np.random.RandomState) -> np.ndarray:
        atoms = rng.standard_normal((A.shape[1], size))
        if self.init == "pca":
            _, _, Vt = np.linalg.svd(A, full_matrices=False)
            n_pc = min(size, Vt.shape[0])
            atoms[:, :n_pc] = Vt[:n_pc].T
        return atoms / np.linalg.norm(atoms, axis=0)

    # ------------------------------------------------------------ coding step

    def _coding_gram(self, W: np.ndarray) -> np.ndarray:
        """P = G + blockdiag(G_jj): the three residual terms are ⟨V P, V⟩ − 2⟨B, V⟩ + const."""
        G = W.T @ W
        return G + G * (self.atom_classes_[:, None] == self.atom_classes_[None, :])

    def _update_codes(
        self,
        V: np.ndarray,
        W: np.ndarray,
        AW: np.ndarray,
        own: np.ndarray,
        labels: np.ndarray,
        blocks: list[_ClassBlock],
    ) -> np.ndarray:
        """Step (a): each class's codes in turn, the others fixed."""
        # H = P + λ2(1+η)I folds the Fisher term's (1+η)‖V_i‖² into the residual terms' Gram matrix.
        H = self._coding_gram(W)
        H[np.diag_indices_from(H)] += self.lambda2 * (1.0 + self.eta)
        smooth_bound = float(np.linalg.eigvalsh(H)[-1])
        V = V.copy()
        total_sum = V.sum(axis=0)
        for block in blocks:
            rows = block.rows
            B = AW[rows] * (1.0 + own[rows])
            other_sum = total_sum - V[rows].sum(axis=0)
            lipschitz = 2.0 * (smooth_bound + self.lambda3 * block.laplacian_bound)
            V[rows] = self._code_class(V[rows], H, B, self.lambda3 * block.laplacian, other_sum, V.shape[0],
                                       lipschitz)
            total_sum = other_sum + V[rows].sum(axis=0)
        return V

    def _code_class(
        self,
        V0: np.ndarray,
        H: np.ndarray,
        B: np.ndarray,
        scaled_laplacian: sp.csr_array,
        other_sum: np.ndarray,
        n_total: int,
        lipschitz: float,
    ) -> np.ndarray:
        """Monotone FISTA on one class's codes, warm-started at ``V0``.

        Parameters
        ----------
        V0 : ndarray of shape (n_i, K)
            The class's current codes.
        H : ndarray of shape (K, K)
            P + λ2(1+η)I (see :meth:`_update_codes`).
        B : ndarray of shape (n_i, K)
            The linear term: the smooth part is ⟨A(Z), Z⟩ − 2⟨B, Z⟩ + λ2 r(s).
        scaled_laplacian : csr_array of shape (n_i, n_i)
            λ3 L_i.
        other_sum : ndarray of shape (K,)
            Column sums of the other classes' codes.
        n_total : int
            Number of training vectors N.
        lipschitz : float
            Upper bound on the smooth part's Lipschitz constant.

        Returns
        -------
        ndarray of shape (n_i, K)

        Notes
        -----
        With A(Z) = Z H + λ3 L_i Z and s = Z's column sums, the part of the
        Fisher term left over is r(s) = ‖s + o‖²/N − 2‖s‖²/n_i, whose gradient
        is one row shared by every sample. A point is carried with A(Z); A is
        linear, so the momentum combination of points needs no matrix product.
        """
        return _code_class_fista(
            np.ascontiguousarray(V0), H, np.ascontiguousarray(B), scaled_laplacian.indptr,
            scaled_laplacian.indices, scaled_laplacian.data, other_sum, n_total, lipschitz,
            self.lambda1, self.lambda2, int(self.fista_iter),
        )

    # -------------------------------------------------------- dictionary step

    def _update_dictionary(
        self,
        X: np.ndarray,
        V: np.ndarray,
        W: np.ndarray,
        blocks: list[_ClassBlock],
        rng: np.random.RandomState,
    ) -> np.ndarray:
        """Step (b): each class's atoms in turn, closed form on the unit sphere."""
        W = W.copy()
        AtV = X.T @ V
        VtV = V.T @ V
        for block in blocks:
            atoms, rows = block.atoms, block.rows
            others = np.ones(W.shape[1], dtype=bool)
            others[atoms] = False
            # E = Āᵀ V^i + A_iᵀ V_i^i with Ā = A − Σ_{j≠i} V^j W_jᵀ.
            E = AtV[:, atoms] - W[:, others] @ VtV[np.ix_(others, atoms)] + X[rows].T @ V[np.ix_(rows, atoms)]
            Q = VtV[np.ix_(atoms, atoms)]
            W_i = W[:, atoms]
            dead = []
            for l in range(atoms.size):
                if Q[l, l] <= 0.0:
                    dead.append(l)
                    continue
                z = E[:, l] - 2.0 * (W_i @ Q[:, l]) + 2.0 * Q[l, l] * W_i[:, l]
                norm = np.linalg.norm(z)
                if norm > 0.0:
                    W_i[:, l] = z / norm
            W[:, atoms] = W_i
            if dead:
                W[:, atoms[dead]] = self._replacement_atoms(X[rows], V[rows], W, len(dead), rng)
        return W

    @staticmethod
    def _replacement_atoms(
        A: np.ndarray, V: np.ndarray, W: np.ndarray, count: int, rng: np.random.RandomState
    ) -> np.ndarray:
        """Directions of the ``count`` worst-reconstructed samples, (D, count) unit columns."""
        residual = A - V @ W.T
        norms = np.linalg.norm(residual, axis=1)
        worst = np.argsort(norms)[::-1][:count]
        atoms = rng.standard_normal((A.shape[1], count))
        usable = norms[worst] > 0
        atoms[:, : usable.sum()] = residual[worst[usable]].T
        return atoms / np.linalg.norm(atoms, axis=0)

    # --------------------------------------------------------------- objective

    def _objective(
        self,
        X: np.ndarray,
        AW: np.ndarray,
        V: np.ndarray,
        W: np.ndarray,
        own: np.ndarray,
        labels: np.ndarray,
        blocks: list[_ClassBlock],
    ) -> float:
        """J of the module docstring, from Gram expansions of the three residual terms."""
        P = self._coding_gram(W)
        reconstruction = 2.0 * np.vdot(X, X) - 2.0 * np.vdot(AW * (1.0 + own), V) + np.vdot(V @ P, V)
        laplacian = sum(float(np.vdot(b.laplacian @ V[b.rows], V[b.rows])) for b in blocks)
        return float(
            reconstruction
            + self.lambda1 * np.abs(V).sum()
            + self.lambda2 * fisher_term(V, labels, self.eta)
            + self.lambda3 * laplacian
        )

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        # Class sub-dictionaries span low-dimensional inputs completely, so every
        # class reconstructs everything: the method needs D ≫ atoms per class,
        # unlike scikit-learn's 2-D blob checks.
        tags.classifier_tags.poor_score = True
        return tags

    # ---------------------------------------------------------- classification

    def _build_classifier(self, X: np.ndarray, labels: np.ndarray) -> None:
        coder = SparseCodeClassifier(
            self.dictionary_,
            self.atom_classes_,
            np.zeros((self.classes_.size, self.dictionary_.shape[1])),
            self.classes_,
            tau=self.tau,
            omega=self.omega,
            max_iter=self.code_iter,
            input_power=self.input_power,
        )
        # The DNP-DL codes are close to the τ-lasso codes: a cheap warm start.
        codes = coder.sparse_code(X, warm_start=self.codes_)
        means = np.stack([codes[labels == c].mean(axis=0) for c in range(self.classes_.size)])
        self.class_mean_codes_ = means
        self.classifier_ = SparseCodeClassifier(
            self.dictionary_, self.atom_classes_, means, self.classes_,
            tau=self.tau, omega=self.omega, max_iter=self.code_iter, input_power=self.input_power,
        )

    def with_decision(self, X: np.ndarray, y: np.ndarray, **params) -> "DNPDL":
        """A copy with other decision parameters (τ, ω, code_iter), over the same learnt dictionary.

        The dictionary and training codes do not depend on them, so the copy
        predicts as a fresh estimator with ``params`` fitted on the same
        ``(X, y)`` would, without learning the dictionary again: validating a
        grid of τ costs one dictionary per fold instead of one per value.

        Parameters
        ----------
        X : ndarray of shape (n, D)
            The training vectors this estimator was fitted on.
        y : ndarray of shape (n,)
            Their labels.
        **params
            Values of :data:`DECISION_PARAMS`.

        Returns
        -------
        DNPDL
            A new fitted estimator; ``self`` is unchanged.
        """
        check_is_fitted(self, "classifier_")
        unknown = sorted(set(params) - set(DECISION_PARAMS))
        if unknown:
            raise ValueError(f"with_decision takes only {', '.join(DECISION_PARAMS)}; got {', '.join(unknown)}")
        X = validate_data(self, X, reset=False, dtype=np.float64)
        if X.shape[0] != self.codes_.shape[0]:
            raise ValueError(f"X must be the {self.codes_.shape[0]} training vectors; got {X.shape[0]} rows")
        labels = np.searchsorted(self.classes_, y)
        if not np.array_equal(self.classes_[np.minimum(labels, self.classes_.size - 1)], y):
            raise ValueError("y has labels this estimator was not fitted on")
        # A shallow copy shares the (never modified) dictionary and codes with self.
        model = copy.copy(self).set_params(**params)
        model._check_params()
        model._build_classifier(X, labels)
        return model

    def sparse_code(self, X: np.ndarray, warm_start: np.ndarray | None = None) -> np.ndarray:
        """Classifier codes argmin ‖h − Dv‖² + τ‖v‖₁ of rows ``X`` (n, D) → (n, K)."""
        check_is_fitted(self, "classifier_")
        return self.classifier_.sparse_code(X, warm_start)

    def residuals(self, X: np.ndarray) -> np.ndarray:
        """Class residuals e_i (eq. 25) of rows ``X`` (n, D) → (n, C)."""
        check_is_fitted(self, "classifier_")
        X = validate_data(self, X, reset=False, dtype=np.float64)
        return self.classifier_.residuals(X)

    def predict(self, X: np.ndarray) -> np.ndarray:
        """classes_[argmin_i e_i], shape (n,)."""
        E = self.residuals(X)
        return self.classes_[np.argmin(E, axis=1)]

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        """−E, shape (n, C); for two classes (scikit-learn's binary convention)
        log(e_0/e_1), shape (n,), positive for classes_[1] and equal to the
        log-odds of :meth:`predict_proba`."""
        E = self.residuals(X)
        if E.shape[1] != 2:
            return -E
        floored = np.maximum(E, np.finfo(float).tiny)
        return np.log(floored[:, 0]) - np.log(floored[:, 1])

    def confidence(self, X: np.ndarray) -> np.ndarray:
        """Relative margin (e_second − e_best)/e_second in [0, 1], shape (n,)."""
        return SparseCodeClassifier.confidence_from_residuals(self.residuals(X))

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Inverse-residual class scores (rank-preserving, uncalibrated), shape (n, C)."""
        return SparseCodeClassifier.proba_from_residuals(self.residuals(X))
