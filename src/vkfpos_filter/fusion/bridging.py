"""Steps without a relative pose, bridged: the motion a constant-velocity prior gives from the steps before.

The one policy for every missing step: a geometric RPR that could not answer, or a step that no pair of
readable frames covers (:func:`vkfpos_filter.localization.pipeline.predict`). The filter, the smoother and
dead-reckoning take the bridged steps as any other (:func:`vkfpos_filter.fusion.inputs.vector_inputs`), and
so does the Localizer (:class:`vkfpos_filter.localization.online_frames.OnlineFrames`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["bridged_motion", "VAGUE_MOTION_VAR", "MIN_BRIDGE_PAIRS", "MIN_CHANGE_SHARE"]

#: Per-axis variances (m^2, rad^2) of a step bridged before any relative pose was seen: vague, so that the
#: APR carries those frames.
VAGUE_MOTION_VAR = 1.0
#: Consecutive valid steps a bridge needs before it estimates how fast the motion changes.
MIN_BRIDGE_PAIRS = 5
#: The least share of the steps' spread of change taken as true change (bridged_motion).
MIN_CHANGE_SHARE = 0.25
_CHI2_1_MEDIAN = 0.45493642311957283


def bridged_motion(pose: np.ndarray, var: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The motions of one sequence with each step that has no relative pose bridged.

    The RPR filter has no velocity state, so a missing step k takes the motion a constant-velocity prior
    gives from the steps before it. Per axis of the pose vector, let the per-step motion be a random walk,
    ``u_{i+1} = u_i + a_i`` with ``a_i ~ N(0, D)``; from the last valid step j (motion u_j, variance V_j)::

        u_k ~ N(u_j, V_j + (k - j) D)

    D is estimated on the valid consecutive steps before k, robustly, net of the steps' own noise:
    ``D = max(s - median(V_i + V_{i+1}), MIN_CHANGE_SHARE s)``, ``s = median((u_{i+1} - u_i)^2) / chi2_1
    median`` (the floor keeps a bridge from trusting the last motion where the steps' noise hides the
    change). Before any valid
    step (or with fewer than MIN_BRIDGE_PAIRS pairs to estimate D) the step is zero motion with
    VAGUE_MOTION_VAR. Every bridged step depends on earlier steps only (the causal filter stays causal).

    Parameters
    ----------
    pose : ndarray of shape (M, 6)
        Pose vectors of the steps (any value where not valid).
    var : ndarray of shape (M, 6)
        Their per-axis variances (scaled).
    valid : ndarray of bool, shape (M,)

    Returns
    -------
    pose, var : ndarray of shape (M, 6)
    """
    pose, var = pose.copy(), var.copy()
    pairs = valid[:-1] & valid[1:]
    change = np.diff(pose, axis=0) ** 2
    noise = var[:-1] + var[1:]
    last = -1
    for k in range(len(valid)):
        if valid[k]:
            last = k
            continue
        before = np.flatnonzero(pairs[: max(last, 0)])
        if last < 0 or len(before) < MIN_BRIDGE_PAIRS:
            pose[k], var[k] = 0.0, VAGUE_MOTION_VAR
            continue
        spread = np.median(change[before], axis=0) / _CHI2_1_MEDIAN  # of (u_{i+1} - u_i), noise included
        D = np.maximum(spread - np.median(noise[before], axis=0), MIN_CHANGE_SHARE * spread)
        pose[k] = pose[last]
        var[k] = var[last] + (k - last) * D
    return pose, var
