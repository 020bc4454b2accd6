"""Errors to the target over time, from a run's series (pure numpy).

For an arm controller the error is the distance between a hand and the attractor's target
point ρ₁..ρ_K, in the belief's space (m in 3-D, px in 2-D), at each belief update:

- ``seen``: ‖s_v − ρ‖, the hand as the controller saw it (the paper's measure: in experiment 4
  the RMS of the stereo-seen hand to the target);
- ``predicted``: ‖g_v(μ) − ρ‖, where the controller believes its hand is;
- ``truth``: ‖hand marker (simulator ground truth) − ρ‖, 3-D only, the truth interpolated
  linearly at the belief times.

For the head, the error is the distance of its tracked target's left-eye pixel (the head's
Belief s_v: the object, or a hand) from the principal point (cx, cy) (px): the head's
attractor pulls the target to the image centre.
"""

from __future__ import annotations

import numpy as np

from components.analysis.series import BeliefSeries, TruthSeries
from kinematics import PinholeCamera


def distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise Euclidean distance of two (N, K) arrays; NaN where either row has a NaN."""
    return np.sqrt(np.sum((np.asarray(a) - np.asarray(b)) ** 2, axis=1))


def interpolate(t: np.ndarray, times: np.ndarray, values: np.ndarray) -> np.ndarray:
    """(len(t), K) ``values`` (rows at ``times``) linearly interpolated at ``t``."""
    return np.column_stack([np.interp(t, times, values[:, k]) for k in range(values.shape[1])])


def target_errors(belief: BeliefSeries, truth: TruthSeries | None = None) -> dict[str, np.ndarray]:
    """Label → (N,) distance to the target at ``belief.t`` (m or px; see the module doc)."""
    target = belief.target
    errors = {
        "seen": distance(belief.hand_seen, target),
        "predicted": distance(belief.hand_predicted, target),
    }
    if belief.space == "3d" and truth is not None and belief.arm is not None and len(truth.t):
        hand = interpolate(belief.t, truth.t, truth.hand(belief.arm))
        errors["truth"] = distance(hand, target)
    return errors


def centring_error(pixels: np.ndarray, camera: PinholeCamera) -> np.ndarray:
    """(N,) distance (px) of left-eye pixels (N, ≥2: u, v first) from the principal point;
    NaN where unseen."""
    return distance(pixels[:, :2], np.broadcast_to(camera.centre, (len(pixels), 2)))
