"""``aicub topics``, ``aicub echo`` and ``aicub snapshot`` against a running ``aicub sim``."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest

from deploy.harness import ROOT
from deploy.tools import decode_any, describe
from protocols.messages import Image, JointState


def aicub(stack, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "deploy.cli", *args, "--connect", stack.endpoint],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.fixture(scope="module")
def sim_stack(tmp_path_factory):
    from deploy.harness import RouterStack

    stack = RouterStack(tmp_path_factory.mktemp("tools"))
    try:
        stack.start("sim", ["sim"])
        stack.wait_alive("sim")
        yield stack
    finally:
        stack.close()


@pytest.mark.slow
def test_topics_lists_the_robot_keys_with_their_rates(sim_stack):
    out = aicub(sim_stack, "topics", "--duration", "2")
    assert out.returncode == 0, out.stderr
    rates = {
        m.group(1): (float(m.group(2)), m.group(3))
        for m in re.finditer(r"^(\S+)\s+([\d.]+)\s+\d+\s+\d+\s+(\w+)$", out.stdout, re.M)
    }
    for part in ("torso", "head", "right_arm", "left_arm"):
        rate, kind = rates[f"icubSim/{part}/state"]
        assert kind == "JointState" and rate == pytest.approx(100, rel=0.3)
    for eye in ("left", "right"):
        rate, kind = rates[f"icubSim/cam/{eye}"]
        assert kind == "Image" and rate == pytest.approx(30, rel=0.3)
    assert rates["icubSim/world/truth"][1] == "WorldTruth"
    assert rates["icubSim/skin/right_hand"][1] == "Touch"
    assert "components alive: sim" in out.stdout


@pytest.mark.slow
def test_ctrl_c_ends_topics_with_the_listing_so_far(sim_stack):
    command = ["topics", "--duration", "600", "--connect", sim_stack.endpoint]
    topics = subprocess.Popen(
        [sys.executable, "-m", "deploy.cli", *command],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(6.0)  # started, connected and listening, even on a loaded machine
    topics.send_signal(signal.SIGINT)
    out, err = topics.communicate(timeout=30)
    assert topics.returncode == 0 and "Traceback" not in err, err
    rate = re.search(r"^icubSim/right_arm/state\s+([\d.]+)\s", out, re.M)
    assert rate is not None and float(rate.group(1)) == pytest.approx(100, rel=0.3), out


@pytest.mark.slow
def test_echo_prints_decoded_messages_and_summarises_images(sim_stack):
    out = aicub(sim_stack, "echo", "icubSim/right_arm/state", "--count", "3")
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert len(lines) == 3
    assert all(line.startswith("icubSim/right_arm/state: JointState t=") for line in lines)
    assert "names=['shoulder_pitch', 'shoulder_roll'" in lines[0]
    out = aicub(sim_stack, "echo", "icubSim/cam/*", "--count", "2")
    assert out.returncode == 0, out.stderr
    for line in out.stdout.strip().splitlines():
        assert re.search(r"Image t=\S+ seq=\d+ frame_id=\w+_eye 320x240 rgb8 fx=257.34", line)
        assert len(line) < 300  # a summary, not the pixels
    out = aicub(sim_stack, "echo", "nobody/publishes/this", "--timeout", "0.5")
    assert out.returncode == 1 and "0 message(s)" in out.stderr


@pytest.mark.slow
def test_snapshot_saves_both_eyes_as_png(sim_stack, tmp_path):
    out = aicub(sim_stack, "snapshot", "-o", str(tmp_path / "shots"))
    assert out.returncode == 0, out.stderr
    seqs = set(re.findall(r"seq=(\d+)", out.stdout))
    assert len(seqs) == 1  # one stereo pair
    for eye in ("left", "right"):
        image = cv2.imread(str(tmp_path / "shots" / f"{eye}.png"))
        assert image.shape == (240, 320, 3)
        hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
        yellow = cv2.inRange(hsv, np.array((15, 101, 144)), np.array((34, 231, 255)))
        assert np.count_nonzero(yellow) > 100  # the hand marker, in both eyes at the start


def test_decoding_falls_back_for_unknown_and_bad_payloads():
    import msgpack

    state = JointState(t=1.5, seq=2, names=["a"], position=[0.25], velocity=[0.0])
    assert isinstance(decode_any("some/other/key", state.encode()), JointState)
    assert describe(decode_any("x", msgpack.packb({"hello": [1, 2]}))) == (
        "(undeclared) {hello: [1, 2]}"
    )
    image = Image(
        t=0.0, seq=0, frame_id="f", width=2, height=1, encoding="rgb8", data=bytes(6), K=[0.0] * 9
    )
    assert "mean_rgb=(0, 0, 0)" in describe(decode_any("icubSim/cam/left", image.encode()))
    with pytest.raises(ValueError, match="not msgpack"):
        decode_any("k", b"\xc1")
