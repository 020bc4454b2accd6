"""Experiments 1, 2, 3 and 5 end to end, one test each, cut to one short trial, through ``aicub
experiment``: the real deployment under the supervisor, the robot, vision, controllers and the
recorder; results from the records, checked against what the simulator itself says (the
encoder noise it was asked for, the size of the marker move) and recomputed by
``aicub metrics``."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from components.analysis.series import load_run
from deploy.harness import ROOT
from experiments import adaptation, moving, noise, poc2d

pytestmark = pytest.mark.slow

REACH = ["--trials", "1", "--targets", "145,110", "--timeout", "12", "--hold", "0.5"]


def experiment(out, *args: str) -> dict:
    done = subprocess.run(
        [sys.executable, "-m", "deploy.cli", "experiment", *args, "--out", str(out), "--quiet"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    (results,) = out.glob("*/results.json")
    return json.loads(results.read_text())


def test_experiment_1_reaches_with_both_sensors_and_the_torso_locked(tmp_path):
    results = experiment(tmp_path / "poc2d", "poc2d", "--modalities", "both", *REACH)
    both = results["conditions"]["both"]
    assert (both["trials"], both["reached"]) == (1, 1)
    # reached = inside the 5 px disk once; the error over the short hold may sit just outside
    assert both["final_error_px"]["mean"] < 2 * poc2d.reach2d.REACHED_PX
    (record,) = results["records"]
    run = load_run(record)
    torso = run.joints["torso"].position
    assert np.ptp(torso, axis=0).max() < np.radians(0.5)  # locked
    assert poc2d.summarize([record])["conditions"] == results["conditions"]
    done = subprocess.run(
        [sys.executable, "-m", "deploy.cli", "metrics", record],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0 and "1/1 (100 %)" in done.stdout, done.stdout + done.stderr


def test_experiment_1_a_far_target_ends_on_the_seen_hand(tmp_path):
    # 90 px from the start on the real-robot body of seed 0: without the learned visual
    # offset the reach rested at the encoders/vision compromise, 3.1 px off (measured)
    far = ["--trials", "1", "--targets", "229,58", "--timeout", "12", "--hold", "3"]
    results = experiment(tmp_path / "poc2d", "poc2d", "--modalities", "both", *far)
    both = results["conditions"]["both"]
    assert (both["trials"], both["reached"]) == (1, 1)
    assert both["final_error_px"]["mean"] < 2.0


def test_experiment_2_noise_reaches_the_beliefs_encoders_only(tmp_path):
    # 10° of encoder noise on the belief's encoders (s_p), and only there: consecutive
    # readings 10 ms apart differ by σ√2 (the arm moves 0.1° in 10 ms at most)
    results = experiment(tmp_path / "noise", "noise", "--noise-deg", "10", *REACH)
    (condition,) = results["conditions"].values()
    assert condition["trials"] == 1
    (record,) = results["records"]
    joints = load_run(record).joints
    arm = np.degrees(np.diff(joints["right_arm"].position, axis=0).std(axis=0))
    noisy = [1, 2, 3]  # shoulder_roll, shoulder_yaw, elbow
    assert arm[noisy] == pytest.approx([10.0 * np.sqrt(2)] * 3, rel=0.2)
    assert np.delete(arm, noisy).max() < 0.1
    assert np.degrees(joints["torso"].position.std(axis=0)).max() < 0.1
    assert noise.summarize([record])["conditions"] == results["conditions"]


def test_experiment_3_a_moved_marker_moves_the_arm_the_other_way(tmp_path):
    # the marker moved 4 cm to the left on the hand
    results = experiment(
        tmp_path / "adaptation",
        "adaptation",
        "--displacements",
        "left",
        "--baseline",
        "2.5",
        "--adapt",
        "5",
    )
    (left,) = results["displacements"]
    assert left["displacement_norm_cm"] == pytest.approx(4.0, abs=0.1)
    assert left["angle_deg"] > 120.0 and left["compensation"] > 0.3
    assert adaptation.summarize(results["record"])["displacements"] == results["displacements"]


def test_experiment_5_the_head_tracks_the_object_and_the_hand_comes_into_view(tmp_path):
    results = experiment(tmp_path / "moving", "moving", "--spaces", "3d", "--duration", "8")
    run = results["runs"]["3d"]
    assert run["head"]["seen_fraction"] > 0.8
    arm = run["arms"]["right"]
    assert arm["seen_at_start"] is False and arm["enters_view_s"] is not None
    assert moving.summarize(results["records"])["runs"] == results["runs"]


def test_experiment_5_in_2d_both_arms_come_into_view_and_touch_the_object(tmp_path):
    results = experiment(tmp_path / "moving", "moving", "--spaces", "2d", "--duration", "22")
    arms = results["runs"]["2d"]["arms"]
    for arm in ("right", "left"):
        assert arms[arm]["seen_at_start"] is False
        assert arms[arm]["enters_view_s"] < 3.0, arm
        touch = arms[arm]["touch"]
        assert touch["first_contact_s"] is not None, f"the {arm} hand never touched the object"
        assert touch["stopped_fraction"] == 1.0
        assert arms[arm]["final_true_distance_cm"] < 10.0
