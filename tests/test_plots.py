"""Series extraction and ``aicub plot`` on exact records written with the project's writer."""

from __future__ import annotations

import re
import shutil

import matplotlib.image
import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg

from components.analysis import plots
from components.analysis.errors import centring_error, target_errors
from components.analysis.series import load_run
from components.recorder.writer import RecordWriter
from components.records.reader import Recording
from kinematics.camera import ICUB_SIM_CAMERA
from protocols import keys
from tests.analysis_records import ARM_JOINTS, MODEL, OBJECT, T0, Reach

ALL_FIGURES = {
    "paths_reach.png",
    "belief_reach.png",
    "prediction_errors_reach.png",
    "paths_reach2d.png",
    "belief_reach2d.png",
    "prediction_errors_reach2d.png",
    "belief_gaze.png",
    "prediction_errors_gaze.png",
    "free_energy.png",
    "target_error.png",
    "encoders.png",
}


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "reach.mcap"
    counts = Reach(pixels=True).write(path)
    return path, counts


def pixels(path) -> np.ndarray:
    return matplotlib.image.imread(str(path))


def test_series_hold_exactly_what_was_recorded(record):
    path, counts = record
    reach = Reach(pixels=True)
    run = load_run(path)
    assert set(run.beliefs) == {"reach", "reach2d", "gaze"}
    assert run.skipped == {}
    arm = run.beliefs["reach"]
    assert arm.joints == ARM_JOINTS and arm.space == "3d" and arm.arm == "right"
    assert len(arm.t) == counts[keys.belief("reach")] == 50
    np.testing.assert_allclose(arm.t, np.arange(50) / 50)
    np.testing.assert_allclose(arm.mu, [reach.mu(t) for t in arm.t], atol=1e-15)
    np.testing.assert_allclose(arm.hand_predicted, [reach.hands(t)[0] for t in arm.t])
    np.testing.assert_allclose(arm.target, np.tile(OBJECT, (50, 1)))
    np.testing.assert_allclose(arm.attractor[:, 3], 1.0)
    head = run.beliefs["gaze"]
    assert head.is_head and head.arm is None and head.space == "2d"
    np.testing.assert_allclose(head.hand_seen, [reach.head_pixels(t)[0] for t in head.t])
    np.testing.assert_allclose(head.hand_predicted, [reach.head_pixels(t)[1] for t in head.t])
    np.testing.assert_allclose(head.target, np.tile(ICUB_SIM_CAMERA.centre, (50, 1)))
    np.testing.assert_allclose(head.free_energy, 1.0 + head.t)
    for part in ("torso", "head", "right_arm", "left_arm"):
        series = run.joints[part]
        assert len(series.t) == counts[keys.state("icubSim", part)] == 100
    elbow = run.joints["right_arm"].names.index("elbow")
    np.testing.assert_allclose(
        np.degrees(run.joints["right_arm"].position[:, elbow]),
        [np.degrees(reach.q(t)["right_arm/elbow"]) for t in np.arange(100) / 100],
    )
    hand = run.observations[keys.VISION_HAND]
    assert len(hand.t) == 30 and np.isfinite(hand.xyz).all()
    assert run.cameras["left"] == ICUB_SIM_CAMERA
    assert run.truth is not None and len(run.truth.t) == 100
    assert run.span == (0.0, 0.99)
    assert list(run.events.times("trial_start")) == [0.0, 0.5]
    assert run.events.trial == (0, 1) and run.events.condition == ("both", "both")


def test_target_errors_are_distances_to_the_attractor(record):
    run = load_run(record[0])
    reach = Reach()
    arm = run.beliefs["reach"]
    errors = target_errors(arm, run.truth)
    expect_seen = [np.linalg.norm(reach.hands(t)[1] - OBJECT) for t in arm.t]
    np.testing.assert_allclose(errors["seen"], expect_seen, rtol=1e-12)
    # The simulated vision is perfect, so the truth (interpolated at belief times) agrees.
    np.testing.assert_allclose(errors["truth"], expect_seen, rtol=1e-9)
    expect_predicted = [np.linalg.norm(reach.hands(t)[0] - OBJECT) for t in arm.t]
    np.testing.assert_allclose(errors["predicted"], expect_predicted, rtol=1e-12)
    pixel_errors = target_errors(run.beliefs["reach2d"])
    assert "truth" not in pixel_errors  # no ground truth in pixels
    seen_px = [
        np.linalg.norm(
            MODEL.pixel("left", ICUB_SIM_CAMERA, reach.q(t), reach.hands(t)[1])
            - MODEL.pixel("left", ICUB_SIM_CAMERA, reach.q(t), OBJECT)
        )
        for t in arm.t
    ]
    np.testing.assert_allclose(pixel_errors["seen"], seen_px, rtol=1e-9)
    obj = run.observations[keys.VISION_OBJECT]
    u, v = MODEL.pixel("left", ICUB_SIM_CAMERA, reach.q(0.0), OBJECT)
    assert centring_error(obj.left, ICUB_SIM_CAMERA)[0] == pytest.approx(np.hypot(u - 160, v - 120))


def head_trace(run) -> tuple[np.ndarray, np.ndarray]:
    """(t, error) of the head's curve on the target-error figure, as drawn."""
    figure = plots.target_error_figure(run)
    ax = next(a for a in figure.axes if a.get_title().startswith("gaze:"))
    (line,) = [line for line in ax.get_lines() if line.get_label() == "tracked target"]
    return np.asarray(line.get_xdata()), np.asarray(line.get_ydata())


def test_the_head_panel_draws_the_object_pixel_to_the_image_centre(record, tmp_path):
    """The head's beliefs as components/head/controller.py publishes them (2-D, s_v the
    object's left-eye pixel, ρ the image centre): its trace is the centring error of s_v."""
    reach = Reach()
    run = load_run(record[0])
    t, error = head_trace(run)
    expected = [
        np.hypot(*(reach.head_pixels(s)[0] - (ICUB_SIM_CAMERA.cx, ICUB_SIM_CAMERA.cy))) for s in t
    ]
    np.testing.assert_allclose(t, np.arange(50) / 50)
    np.testing.assert_allclose(error, expected, rtol=1e-12)
    np.testing.assert_allclose(
        error, centring_error(run.beliefs["gaze"].hand_seen, ICUB_SIM_CAMERA)
    )
    assert np.ptp(error) < 1e-9  # the head is still: the object stays where it is in the image

    turning = Reach(pixels=True, neck_yaw_deg_per_s=10.0)
    path = tmp_path / "turning.mcap"
    turning.write(path)
    t, moved = head_trace(load_run(path))
    expected = [
        np.hypot(*(turning.head_pixels(s)[0] - (ICUB_SIM_CAMERA.cx, ICUB_SIM_CAMERA.cy))) for s in t
    ]
    np.testing.assert_allclose(moved, expected, rtol=1e-12)
    assert np.ptp(moved) > 2.0 and abs(moved[-1] - error[-1]) > 2.0  # px


def test_aicub_plot_writes_every_figure_with_its_description(record, tmp_path, capsys):
    out = tmp_path / "figures"
    assert plots.main([str(record[0]), "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert {p.name for p in out.iterdir()} == ALL_FIGURES
    assert "run: 0.000 … 0.990 s of simulation time" in printed
    for name in ALL_FIGURES:
        assert f"{out / name}:" in printed
        image = pixels(out / name)
        assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 400
        assert image[..., :3].std() > 0.05, f"{name} is blank"


def test_a_changed_run_changes_its_figures_and_the_same_run_does_not(record, tmp_path):
    """The arm moves differently: every figure with arm data changes; the head's figures (its
    data unchanged) and a rerun of the same run are identical to the pixel."""
    same = tmp_path / "same.mcap"
    Reach(pixels=True).write(same)
    changed = tmp_path / "changed.mcap"
    Reach(pixels=True, elbow_deg_per_s=-25.0, belief_offset_deg=8.0).write(changed)
    figures = {}
    for name, path in (("a", record[0]), ("same", same), ("changed", changed)):
        figures[name] = plots.plot_run(load_run(path), tmp_path / name)
    for a, same_fig, changed_fig in zip(*figures.values(), strict=True):
        assert a.path.name == same_fig.path.name == changed_fig.path.name
        first = pixels(a.path)
        np.testing.assert_array_equal(first, pixels(same_fig.path))
        other = pixels(changed_fig.path)
        differs = first.shape != other.shape or bool(np.any(first != other))
        assert differs == ("gaze" not in a.path.name), a.path.name


def test_learned_precisions_and_fault_flags_get_their_panel_and_old_records_do_not(
    record, tmp_path
):
    path = tmp_path / "learned.mcap"
    reach = Reach(learned=True)
    reach.write(path)
    arm = load_run(path).beliefs["reach"]
    assert arm.learned
    expected = [reach.learned_fields(t) for t in arm.t]
    np.testing.assert_array_equal(arm.sigma_proprio, [e["sigma_proprio"] for e in expected])
    np.testing.assert_array_equal(arm.sigma_visual, [e["sigma_visual"] for e in expected])
    assert arm.faults == [tuple(e["faults"]) for e in expected]
    # The span runs from the first flagged Belief (50 Hz) to the first one without the flag.
    (span,) = arm.fault_spans()["encoder:right_arm/elbow"]
    assert span == pytest.approx((0.40, 0.70), abs=1e-9)
    written = {f.path.name: f for f in plots.plot_run(load_run(path), tmp_path / "figs")}
    image = pixels(written["precisions_reach.png"].path)
    assert (
        image[..., :3].std() > 0.05 and "fault flags" in written["precisions_reach.png"].description
    )
    # A record without learned variances: NaN, no flags, no panel.
    old = load_run(record[0]).beliefs["reach"]
    assert not old.learned and old.fault_spans() == {}
    assert np.isnan(old.sigma_proprio).all() and set(old.faults) == {()}


def test_a_truncated_record_plots_what_it_kept(tmp_path):
    path = tmp_path / "killed.mcap"
    Reach().write(path, close=False)
    recording = Recording(path)
    assert not recording.closed_cleanly
    cut = tmp_path / "cut.mcap"
    shutil.copyfile(path, cut)
    with open(cut, "r+b") as f:  # and cut the last chunk in its middle
        f.truncate(recording.size - 100)
    for record in (path, cut):
        run = load_run(record)
        arm = run.beliefs["reach"]
        assert 10 < len(arm.t) < 50  # the tail is lost, the rest is plotted
        written = plots.plot_run(run, tmp_path / record.stem)
        assert {"paths_reach.png", "free_energy.png"} <= {f.path.name for f in written}


def test_a_rotated_run_reads_as_one(record, tmp_path):
    messages = Reach(pixels=True).messages()
    halves = [tmp_path / "run_000.mcap", tmp_path / "run_001.mcap"]
    for path, part in zip(
        halves, (messages[: len(messages) // 2], messages[len(messages) // 2 :]), strict=True
    ):
        writer = RecordWriter(path)
        for n, (t, key, message) in enumerate(part):
            writer.write(key, T0 + round(t * 1e9) + n, message.encode())
        writer.close()
    whole, split = load_run(record[0]), load_run(halves)
    for name, belief in whole.beliefs.items():
        np.testing.assert_array_equal(belief.t, split.beliefs[name].t)
        np.testing.assert_array_equal(belief.mu, split.beliefs[name].mu)
    for part, series in whole.joints.items():
        np.testing.assert_array_equal(series.position, split.joints[part].position)


def test_a_second_source_of_one_stream_is_left_out_and_said(tmp_path):
    path = tmp_path / "two.mcap"
    reach = Reach(duration=0.2, images=False, head=False)
    writer = RecordWriter(path)
    for n, (t, key, message) in enumerate(reach.messages()):
        writer.write(key, T0 + round(t * 1e9) + 2 * n, message.encode())
        if key == keys.belief("reach"):  # the same controller name on another key
            writer.write(
                "replayed/controllers/reach/belief",
                T0 + round(t * 1e9) + 2 * n + 1,
                message.encode(),
            )
        if key == keys.state("icubSim", "torso"):
            writer.write(
                keys.state("other", "torso"), T0 + round(t * 1e9) + 2 * n + 1, message.encode()
            )
    writer.close()
    run = load_run(path)
    assert len(run.beliefs["reach"].t) == 10
    assert run.beliefs["reach"].key == keys.belief("reach")
    assert run.joints["torso"].key == "icubSim/torso/state"
    assert sorted(run.skipped.values()) == [10, 20]
    assert any("replayed/controllers/reach/belief" in why for why in run.skipped)


def test_a_record_without_controllers_gets_the_scene_and_encoders(tmp_path):
    path = tmp_path / "bare.mcap"
    writer = RecordWriter(path)
    for n, (t, key, message) in enumerate(Reach(duration=0.3, images=False).messages()):
        if not key.startswith("controllers/"):
            writer.write(key, T0 + round(t * 1e9) + n, message.encode())
    writer.close()
    names = {f.path.name for f in plots.plot_run(load_run(path), tmp_path / "out")}
    assert names == {"free_energy.png", "target_error.png", "encoders.png", "scene.png"}


def test_bad_files_get_a_clear_error(tmp_path, capsys):
    assert plots.main([str(tmp_path / "missing.mcap"), "-o", str(tmp_path)]) == 1
    assert "missing.mcap: no such file" in capsys.readouterr().err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    assert plots.main([str(junk), "-o", str(tmp_path)]) == 1
    assert "not an MCAP file" in capsys.readouterr().err


def test_a_record_without_3d_data_plots_through_the_cli(tmp_path, capsys):
    """Torso states only, and a closed record without messages: no 3-D data for the scene
    (its empty 3-D panel says so), every figure still written, exit status 0."""
    states = tmp_path / "states.mcap"
    writer = RecordWriter(states)
    for n, (t, key, message) in enumerate(Reach(duration=0.2).messages()):
        if key == keys.state("icubSim", "torso"):
            writer.write(key, T0 + round(t * 1e9) + n, message.encode())
    writer.close()
    empty = tmp_path / "empty.mcap"
    RecordWriter(empty).close()
    for record in (states, empty):
        out = tmp_path / record.stem
        assert plots.main([str(record), "-o", str(out)]) == 0, capsys.readouterr().err
        assert {p.name for p in out.iterdir()} == {
            "free_energy.png",
            "target_error.png",
            "encoders.png",
            "scene.png",
        }
        assert pixels(out / "scene.png")[..., :3].std() > 0.05


UNIT = re.compile(r"\([^()]+\)$")


def test_every_axis_that_is_shown_names_its_unit(record):
    """Each visible axis with tick labels ends its label with a unit in parentheses (the free
    energy, a pure number, excepted), on every figure of the run and the scene."""
    run = load_run(record[0])
    builders = [(name, build) for name, _, build in plots.figures(run)]
    builders.append(("scene.png", lambda: plots.scene_figure(run)))
    missing = []
    for name, build in builders:
        figure = build()
        FigureCanvasAgg(figure).draw()
        for ax in figure.axes:
            if not ax.get_visible():
                continue
            labels = {"y": ax.get_ylabel()}
            if any(t.get_text() for t in ax.get_xticklabels()):  # shared x: the bottom one
                labels["x"] = ax.get_xlabel()
            if hasattr(ax, "get_zlabel"):
                labels["z"] = ax.get_zlabel()
            for axis, label in labels.items():
                if not UNIT.search(label) and label != "free energy F":
                    missing.append(f"{name} {ax.get_title()!r} {axis}: {label!r}")
    assert missing == []


def test_the_prediction_errors_show_each_recorded_term_and_say_which_were_off(record):
    """The 3-D arm recorded every term: each panel draws what was recorded (deg, deg/s); the
    2-D arm recorded no velocity error: its panel says so instead of drawing zeros."""
    run = load_run(record[0])
    arm = run.beliefs["reach"]
    panels = {ax.get_title(): ax for ax in plots.prediction_errors_figure(arm).axes}
    for title, errors in (
        ("proprioceptive prediction error", arm.error_proprio),
        ("velocity prediction error", arm.error_velocity),
        ("dynamics prediction error", arm.error_dynamics),
    ):
        lines = panels[title].get_lines()
        assert len(lines) == len(arm.joints)
        for j, line in enumerate(lines):
            np.testing.assert_allclose(line.get_ydata(), np.degrees(errors[:, j]))
    assert np.ptp(arm.error_velocity[:, 0]) > 0  # the test record's velocity error moves

    pixel = run.beliefs["reach2d"]
    assert not np.isfinite(pixel.error_velocity).any()
    panel = next(
        ax
        for ax in plots.prediction_errors_figure(pixel).axes
        if ax.get_title() == "velocity prediction error"
    )
    assert len(panel.get_lines()) == 0
    assert "no such term recorded" in [t.get_text() for t in panel.texts]
