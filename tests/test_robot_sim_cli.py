"""``aicub sim`` options: start pose files and overrides, presets, and clear errors."""

from __future__ import annotations

import math

import pytest

from robot_sim import server
from robot_sim.discrepancy import PRESETS
from robot_sim.poses import SEED_START_POSE_DEG


def config(*argv: str):
    return server.config_from_args(server.build_parser().parse_args(list(argv)))


def test_defaults_are_the_seed_start_pose_real_time_and_no_discrepancy():
    cfg, rtf = config()
    assert rtf == 1.0
    assert cfg.discrepancy.is_zero and cfg.encoder_noise == 0.0
    assert cfg.start_pose == pytest.approx(
        {j: math.radians(v) for j, v in SEED_START_POSE_DEG.items()}
    )
    assert cfg.velocity_limit == pytest.approx(math.radians(10.0))
    assert (cfg.camera.width, cfg.camera.height) == (320, 240)


def test_pose_file_joint_overrides_and_options(tmp_path):
    pose = tmp_path / "pose.toml"
    pose.write_text("[right_arm]\nelbow = 30.0\n[head]\nneck_pitch = -10\n")
    cfg, rtf = config(
        "--pose",
        str(pose),
        "--joint",
        "right_arm/elbow=40",
        "--joint",
        "torso/torso_yaw=-5",
        "--rtf",
        "max",
        "--discrepancy",
        "small",
        "--seed",
        "4",
        "--encoder-noise-deg",
        "10",
        "--camera-size",
        "640x480",
    )
    assert rtf is None
    assert cfg.start_pose == pytest.approx(
        {
            "right_arm/elbow": math.radians(40.0),
            "head/neck_pitch": math.radians(-10.0),
            "torso/torso_yaw": math.radians(-5.0),
        }
    )
    assert cfg.discrepancy.link_length == PRESETS["small"].link_length
    assert cfg.discrepancy.seed == 4 and cfg.noise_seed == 4
    assert cfg.encoder_noise == pytest.approx(math.radians(10.0))
    assert cfg.camera.width == 640


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--rtf", "fast"], "--rtf 'fast'"),
        (["--rtf", "-1"], "must be positive"),
        (["--joint", "right_arm/knee=3"], "unknown joint 'right_arm/knee'"),
        (["--joint", "right_arm/elbow"], "expected part/joint=degrees"),
        (["--joint", "right_arm/elbow=wide"], "not a number"),
        (["--discrepancy", "wobbly"], "preset"),
        (["--encoder-noise-deg", "-2"], "must be ≥ 0"),
        (["--encoder-noise-on", "tail"], "encoder noise on 'tail': not a part"),
        (["--object", "0", "0", "300"], "--object: waypoints"),
    ],
)
def test_bad_options_say_what_is_wrong(argv, message):
    with pytest.raises(ValueError, match=message):
        config(*argv)


def test_bad_pose_file_names_the_part(tmp_path):
    pose = tmp_path / "pose.toml"
    pose.write_text("[legs]\nknee = 3\n")
    with pytest.raises(ValueError, match=r"\[legs\]"):
        config("--pose", str(pose))
