"""MSRC-12's development persons with PCA in place of LPP (as ``msr_projection.py`` does for ``tabow eval``).

    python experiments/msrc_projection.py --data ../shared/data --fold 0 \\
        '{"dnpdl_atoms": [40], "feature_ensembles": [true], "taus": [0.001], "dev_rotation": true}'

Runs ``msrc_dev.py`` (the same arguments) with the featurizer's LPP step replaced by the top principal axes
of the same frames. The live frame kernel applies whatever projection the featurizer learnt, so a model
trained so would serve unchanged.
"""

from __future__ import annotations

import msrc_dev
import tabow.models.frames as frames
from msr_projection import PrincipalProjection

if __name__ == "__main__":
    frames.LocalityPreservingProjection = PrincipalProjection
    msrc_dev.main()
