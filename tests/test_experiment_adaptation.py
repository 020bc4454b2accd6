"""Experiment 3 (adaptation): the response to a moved marker, from a record alone.

The record is built so that every reported figure is known: the true marker jumps by d at the
displacement, then the arm brings it back by 90 % of d in 3 s (motion −0.9 d: 180°,
compensation 0.9); the belief moves by a known Δμ while the believed hand g_v(μ) sits a known
vector away from the nominal model's hand at the recorded encoders.
"""

from __future__ import annotations

import numpy as np
import pytest

from experiments import adaptation
from kinematics import nominal_model
from protocols import keys
from protocols.joints import PARTS, joint_id
from protocols.messages import Belief, EyeDetection, JointState, Observation, WorldTruth
from robot_sim.poses import SEED_START_POSE_DEG, radians
from tests.experiment_records import Marks, write_record

TARGET = np.array(adaptation.DEFAULT_TARGET)
D = np.array([0.0, -0.04, 0.0])  # the marker's jump, root frame (m)
JOINTS = ["torso/torso_yaw", "right_arm/shoulder_roll", "right_arm/shoulder_yaw", "right_arm/elbow"]
DELTA_MU = np.radians([1.0, -2.0, 0.5, 3.0])
PERCEIVED = np.array([0.0, -0.03, 0.01])  # g_v(μ) − g_v(s_p) after the jump (m)
T_START, T_D, T_END = 2.0, 5.0, 12.0
Q = radians(SEED_START_POSE_DEG)


def marker(t: float) -> np.ndarray:
    if t < T_D:
        return TARGET.copy()
    return TARGET + D - 0.9 * D * min((t - T_D) / 3.0, 1.0)


def messages():
    out = []
    seen = EyeDetection(True, 100.0, 100.0, 5.0)
    hand = nominal_model().marker_position("right", Q)
    mu0 = np.array([Q.get(j, 0.0) for j in JOINTS])
    for k, t in enumerate(np.arange(0.0, 13.0, 0.01)):
        for part in ("torso", "right_arm"):
            names = list(PARTS[part])
            position = [Q.get(joint_id(part, n), 0.0) for n in names]
            state = JointState(t, k, names, position, [0.0] * len(names))
            out.append((t, keys.state(keys.DEFAULT_ROBOT, part), state))
        truth = WorldTruth(t, k, marker(t).tolist(), [0.0, -0.1, 0.0], [0.3, 0.0, 0.0])
        out.append((t, keys.world_truth(keys.DEFAULT_ROBOT), truth))
        if k % 2 == 0:  # beliefs at 50 Hz
            after = t >= T_D
            mu = mu0 + (DELTA_MU * min((t - T_D) / 2.0, 1.0) if after else 0.0)
            predicted = hand + (PERCEIVED if after else 0.0)
            belief = Belief(
                t=t,
                seq=k,
                controller="arm",
                space="3d",
                joints=JOINTS,
                mu=mu.tolist(),
                mu_dot=[0.0] * 4,
                action=[0.0] * 4,
                encoders=mu0.tolist(),
                free_energy=1.0,
                error_proprio=(mu0 - mu).tolist(),
                error_dynamics=[0.0] * 4,
                hand_predicted=predicted.tolist(),
                hand_seen=marker(t).tolist(),
                attractor=TARGET.tolist(),
            )
            out.append((t, keys.belief("arm"), belief))
        if k % 3 == 0:  # stereo observations at 33 Hz
            obs = Observation(t, k, seen, seen, marker(t).tolist())
            out.append((t, keys.VISION_HAND, obs))
    marks = Marks("adaptation")
    marks.add(0.5, "start", detail={"seed": 1, "marker_offset": [0.005, -0.026, -0.034]})
    mark = {"trial": 0, "condition": "left", "space": "3d", "target": TARGET.tolist()}
    marks.add(T_START, "trial_start", **mark)
    marks.add(T_D - 0.004, "event", trial=0, condition="left", detail={"offset": [0, 0, 0]})
    marks.add(T_END, "trial_end", **mark)
    return out + marks.messages


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    return write_record(tmp_path_factory.mktemp("adaptation") / "record.mcap", messages())


def test_motion_against_the_displacement_and_the_belief_drift(record):
    results = adaptation.summarize(record)
    assert results["settings"]["seed"] == 1
    (left,) = results["displacements"]
    np.testing.assert_allclose(left["displacement_cm"], 100 * D, atol=1e-9)
    np.testing.assert_allclose(left["motion_cm"], -90 * D, atol=1e-6)
    assert left["angle_deg"] == pytest.approx(180.0, abs=1e-3)
    assert left["compensation"] == pytest.approx(0.9, abs=1e-6)
    assert left["error_before_cm"] == pytest.approx(0.0, abs=1e-9)
    assert left["final_error_cm"] == pytest.approx(0.4, abs=1e-6)
    np.testing.assert_allclose(left["belief_drift_deg"], np.degrees(DELTA_MU), atol=1e-6)
    np.testing.assert_allclose(left["final_proprio_error_deg"], -np.degrees(DELTA_MU), atol=1e-6)
    np.testing.assert_allclose(left["perceived_hand_offset_cm"], 100 * PERCEIVED, atol=1e-6)
    along = 100 * PERCEIVED @ D / np.linalg.norm(D)
    assert left["perceived_drift_along_d_cm"] == pytest.approx(along, abs=1e-6)
    assert results["opposite"] == 1
    table = adaptation.report(results)
    assert "left" in table and "180°" in table and "0.90" in table


def test_figure(record, tmp_path):
    path = adaptation.figure(record, tmp_path / "adaptation.png", "test")
    assert path.stat().st_size > 10_000


def test_options():
    opts = adaptation.AdaptationOptions.parse(["--displacements", "finger", "--target", "0,0.1,0"])
    assert (opts.displacements, opts.target) == (["finger"], [0.0, 0.1, 0.0])
    for bad in (["--displacements", "nose"], ["--target", "1,2"], ["--adapt", "0"]):
        with pytest.raises(SystemExit):
            adaptation.AdaptationOptions.parse(bad)
