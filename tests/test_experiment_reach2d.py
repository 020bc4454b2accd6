"""Experiments 1 and 2 (poc2d, noise): figures of 2-D reaching trials from a record alone.

The records hold hand paths built to have known figures: a straight approach at a constant
pixel speed (time to the 5 px disk and path length known in closed form), one hidden at first,
and an oscillating approach that never arrives (its swings counted by hand). Two conditions in
two run folders whose sim times overlap, as two deployments leave them.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from experiments import measures, noise, poc2d, reach2d
from experiments.cli import main_metrics
from protocols import keys
from tests.experiment_records import Marks, pixel_observation, write_record

START = np.array([165.0, 122.0])
SPEED = 20.0  # px/s
FRAME = 1.0 / 30.0


def approach(target, t0, t_end, hidden_s=0.0, speed=SPEED):
    """(t, uv or None) at 30 Hz: from START straight to the target at ``speed``, then held."""
    target = np.asarray(target)
    direction = (target - START) / np.linalg.norm(target - START)
    distance = np.linalg.norm(target - START)
    out = []
    for k in range(round((t_end - t0) / FRAME) + 1):
        s = k * FRAME
        moved = min(speed * s, distance)
        uv = START + moved * direction
        out.append((t0 + s, None if s < hidden_s else uv))
    return out


def oscillating(target, t0, t_end):
    """Along the line to the target, at distance 20 + 6 cos(π s) px: never within 5 px."""
    target = np.asarray(target)
    direction = (START - target) / np.linalg.norm(START - target)
    return [
        (t0 + s, target + (20.0 + 6.0 * math.cos(math.pi * s)) * direction)
        for s in np.arange(0.0, t_end - t0 + 1e-9, FRAME)
    ]


def write_run(path, condition, trials):
    """trials: (target, samples, t_start, t_end); one 2-D reach run of ``condition``."""
    marks = Marks("poc2d")
    marks.add(0.1, "start", condition=condition, detail={"seed": 3, "discrepancy": "none"})
    messages = []
    for i, (target, samples, t_start, t_end) in enumerate(trials):
        mark = {
            "trial": i,
            "condition": condition,
            "space": "2d",
            "target": list(target),
            "detail": {"target_index": i, "repeat": 0},
        }
        marks.add(t_start, "trial_start", **mark)
        marks.add(t_end, "trial_end", **mark)
        messages += [
            (t, keys.VISION_HAND, pixel_observation(t, len(messages) + n, uv))
            for n, (t, uv) in enumerate(samples)
        ]
    marks.add(trials[-1][3] + 0.1, "end", condition=condition)
    return write_record(path, messages + marks.messages)


@pytest.fixture
def records(tmp_path):
    a, b = (130.0, 100.0), (200.0, 100.0)
    both = write_run(
        tmp_path / "both" / "record.mcap",
        "both",
        [
            (a, approach(a, 1.0, 5.0), 1.0, 5.0),
            (b, approach(b, 6.0, 10.0, hidden_s=0.5), 6.0, 10.0),
        ],
    )
    wobbly = write_run(
        tmp_path / "wobbly" / "record.mcap", "wobbly", [(a, oscillating(a, 1.0, 7.0), 1.0, 7.0)]
    )
    return [both, wobbly]


def first_frame_within(target, hidden_s=0.0):
    """Sim seconds from the trial start to the first 30 Hz frame seen within 5 px."""
    distance = np.linalg.norm(np.asarray(target) - START)
    k = math.ceil(max((distance - reach2d.REACHED_PX) / SPEED, hidden_s) / FRAME - 1e-9)
    return k * FRAME


def test_reach_figures_per_condition_from_the_records(records):
    results = poc2d.summarize(records)
    both, wobbly = results["conditions"]["both"], results["conditions"]["wobbly"]
    assert list(results["conditions"]) == ["both", "wobbly"]
    assert results["runs"][0] == {"seed": 3, "discrepancy": "none"}
    assert (both["trials"], both["reached"], both["success_rate"]) == (2, 2, 1.0)
    a, b = both["trial_list"]
    assert a["time_s"] == pytest.approx(first_frame_within(results["targets"][0]), abs=1e-6)
    assert a["path_length_px"] == pytest.approx(SPEED * a["time_s"], rel=1e-6)
    assert a["path_ratio"] == pytest.approx(1.0, abs=1e-9)
    assert a["swings"] == 0
    assert a["final_error_px"] == pytest.approx(0.0, abs=1e-9)
    # Hidden for half a second: the path starts where the hand is first seen.
    assert b["time_s"] == pytest.approx(first_frame_within(results["targets"][1]), abs=1e-6)
    seen_from = SPEED * math.ceil(0.5 / FRAME - 1e-9) * FRAME
    assert b["path_length_px"] == pytest.approx(SPEED * b["time_s"] - seen_from, rel=1e-6)
    assert both["time_s"]["mean"] == pytest.approx((a["time_s"] + b["time_s"]) / 2)
    assert (wobbly["reached"], wobbly["success_rate"], wobbly["time_s"]["n"]) == (0, 0.0, 0)
    # 20 + 6 cos(πs) over 6 s: minima at s = 1, 3, 5, each followed by a rise of 12 px.
    assert wobbly["trial_list"][0]["swings"] == 3
    assert wobbly["per_target"][0]["trials"] == 1
    assert wobbly["final_error_px"]["mean"] == pytest.approx(
        np.sqrt(np.mean([(20 + 6 * math.cos(math.pi * s)) ** 2 for s in np.arange(5, 6, FRAME)])),
        rel=0.02,
    )


def test_paths_figure_and_metrics_cli(records, tmp_path, capsys):
    results, paths = reach2d.summarize_conditions(records, "poc2d")
    assert [len(p) for p in paths["both"]] == [1, 1]
    figure = reach2d.paths_figure(tmp_path / "paths.png", "test", paths, results["targets"])
    assert figure.stat().st_size > 10_000
    out = tmp_path / "again.json"
    assert main_metrics([*map(str, records), "-o", str(out)]) == 0
    table = capsys.readouterr().out
    assert "both" in table and "2/2 (100 %)" in table and "0/1 (0 %)" in table
    assert json.loads(out.read_text())["conditions"]["both"]["reached"] == 2


def test_average_path_holds_finished_trials_and_skips_unseen_rows():
    t = np.array([0.0, 1.0, 2.0])
    short = (t[:2], np.array([[0.0, 0.0], [10.0, 0.0]]))
    long = (t, np.array([[0.0, 0.0], [np.nan, np.nan], [0.0, 20.0]]))
    grid, mean = measures.average_path([short, long], step=0.5)
    np.testing.assert_allclose(grid, [0.0, 0.5, 1.0, 1.5, 2.0])
    # short: 0, 5, 10, 10, 10 in u; long: u 0, v linear over the hidden row to 20 at 2 s.
    np.testing.assert_allclose(mean[:, 0], [0.0, 2.5, 5.0, 5.0, 5.0])
    np.testing.assert_allclose(mean[:, 1], [0.0, 2.5, 5.0, 7.5, 10.0])


def test_swings_count_reversals_beyond_the_amplitude_only():
    assert measures.swings(np.linspace(30, 0, 50) + 0.5 * np.sin(np.arange(50)), 2.0) == 0
    assert measures.swings(np.array([10, 5, 8, 4, 9, 3, np.nan, 6]), 2.0) == 3
    assert measures.swings(np.array([10, 5, 6.5, 4]), 2.0) == 0


def test_jitter_is_the_shaking_about_the_local_line():
    t = np.arange(0, 3, FRAME)
    line = np.column_stack([10 * t, np.zeros_like(t)])
    shake = np.column_stack([np.zeros_like(t), (-1.0) ** np.arange(len(t))])
    assert measures.jitter(t, line) == pytest.approx(0.0, abs=1e-9)
    assert measures.jitter(t, line + shake) == pytest.approx(1.0, abs=0.15)
    assert measures.jitter(t[:2], line[:2]) is None


def test_options_and_conditions():
    opts = noise.NoiseOptions.parse(["--noise-deg", "0,40", "--sigma-p", "0.1,1", "--trials", "2"])
    names = [c.name for c in noise.conditions(opts)]
    assert names == ["noise 0° Σp 0.1", "noise 40° Σp 0.1", "noise 0° Σp 1", "noise 40° Σp 1"]
    flags = {c.name: c for c in noise.conditions(opts)}
    assert flags["noise 40° Σp 0.1"].arm_overrides == ("sigma_p=0.1",)
    assert flags["noise 40° Σp 0.1"].encoder_noise_deg == 40.0
    assert flags["noise 40° Σp 0.1"].folder == "noise-40-p-0.1"
    learned = noise.NoiseOptions.parse(
        ["--noise-deg", "40", "--sigma-p", "0.1", "--learn-precisions"]
    )
    (condition,) = noise.conditions(learned)
    assert condition.name == "noise 40° Σp 0.1 learned"
    assert condition.arm_overrides == ("sigma_p=0.1", "learn_precisions=true")
    opts = poc2d.Poc2dOptions.parse(["--modalities", "both,vision", "--targets", "100,90;150,80"])
    assert [c.name for c in poc2d.conditions(opts)] == ["both", "vision"]
    assert poc2d.conditions(opts)[1].arm_overrides == ("use_encoders=false",)
    assert opts.targets == [[100.0, 90.0], [150.0, 80.0]]
    for bad in (["--modalities", "smell"], ["--targets", "1,2,3"], ["--trials", "0"]):
        with pytest.raises(SystemExit):
            poc2d.Poc2dOptions.parse(bad)
    with pytest.raises(SystemExit):
        noise.NoiseOptions.parse(["--sigma-p", "0"])
