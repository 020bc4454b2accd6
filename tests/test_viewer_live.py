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
    # One message of every channel, each decoded. (A CI run once waited 90 s in vain for the
    # head's commands, which came up last; the cause was not found: say what was missing, and
    # what the head and the view said meanwhile.)
    missing = set(advertised) - set(first)
    assert not missing, (
        f"no message on {sorted(missing)}; head running: {stack.procs['head'].poll() is None}"
        f"\nhead:\n{stack.log('head')[-3000:]}\nview:\n{stack.log('view')[-3000:]}"
    )
    assert set(first) == set(advertised)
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


#: The colour of a plot's first line (PALETTE[0] of the page's view.js), RGB.
FIRST_LINE = (0x4F, 0xC3, 0xF7)


def crop(browser, png: bytes, selector: str) -> np.ndarray:
    """The part of the screenshot ``png`` (BGR) showing the page's element ``selector``."""
    box = browser.evaluate(
        f"(() => {{ const r = document.querySelector({json.dumps(selector)})"
        ".getBoundingClientRect(); return [r.left, r.top, r.width, r.height]; })()"
    )
    x, y, w, h = (round(v) for v in box)
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    return image[y + 1 : y + h - 1, x + 1 : x + w - 1]


def camera_image(panel: np.ndarray) -> bool:
    """A rendered view: many colours, hardly any of the panel's flat black."""
    colours = len(np.unique((panel // 16).reshape(-1, 3), axis=0))
    black = np.count_nonzero(panel.max(axis=2) < 8) / panel[..., 0].size
    return colours > 40 and black < 0.2


def has_line(plot: np.ndarray, colour=FIRST_LINE) -> bool:
    """Pixels of the line's colour (BGR within 40 of it) in the plot."""
    near = np.abs(plot.astype(int) - colour[::-1]).max(axis=2) < 40
    return np.count_nonzero(near) > 30


@needs_chromium
def test_the_page_shows_the_eyes_and_a_plot_in_a_real_browser(stack, tmp_path):
    """A running robot's view in headless Chromium: both camera panels show the simulator's
    images, the free energy's plot has its line, the status line says connected."""
    from support.browser import Browser, screenshot_when

    port = free_port()
    robot(stack, "--port", str(port))
    wait_until("the view's page", lambda: listening(port), 30.0)
    with Browser(1600, 900) as browser:
        browser.open(f"http://127.0.0.1:{port}/")

        def showing_the_robot(png: bytes) -> bool:
            eyes = [crop(browser, png, f"#eye-{eye}") for eye in ("left", "right")]
            plot = crop(browser, png, "#plot-0")  # free energy F
            return all(camera_image(eye) for eye in eyes) and has_line(plot)

        png, _ = screenshot_when(browser, showing_the_robot, timeout=90.0, every=1.0)
        status = browser.evaluate("document.getElementById('status').textContent")
    (tmp_path / "view.png").write_bytes(png)
    assert status.startswith("connected  |  live  |  sim time ")


@needs_chromium
def test_a_record_opens_with_its_slider_and_scrubbing_changes_the_page(tmp_path):
    """``aicub view RECORD``: the slider spans the record, the note says it was cut short,
    and moving the slider back shows an earlier state (another picture, the time label)."""
    from support.browser import Browser, screenshot_when
    from tests.analysis_records import Reach

    record = tmp_path / "killed.mcap"
    Reach(duration=3.0, elbow_deg_per_s=20.0).write(record, close=False)
    port = free_port()
    view = subprocess.Popen([*stack_aicub(), "view", str(record), "--port", str(port)])
    try:
        wait_until("the record's page", lambda: listening(port), 60.0)
        with Browser(1600, 900) as browser:
            browser.open(f"http://127.0.0.1:{port}/")
            label = "document.getElementById('time-label').textContent"
            wait_until("the slider", lambda: browser.evaluate(label), 30.0, every=0.2)
            end = browser.evaluate("document.getElementById('timeline').max")
            note = browser.evaluate("document.getElementById('note').textContent")
            assert 2.5 < float(end) < 3.0 and "cut short" in note
            before, _ = screenshot_when(
                browser, lambda png: has_line(crop(browser, png, "#plot-0")), timeout=30.0
            )
            browser.evaluate(
                "(() => { const s = document.getElementById('timeline'); s.value = 1;"
                " s.dispatchEvent(new Event('input')); })()"
            )
            wait_until(
                "the page at 1 s", lambda: browser.evaluate(label).startswith("1.00 s"), 30.0
            )
            after, _ = screenshot_when(browser, lambda png: png != before, timeout=30.0)
        (tmp_path / "before.png").write_bytes(before)
        (tmp_path / "after.png").write_bytes(after)
    finally:
        view.terminate()
        view.wait(30)
