"""DNP-DL deciding with FDDL's local classifier: each class codes the query over its own atoms alone.

    python experiments/msr_local_coding.py eval msr-action3d --data ../shared/data \\
        --protocol as-cross-subject --methods ta-bow+dnp-dl --json msr-local.json   # ~20 min

Runs ``tabow eval`` (any of its arguments) with the classifier of DESIGN §4.9 (one code over the whole
dictionary, each class's residual over its part of that code) replaced by the other scheme of FDDL (Yang et
al., IJCV 2014, §4.2): for each class i, α_i = argmin ‖h − D_i α‖² + τ‖α‖₁ over D_i alone, and
e_i = ‖h − D_i α_i‖² + τ‖α_i‖₁ + ω‖α_i − m_i‖², m_i the mean of class i's training vectors' local codes.
A global code lets atoms of several classes share a query; a class whose atoms alone explain it well
is what the local rule asks for, which FDDL found better when each class has few training samples (an
MSR-Action3D AS set has about 15 per class). The dictionary is learnt as always; τ and ω are chosen over
the same grids. Offline only: the live engine codes globally.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field

import numpy as np

import tabow.models.dictionary as dictionary
from tabow.models.classifier import SparseCodeClassifier
from tabow.models.lasso import fista
from tabow.tools.cli import main


@dataclass
class LocalCodeClassifier(SparseCodeClassifier):
    """:class:`SparseCodeClassifier` whose codes and residuals come class by class (FDDL's local classifier).

    A row's code ``(K,)`` holds each class's local code in that class's atoms; ``class_mean_codes`` restricted
    to a class's atoms is its mean local code.
    """

    blocks_: list = field(init=False, repr=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        self.blocks_ = []
        for c in range(self.classes.shape[0]):
            atoms = self.class_atoms_[self.class_starts_[c]:self.class_starts_[c + 1]]
            part = self.dictionary[:, atoms]
            gram = part.T @ part
            lipschitz = 2.0 * float(np.linalg.eigvalsh(gram)[-1])
            self.blocks_.append((atoms, part, gram * (2.0 / lipschitz), lipschitz))

    def code_and_residuals(self, X, warm_start=None, max_iter=None, tol=None, single=False):
        X = self._check(X)
        budget, tol = self.max_iter if max_iter is None else max_iter, self.tol if tol is None else tol
        V = np.zeros((X.shape[0], self.dictionary.shape[1]))
        E = np.empty((X.shape[0], self.classes.shape[0]))
        for c, (atoms, part, step_gram, lipschitz) in enumerate(self.blocks_):
            code = fista(np.zeros((X.shape[0], len(atoms))), X @ part, step_gram, lipschitz, self.tau, budget, tol)
            V[:, atoms] = code
            residual = X - code @ part.T
            to_mean = code - self.class_mean_codes[c, atoms]
            E[:, c] = (np.einsum("ij,ij->i", residual, residual) + self.tau * np.abs(code).sum(axis=1)
                       + self.omega * np.einsum("ij,ij->i", to_mean, to_mean))
        return V, E

    def sparse_code(self, X, warm_start=None, max_iter=None, tol=None):
        return self.code_and_residuals(X, None, max_iter, tol)[0]


if __name__ == "__main__":
    dictionary.SparseCodeClassifier = LocalCodeClassifier
    sys.exit(main(sys.argv[1:]))
