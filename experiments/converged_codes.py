"""The classifier's "exact" decision solves run to more FISTA steps than its 500, closer to the lasso's minimum.

    TABOW_CODE_STEPS=3000 python experiments/converged_codes.py eval msr-action3d --data ../shared/data \\
        --protocol as-cross-subject --methods ta-bow+dnp-dl --json msr-3000.json   # ~25 min

Runs ``tabow`` (any of its commands and arguments) with every sparse code of 500 steps or more (the clip
evaluations' predictions, the class mean codes, the null threshold's calibration) given
``TABOW_CODE_STEPS`` steps instead (default 3000); DNP-DL's own short inner solves and the live engine's
few warm-started steps are left as they are.  At the paper's τ = 0.001 the 500-step solve ends at its cap,
short of the minimum (README, *Where we lose*): this measures what that costs a protocol.
"""

from __future__ import annotations

import os
import sys

import numpy as np

import tabow.models.classifier as classifier
from tabow.tools.cli import main

STEPS = int(os.environ.get("TABOW_CODE_STEPS", "3000"))
EXACT_STEPS = 500
_code = classifier.SparseCodeClassifier._code


def _longer_code(self, correlations, warm_start, max_iter, tol, dtype=np.float64):
    steps = self.max_iter if max_iter is None else max_iter
    return _code(self, correlations, warm_start, STEPS if steps >= EXACT_STEPS else steps, tol, dtype)


# Replaced before any worker forks, so the evaluation's processes run the longer solves too.
classifier.SparseCodeClassifier._code = _longer_code

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
