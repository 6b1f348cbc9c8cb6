"""Baselines the paper compares against (skinning-based, direct 3D regressors, image-transfer variants).

Use :func:`get_baseline` by name (the keys of :data:`BASELINES`), or the
entry points :func:`fit_baseline` / :func:`predict_baseline`. The network
ablations of the image-transfer model are training-config overrides: :data:`NETWORK_ABLATIONS`.
"""

from skinfree.baselines.ablations import NETWORK_ABLATIONS, ablation_overrides
from skinfree.baselines.registry import (BASELINES, Baseline, BaselineInfo, baseline_names, fit_baseline, get_baseline,
                                         load_any, predict_baseline)

__all__ = [
    "BASELINES",
    "NETWORK_ABLATIONS",
    "ablation_overrides",
    "Baseline",
    "BaselineInfo",
    "baseline_names",
    "fit_baseline",
    "get_baseline",
    "load_any",
    "predict_baseline",
]
