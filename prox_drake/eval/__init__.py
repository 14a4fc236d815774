"""Evaluation: metrics (``metrics``: PJE, V2V, Procrustes, penetration, contact, jitter,
foot skating), the dataset-level evaluator (``evaluation``: with or without ground truth) behind
programs/evaluate.py, and its PNG figures (``plots``, matplotlib; imported on demand)."""

from prox_drake.eval.metrics import (
    contact_scores,
    foot_skating,
    jitter,
    mean_point_error_mm,
    p_pje,
    p_v2v,
    penetration,
    pje,
    procrustes_align,
    umeyama,
    v2v,
)

__all__ = [
    "contact_scores", "foot_skating", "jitter", "mean_point_error_mm", "p_pje", "p_v2v",
    "penetration", "pje", "procrustes_align", "umeyama", "v2v",
]
