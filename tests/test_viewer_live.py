"""``aicub view`` on a running robot: Foxglove's protocol decoded channel by channel, and the
page in a real browser (headless Chromium)."""

from __future__ import annotations

import base64
import importlib
import json
import shutil
import subprocess

import cv2
import jsonschema
import numpy as np
import pytest
from google.protobuf import descriptor_pb2
from google.protobuf.descriptor_pool import DescriptorPool

from deploy.harness import free_port, listening, wait_until

pytestmark = pytest.mark.slow

#: What every robot with vision and an arm controller puts on Foxglove's channels.
FOXGLOVE_TOPICS = {
    "icubSim/cam/left": "foxglove.RawImage",
    "icubSim/cam/right/calibration": "foxglove.CameraCalibration",
    "icubSim/right_arm/state": "foxglove.JointStates",
    "tf": "foxglove.FrameTransforms",
    "markers/truth": "foxglove.SceneUpdate",
    "markers/vision": "foxglove.SceneUpdate",
    "markers/controllers/arm": "foxglove.SceneUpdate",
    "controllers/arm/belief": "Belief",
    "vision/hand": "Observation",
    "icubSim/world/truth": "WorldTruth",
    "events": "foxglove.Log",
}


def robot(stack, *view_args: str):
    stack.start("sim", ["sim"])
    stack.start("vision", ["vision"])
    stack.wait_alive("sim")
    stack.wait_alive("vision", timeout=90.0)
    stack.start("arm", ["arm", "--name", "arm"])
    stack.start("view", ["view", *view_args])
    stack.wait_alive("arm", timeout=90.0)
    stack.wait_alive("view", timeout=60.0)


def decoded(channel, payload: bytes):
    """A message decoded as its advertised schema says: protobuf with Foxglove's published
    class (after checking the advertised descriptor names the same fields), JSON validated
    against the advertised JSON schema."""
    if channel.encoding == "json":
        message = json.loads(payload)
        jsonschema.validate(message, json.loads(channel.schema))
        return message
    assert (channel.encoding, channel.schema_encoding) == ("protobuf", "protobuf")
    pool = DescriptorPool()
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel.schema))
    for proto in files.file:
        pool.Add(proto)
    advertised = pool.FindMessageTypeByName(channel.schema_name)
    short = channel.schema_name.removeprefix("foxglove.")
    published = getattr(importlib.import_module(f"foxglove_schemas_protobuf.{short}_pb2"), short)
    fields = {f.name: (f.number, f.type) for f in published.DESCRIPTOR.fields}
    assert {f.name: (f.number, f.type) for f in advertised.fields} == fields
    return published.FromString(payload)


def test_foxglove_serves_every_channel_each_decoding_as_its_schema(stack):
    from support.foxglove_client import FoxgloveClient

    port = free_port()
    robot(stack, "--foxglove", "--foxglove-port", str(port))
    client = FoxgloveClient(f"ws://127.0.0.1:{port}")
    try:
        # A component coming up is an event on the timeline (foxglove.Log on "events").
        stack.start("head", ["head"])
        first = client.first_of_each(set(FOXGLOVE_TOPICS), timeout=90.0)
    finally:
        client.close()
    assert client.server_info is not None
    advertised = {c.topic: c.schema_name for c in client.channels.values()}
    assert {t: advertised.get(t) for t in FOXGLOVE_TOPICS} == FOXGLOVE_TOPICS
    assert set(first) == set(advertised)  # one message of every channel, each decoded
    messages = {topic: decoded(channel, payload) for topic, (channel, _, payload) in first.items()}
    image = messages["icubSim/cam/left"]
    assert (image.width, image.height, image.encoding) == (320, 240, "rgb8")
    assert len(image.data) == 320 * 240 * 3 and len(set(image.data)) > 10  # a rendered view
    frames = {t.child_frame_id for t in messages["tf"].transforms}
    assert frames == {"right_palm", "left_palm", "left_eye", "right_eye"}
    assert messages["controllers/arm/belief"]["controller"] == "arm"
    assert messages["events"].message.endswith(" up")  # "head up", or one of those before
    _, log_time, _ = first["controllers/arm/belief"]
    assert log_time == round(messages["controllers/arm/belief"]["t"] * 1e9)  # sim time


def test_a_second_view_on_a_taken_port_is_one_line_and_exit_1(stack):
    port = free_port()
    robot(stack, "--port", str(port))
    out = subprocess.run(
        [*stack_aicub(), "view", "--port", str(port), "--connect", stack.endpoint],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 1
    lines = [line for line in out.stderr.splitlines() if line.startswith("aicub view:")]
    assert lines and "Address already in use" in lines[0], out.stderr


def stack_aicub() -> list[str]:
    from deploy.deployment import AICUB

    return list(AICUB)


needs_chromium = pytest.mark.skipif(shutil.which("chromium") is None, reason="no chromium")


@needs_chromium
def test_the_page_opens_rerun_s_viewer_streaming_from_the_view(stack):
    """The page on PORT sends the browser to rerun's web viewer on PORT + 1, which loads and
    streams the robot from the view's gRPC server on PORT + 2 (its console says so)."""
    from support.browser import Browser

    port = free_port()
    robot(stack, "--port", str(port))
    wait_until("the view's page", lambda: listening(port), 30.0)
    with Browser(1280, 720) as browser:
        browser.open(f"http://127.0.0.1:{port}/")

        def streaming() -> list[str]:
            return [c for c in browser.console if "Streaming messages from gRPC endpoint" in c]

        lines = wait_until("the viewer to stream from the view", streaming, 120.0, every=0.5)
        assert f"port: {port + 2} " in lines[0]  # the view's gRPC server
        assert browser.location().startswith(f"http://127.0.0.1:{port + 1}/")  # the viewer
        assert not any("Data source failed" in line for line in browser.console)


@needs_chromium
@pytest.mark.skip(
    reason="rerun 0.46's viewer stalls headless Chromium's page on SwiftShader here: once it "
    "draws the recording the page answers no DevTools call (screenshot nor evaluate)"
)
def test_the_page_shows_the_eyes_and_a_plot_in_a_real_browser(stack, tmp_path):
    from support.browser import Browser, screenshot_when

    port = free_port()
    robot(stack, "--port", str(port))
    wait_until("the view's page", lambda: listening(port), 30.0)
    with Browser(1600, 900) as browser:
        browser.open(f"http://127.0.0.1:{port}/")
        png, _ = screenshot_when(browser, showing_the_robot, timeout=150.0)
    (tmp_path / "view.png").write_bytes(png)


def showing_the_robot(png: bytes) -> bool:
    """The camera panels hold the simulator's scene (many colours, unlike the viewer's flat
    panels), and a time series has a line (a run of saturated pixels in the plot column)."""
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    h, w = image.shape[:2]
    eyes = image[h // 10 : 9 * h // 10, : w // 4]
    plots = cv2.cvtColor(image[h // 10 : h // 2, 5 * w // 8 :], cv2.COLOR_BGR2HSV)
    colours = len(np.unique((eyes // 16).reshape(-1, 3), axis=0))
    line = np.count_nonzero((plots[..., 1] > 120) & (plots[..., 2] > 120))
    return colours > 60 and line > 200
