"""Learned precisions on the simulated robot: a lockstep 3-D reach (``aicub experiment prism``,
one vertex, the real-robot discrepancy) with ``learn_precisions`` on in the arm and the head.

A clean reach must reach as with learning off and raise no flag: every learned variance then
stays at its floor, the configured one, so F and its gradients are those of fixed variances
at every tick, to 1 ulp (the plant's test shows the same final errors to 10⁻⁹ m). The encoders'
velocity against the command, the stuck-encoder cue, is recomputed from the record and
printed against its bound.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from components.active_inference import params
from components.analysis.series import load_run
from deploy.harness import ROOT

pytestmark = pytest.mark.slow

VERTEX = "-0.325 0.10 0.20"


def efference_rms(run, belief, filter_s: float, period: float) -> np.ndarray:
    """Per belief joint, the largest low-passed RMS (rad/s) of the encoders' velocity against
    the action commanded at the tick before, as the controller filters it."""
    velocities = []
    for joint in belief.joints:
        part, _, name = joint.partition("/")
        series = run.joints[part]
        rows = np.clip(np.searchsorted(series.t, belief.t - 1e-9), 0, len(series.t) - 1)
        velocities.append(series.velocity[rows, series.names.index(name)])
    residual = np.array(velocities).T[1:] - belief.action[:-1]
    alpha, mean_square, worst = period / filter_s, np.zeros(residual.shape[1]), 0.0
    for row in residual:
        mean_square = mean_square + alpha * (row**2 - mean_square)
        worst = np.maximum(worst, mean_square)
    return np.sqrt(worst)


def test_a_lockstep_reach_with_learned_precisions_reaches_and_raises_no_flag(tmp_path):
    targets = tmp_path / "targets.txt"
    targets.write_text(VERTEX + "\n")
    out = tmp_path / "runs"
    learning = ["--set", "learn_precisions=true", "--head-set", "learn_precisions=true"]
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "deploy.cli",
            "experiment",
            "prism",
            "--vertices",
            str(targets),
            "--controllers",
            "active-inference",
            *learning,
            "--trial-timeout",
            "12",
            "--settle",
            "1",
            "--out",
            str(out),
            "--quiet",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=400,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    (results_file,) = out.glob("*/results.json")
    results = json.loads(results_file.read_text())
    (vertex,) = results["active-inference"]["vertices"]
    assert vertex["reached"] and vertex["error_cm"] < 0.5, vertex
    run = load_run(results["record"])
    arm, head = run.beliefs["arm_ai"], run.beliefs["head"]
    assert arm.learned and head.learned
    assert arm.fault_spans() == {} and head.fault_spans() == {}
    arm_params = params.load("arm")
    np.testing.assert_allclose(arm.sigma_proprio, arm_params.sigma_p, rtol=1e-12)
    # Σ_v: while vision's first frames arrive (the first 0.1 s) a missed one raises it a step
    # or two (×1.22 measured); after, at its floor like every Σ (exp(ln Σ): to 1 ulp).
    settled = arm.t > 0.5
    assert np.all(arm.sigma_visual <= 1.25 * arm_params.sigma_v_3d)
    np.testing.assert_allclose(arm.sigma_visual[settled], arm_params.sigma_v_3d, rtol=1e-12)
    np.testing.assert_allclose(head.sigma_proprio, params.load("head").sigma_p, rtol=1e-12)
    rms = efference_rms(run, arm, arm_params.precision_filter_s, arm_params.period)
    bound = np.sqrt(arm_params.fault_ratio) * arm_params.efference_floor_deg_s
    print(
        f"\nreached in {vertex['time_s']} s, seen error {vertex['error_cm']} cm; encoder velocity "
        f"against the command, worst filtered RMS {np.degrees(rms).round(2)} °/s "
        f"(bound {bound:.2f} °/s)"
    )
    assert np.all(np.degrees(rms) < bound)
