"""Controller parameters: defaults, a user file, --set overrides, and clear errors."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from components.active_inference import params
from components.active_inference.params import ParamsError
from deploy.harness import ROOT


def test_defaults_load_with_their_units():
    arm = params.load("arm")
    assert arm.period == 0.02 and arm.space == "3d"
    assert arm.joint_ids("right") == (
        "torso/torso_yaw",
        "right_arm/shoulder_roll",
        "right_arm/shoulder_yaw",
        "right_arm/elbow",
    )
    assert arm.joint_ids("left")[1] == "left_arm/shoulder_roll"
    limits = arm.step_limits({})
    np.testing.assert_allclose(np.degrees(limits.mu_min), [-50, 10, -30, 15])
    assert limits.action_max == pytest.approx(np.radians(5.0))
    head = params.load("head")
    assert head.joint_ids() == ("head/neck_pitch", "head/neck_yaw", "head/eyes_tilt")


def test_file_then_overrides_win(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("[arm]\nsigma_p = 0.5\nspace = '2d'\n[arm.action_gain]\nelbow = 7.0\n")
    arm = params.load("arm", path, ["sigma_p=0.25", "action_gain.torso_yaw=3", "use_vision=false"])
    assert arm.sigma_p == 0.25 and arm.space == "2d" and arm.use_vision is False
    assert arm.action_gain["elbow"] == 7.0 and arm.action_gain["torso_yaw"] == 3.0
    assert arm.action_gain["shoulder_roll"] == 50.0  # untouched entries keep their defaults
    assert arm.variances().visual == arm.sigma_v_2d


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("bogus=1", "unknown key 'bogus'"),
        ("sigma_p=-1", "arm.sigma_p: must be positive"),
        ("visual_offset_time=0", "arm.visual_offset_time: must be positive"),
        ("visual_offset_limit_2d=-1", "arm.visual_offset_limit_2d: must be positive"),
        ('sigma_p="x"', "arm.sigma_p: expected a number"),
        ('space="4d"', "arm.space: '4d' is not one of"),
        ("joints=[]", "arm.joints: must be a non-empty list"),
        ('joints=["elbow", "wrist_roll"]', "no gain for joint 'wrist_roll'"),
        ("limits_deg.elbow=[50, 10]", "arm.limits_deg.elbow: min 50.0 is not below max 10.0"),
        ("camera_size=[320]", "arm.camera_size: expected 2 values"),
        ("camera_size=[0, 240]", r"arm.camera_size: width and height must be positive"),
        ("camera_size=[320, -240]", r"arm.camera_size: width and height must be positive"),
        ("camera_fovy_deg=200", r"arm.camera_fovy_deg: must be in \(0, 180\) deg, got 200"),
        ("camera_fovy_deg=180", r"arm.camera_fovy_deg: must be in \(0, 180\)"),
        ("camera_fovy_deg=0", r"arm.camera_fovy_deg: must be in \(0, 180\)"),
        ("sigma_p", "expected KEY=VALUE"),
    ],
)
def test_bad_values_are_named(override, message):
    with pytest.raises(ParamsError, match=message):
        params.load("arm", overrides=[override])


def test_unknown_joint_names_are_refused():
    arm = params.load("arm", overrides=['joints=["neck_pitch"]', "action_gain.neck_pitch=1"])
    with pytest.raises(ParamsError, match="'neck_pitch' is not a torso or arm joint"):
        arm.joint_ids("right")


def test_bad_files_are_named(tmp_path):
    with pytest.raises(ParamsError, match="cannot read"):
        params.load("arm", tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[arm\n")
    with pytest.raises(ParamsError, match="not valid TOML"):
        params.load("arm", broken)
    other = tmp_path / "other.toml"
    other.write_text("[legs]\nx = 1\n")
    with pytest.raises(ParamsError, match=r"unknown section\(s\) \['legs'\]"):
        params.load("arm", other)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["arm", "--set", "sigma_v_3d=0"], "arm.sigma_v_3d: must be positive"),
        (["arm", "--controller", "ik", "--space", "2d"], "the IK controller works in 3-D"),
        (["arm", "--controller", "nope"], "invalid choice: 'nope'"),
        (["head", "--set", "object_depth=-1"], "head.object_depth: must be positive"),
    ],
)
def test_the_processes_refuse_bad_parameters_before_touching_the_bus(argv, message):
    done = subprocess.run(
        [sys.executable, "-m", "deploy.cli", *argv, "--connect", "tcp/127.0.0.1:9"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert message in done.stderr


def test_a_belief_joint_without_soft_limits_takes_the_dh_table_limits():
    from components.active_inference.params import model_joint_limits
    from kinematics import nominal_model

    arm = params.load("arm", None, ['joints=["shoulder_pitch", "elbow"]'])
    limits = arm.step_limits(model_joint_limits(nominal_model()))
    np.testing.assert_allclose(np.degrees(limits.mu_min), [-95.5, 15.0])
    np.testing.assert_allclose(np.degrees(limits.mu_max), [5.0, 100.0])
    with pytest.raises(params.ParamsError, match="shoulder_pitch"):
        arm.step_limits({})
