"""``aicub experiment faults`` cut to one seed, two kinds, three short trials per controller:
``results.json``'s layout as the issue's contract has it, and its numbers recomputed here
from the record alone (the marks, the SensorFault onsets, the seen hand) without the
experiment's code."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from components.records.reader import Recording
from deploy.harness import ROOT
from experiments import faults
from protocols import keys
from protocols.messages import Belief, ExperimentEvent, Observation, SensorFault

#: The default three: two of the same kind (active inference), swapped in by component.
CONTROLLERS = faults.CONTROLLERS
KINDS = ("encoder_bias", "eye_black")
ONSET_S, FAULT_S, TRIAL_S = 0.4, 0.8, 2.0
KIND_KEYS = {"trials", "reached", "mean_error_cm", "precision_drop", "detect_s", "recover_s"}


def test_the_plan_puts_clean_trials_first_and_among_the_faults():
    assert faults.trial_plan(["a", "b"], 1) == [None, "a", "b"]
    assert faults.trial_plan(list("abcdef"), 2) == [None, *"abc", None, *"def"]
    assert faults.trial_plan(["a"], 0) == ["a"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--kinds", "encoder_melted"], "expected fault kinds among"),
        (["--controllers", "active-inference,active-inference"], "each once"),
        (["--fault-joint", "right_arm/knee"], "unknown joint 'right_arm/knee'"),
        (["--onset", "5", "--fault-duration", "3", "--trial-s", "6"], "--onset + --fault"),
        (["--bias-deg", "inf"], "--bias-deg inf: not a finite angle"),
        (["--controllers", "ik", "--set", "sigma_p=-1"], "ik: arm.sigma_p: must be positive"),
    ],
)
def test_bad_options_are_refused_before_anything_starts(argv, message, capsys):
    with pytest.raises(SystemExit):
        faults.FaultsOptions.parse(argv)
    assert message in capsys.readouterr().err


def independent(record: Path) -> dict[str, dict]:
    """Per controller: the clean trials, and per kind the trials, the reached ones and the
    final seen errors (cm, RMS over each trial's last second), from the raw messages."""
    marks, onsets, hands, beliefs = [], [], [], []
    for m in Recording(record).messages():
        msg = m.message
        if isinstance(msg, ExperimentEvent) and msg.kind in ("trial_start", "trial_end"):
            marks.append(msg)
        elif isinstance(msg, SensorFault) and msg.phase == "onset":
            onsets.append(msg)
        elif m.key == keys.VISION_HAND and isinstance(msg, Observation):
            hands.append(msg)
        elif isinstance(msg, Belief):
            beliefs.append(msg)
    out: dict[str, dict] = {}
    starts = {(e.condition, e.trial): e for e in marks if e.kind == "trial_start"}
    for end in (e for e in marks if e.kind == "trial_end"):
        start = starts[end.condition, end.trial]
        mine = out.setdefault(end.condition, {"clean": 0, "kinds": {}, "beliefs": []})
        inside = [f for f in onsets if start.t <= f.t <= end.t]
        if not inside:
            mine["clean"] += 1
            continue
        (onset,) = inside
        assert onset.t - start.t == pytest.approx(ONSET_S + 0.001, abs=0.03)
        tail = [
            np.linalg.norm(np.subtract(h.xyz, start.target))
            for h in hands
            if end.t - 1.0 <= h.t <= end.t and h.xyz is not None
        ]
        error = 100 * float(np.sqrt(np.mean(np.square(tail)))) if tail else None
        mine["kinds"].setdefault(onset.kind, []).append(error)
        # Recovery: back from the trial's end over the samples within 0.5 cm (an unseen hand
        # is not), to the first of that run at or after the fault's end.
        back = onset.t + onset.duration
        trial = [h for h in hands if start.t <= h.t <= end.t]
        settled = None
        for h in reversed(trial):
            if (
                h.t < back
                or h.xyz is None
                or np.linalg.norm(np.subtract(h.xyz, start.target)) > 0.005
            ):
                break
            settled = h.t
        recover = None if settled is None else settled - back
        mine.setdefault("recover", {}).setdefault(onset.kind, []).append(recover)
    for b in beliefs:
        for controller in out:
            if b.controller == faults.component_name(controller):
                out[controller]["beliefs"].append(b)
    return out


@pytest.mark.slow
def test_a_tiny_run_writes_the_contract_and_its_numbers_are_the_records(tmp_path):
    out = tmp_path / "faults"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "deploy.cli",
            "experiment",
            "faults",
            "--seed",
            "1",
            "--out",
            str(out),
            "--controllers",
            ",".join(CONTROLLERS),
            "--kinds",
            ",".join(KINDS),
            "--clean-trials",
            "1",
            "--vertices",
            "2",
            "--trial-s",
            str(TRIAL_S),
            "--onset",
            str(ONSET_S),
            "--fault-duration",
            str(FAULT_S),
            "--quiet",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "encoder_bias" in done.stdout and "false alarms" in done.stdout  # the table
    results = json.loads((out / "results.json").read_text())
    (record,) = results["run"]["records"]
    assert set(results) == {*CONTROLLERS, "run"}
    truth = independent(Path(record))
    for controller in CONTROLLERS:
        r = results[controller]
        assert set(r) == {"clean_trials", "false_alarms", "faults"}
        assert set(r["faults"]) == set(KINDS)
        mine = truth[controller]
        assert r["clean_trials"] == mine["clean"] == 1
        for kind in KINDS:
            f = r["faults"][kind]
            assert set(f) == KIND_KEYS
            errors = mine["kinds"][kind]
            assert f["trials"] == len(errors) == 1
            assert f["reached"] == sum(e is not None and e <= 0.5 for e in errors)
            assert f["mean_error_cm"] == pytest.approx(np.mean(errors), rel=1e-9)
            (recover,) = mine["recover"][kind]
            assert f["recover_s"] == (None if recover is None else pytest.approx(recover))
        learned = any(getattr(b, "sigma_proprio", None) for b in mine["beliefs"])
        flags = any(getattr(b, "faults", None) is not None for b in mine["beliefs"])
        if not learned:  # the fixed precisions and IK: nothing to drop
            assert all(f["precision_drop"] is None for f in r["faults"].values())
        if not flags:
            assert r["false_alarms"] is None
            assert all(f["detect_s"] is None for f in r["faults"].values())
    # The record alone gives the same results (aicub metrics); the figures are there.
    assert faults.summarize(Path(record)) == {c: results[c] for c in CONTROLLERS}
    assert json.loads((Path(record).parent / "results.json").read_text()) == {
        c: results[c] for c in CONTROLLERS
    }
    for kind in KINDS:
        assert (out / "figures" / f"faults_{kind}.png").stat().st_size > 10_000


def test_recovery_is_from_the_faults_end_to_the_error_staying_within_reach():
    t = np.arange(0.0, 3.0, 0.5)  # 0, 0.5, …, 2.5
    error = np.array([0.01, 0.009, np.nan, 0.004, 0.006, 0.004])
    # Back within 0.005 at 1.5 s, out again at 2.0 s, in from 2.5 s to the end.
    assert faults.settled_after(t, error, since=1.0, threshold=0.005) == pytest.approx(1.5)
    assert faults.settled_after(t, error, since=2.7, threshold=0.005) is None  # no sample
    steady = np.array([0.01, 0.001, 0.001, 0.001, 0.001, 0.001])
    assert faults.settled_after(t, steady, since=1.2, threshold=0.005) == pytest.approx(0.3)
    assert faults.settled_after(t, steady, since=0.2, threshold=0.005) == pytest.approx(0.3)
    assert faults.settled_after(t, error * 10, since=0.0, threshold=0.005) is None  # never
    # An unseen hand (NaN) at the end is not within reach.
    assert faults.settled_after(t, np.append(steady[:-1], np.nan), 1.0, 0.005) is None


def belief(t: float, sigma_p=None, sigma_v=None, flagged=None) -> SimpleNamespace:
    """A Belief as the learned-precision arm publishes it (the fields this branch's Belief
    does not have yet are read with getattr, as the experiment reads them)."""
    joints = ["torso/torso_yaw", "right_arm/elbow"]
    return SimpleNamespace(
        t=t, joints=joints, sigma_proprio=sigma_p, sigma_visual=sigma_v, faults=flagged
    )


def test_precision_drop_and_detection_read_the_failed_channel():
    onset = SensorFault(
        t=2.0,
        seq=1,
        id=1,
        kind="encoder_stuck",
        phase="onset",
        joints=["right_arm/elbow"],
        duration=2.0,
    )
    beliefs = [
        belief(1.98, [0.1, 0.1]),
        belief(2.0, [0.1, 0.1], flagged=[]),
        belief(2.3, [0.1, 0.5], flagged=["encoder:elbow"]),
        belief(3.0, [0.1, 2.0], flagged=["encoder:right_arm/elbow"]),
        belief(3.02, [0.1, 4.0]),
    ]
    trial = faults.FaultTrial(None, onset, 0.001, beliefs)
    assert faults.precision_drop(trial) == pytest.approx((1 / 0.1) / (1 / 2.0))  # 20 ×
    assert faults.detect_s(trial) == pytest.approx(0.3)
    assert faults.flags_anything(trial) is True
    assert faults.flags_anything(faults.FaultTrial(None, None, 0.0, beliefs[:1])) is None
    eye = SensorFault(t=2.0, seq=2, id=2, kind="eye_black", phase="onset", eyes=["right"])
    stereo = [belief(2.0, sigma_v=[1.0, 2.0]), belief(3.0, sigma_v=[1.0, 40.0], flagged=["vision"])]
    dark = faults.FaultTrial(None, eye, None, stereo)
    assert faults.precision_drop(dark) == pytest.approx(20.0)  # the right eye's Σ_v
    assert faults.detect_s(dark) == pytest.approx(1.0)
    fixed = faults.FaultTrial(None, eye, None, [belief(2.0), belief(3.0, flagged=[])])
    assert faults.precision_drop(fixed) is None and faults.detect_s(fixed) is None
