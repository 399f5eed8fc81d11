"""Modeling errors of Sec 10.3, (59)-(65) (conventions §6).

The controller believes a wrong model (``mde``, ``mre``, ``dhe``, ``qe``, ``je``, ``te``);
the plant stays true except for ``ce``, which changes what the plant executes.
"""

from __future__ import annotations

import numpy as np

from .robot import RobotModel
from .spatial import Array, compact_to_matrix, matrix_to_compact

__all__ = [
    "DH_PATTERN_A",
    "DH_PATTERN_D",
    "ERROR_KEYS",
    "JE_PATTERN",
    "JE_PATTERN_FEATURES",
    "SIGMA",
    "SIGMA_FEATURES",
    "commanded_for",
    "executed",
    "perturb_cMe",
    "perturb_dh",
    "perturb_jacobian",
    "perturb_q",
    "perturb_rate",
]

ERROR_KEYS = ("ce", "te", "mde", "mre", "dhe", "qe", "je")

SIGMA = np.array([-1.0, 1.0, -1.0, -1.0, -1.0, 1.0])
DH_PATTERN_D = np.array([-1.0, -1.0, 1.0, -1.0, 1.0, 1.0])
DH_PATTERN_A = np.array([-1.0, 1.0, -1.0, 1.0, -1.0, 1.0])
JE_PATTERN = np.array(
    [
        [-1, -1, -1, 1, 1, -1],
        [-1, 1, 1, -1, 1, 1],
        [1, -1, -1, 1, -1, -1],
        [-1, 1, 1, -1, 1, 1],
        [1, 1, -1, 1, 1, -1],
        [1, 1, -1, 1, 1, 1],
    ],
    dtype=float,
)

# The patterns over the features, for IBVS's 8 (docs/beyond.md): (61) acts on each feature's
# rate and (65) on each row of J_s, and the paper gives their signs for PBVS's 6. Feature i
# takes the sign of feature i mod 6, the rule that continues the paper's patterns with period
# 6 (the first 6 rows are the paper's, bit for bit; the 4th point's x, y take the 1st point's
# signs). Joint-space errors (ce, qe: 6 joints) keep SIGMA.
MAX_FEATURES = 8
SIGMA_FEATURES = SIGMA[np.arange(MAX_FEATURES) % 6]
JE_PATTERN_FEATURES = JE_PATTERN[np.arange(MAX_FEATURES) % 6]


def executed(commanded: Array, ce: Array | float) -> Array:
    """(59)/(60): what the low-level controller executes, commanded + ce sigma o |commanded|."""
    return commanded + np.asarray(ce)[..., None] * SIGMA * np.abs(commanded)


def commanded_for(executed_value: Array, ce: Array | float) -> Array:
    """The inverse of :func:`executed`: the command whose execution is ``executed_value``."""
    g = np.asarray(ce)[..., None] * SIGMA
    return executed_value / np.where(executed_value >= 0.0, 1.0 + g, 1.0 - g)


def perturb_rate(rate: Array, te: Array | float) -> Array:
    """(61): the target-motion estimate ds/dt + te sigma o |ds/dt| (rate (..., nf), nf <= 8:
    the first nf signs of :data:`SIGMA_FEATURES`)."""
    rate = np.asarray(rate)
    sig = SIGMA_FEATURES[: rate.shape[-1]]
    return rate + np.asarray(te)[..., None] * sig * np.abs(rate)


def perturb_cMe(cMe: Array, mde: float, mre: float) -> Array:
    """(62): cMe + [mde [1 -1 1], mre [1 -1 -1]] in compact notation."""
    delta = np.array([mde, -mde, mde, mre, -mre, -mre])
    return compact_to_matrix(matrix_to_compact(cMe) + delta)


def perturb_dh(model: RobotModel, dhe: float) -> RobotModel:
    """(63): d and a scaled by (1 + dhe pattern)."""
    return model.replace(
        d_m=model.d_m * (1.0 + dhe * DH_PATTERN_D), a_m=model.a_m * (1.0 + dhe * DH_PATTERN_A)
    )


def perturb_q(q: Array, qe: Array | float) -> Array:
    """(64): the controller's q = true q + qe sigma."""
    return q + np.asarray(qe)[..., None] * SIGMA


def perturb_jacobian(J: Array, je: Array | float) -> Array:
    """(65): J_s + je P o |J_s| (J (..., nf, 6), nf <= 8: the first nf rows of
    :data:`JE_PATTERN_FEATURES`)."""
    J = np.asarray(J)
    P = JE_PATTERN_FEATURES[: J.shape[-2]]
    return J + np.asarray(je)[..., None, None] * P * np.abs(J)
