"""The prism experiment end to end (a short version of ``aicub demo``), and its metrics."""

from __future__ import annotations

import itertools
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from deploy.harness import ROOT
from experiments import prism


def test_vertices_are_the_true_prism():
    v = prism.vertices()
    assert len(v) == 8 and len({tuple(p) for p in v}) == 8
    assert {p[0] for p in v} == {-0.325, -0.400}
    assert {p[1] for p in v} == {0.0, 0.10} and {p[2] for p in v} == {0.05, 0.20}
    # consecutive vertices differ in one coordinate within a face: the arm moves along edges
    for a, b in [*itertools.pairwise(v[:4]), *itertools.pairwise(v[4:])]:
        assert sum(x != y for x, y in zip(a, b, strict=True)) == 1


def test_read_vertices_names_the_bad_line(tmp_path):
    path = tmp_path / "v.txt"
    path.write_text("-0.3 0.0 0.1\n-0.3 oops 0.1\n")
    with pytest.raises(SystemExit, match=r"v.txt:2"):
        prism.read_vertices(path)


def test_the_seeds_table_is_mean_and_sample_sd_over_the_runs():
    def run(seed: int, mean: float, times: list[float]) -> dict:
        vertices = [{"time_s": t, "reached": True} for t in times]
        result = {"mean_error_cm": mean, "min_error_cm": mean / 2, "mean_true_error_cm": 1.0}
        return {
            "seed": seed,
            "controllers": ["active-inference"],
            "active-inference": result | {"reached": 2, "vertices": vertices},
        }

    text = prism.report_seeds([run(0, 0.4, [2.0, 4.0]), run(1, 0.6, [4.0, 6.0])])
    assert "over seeds 0, 1" in text
    (row,) = [line for line in text.splitlines() if line.startswith("active-inference")]
    # means 0.5, 0.25, 1.0 and 4.0 s; sample sd of (0.4, 0.6) is 0.1414, of (3, 5) s is 1.41
    assert re.split(r"\s{2,}", row.strip())[1:] == [
        "0.50 ± 0.14",
        "0.25 ± 0.07",
        "1.00 ± 0.00",
        "4/4",
        "4.0 ± 1.4",
    ]


def test_controllers_are_any_list_of_built_ins_and_classes_each_with_its_component():
    opts = prism.PrismOptions.parse(
        ["--controllers", "examples.reach:ResolvedRateReach,ik,active-inference"]
    )
    assert opts.controllers == ("examples.reach:ResolvedRateReach", "ik", "active-inference")
    arms = [c for c in prism.components(opts, 0) if "right_arm" in c.controls]
    assert [(c.name, c.command, c.controller, c.autostart) for c in arms] == [
        ("resolved_rate_reach", "control", "examples.reach:ResolvedRateReach", True),
        ("arm_ik", "arm", "ik", False),
        ("arm_ai", "arm", "active-inference", False),
    ]
    assert prism.PrismOptions.parse([]).controllers == ("active-inference", "ik")


@pytest.mark.parametrize(
    ("value", "problem"),
    [
        ("active-inference,pid", "'pid' is neither a built-in controller"),
        ("ik,ik", "listed twice: ik"),
        ("examples.reach", "'examples.reach' is neither"),
        ("ik,examples.reach:Nope", "examples.reach has nothing named 'Nope'"),
    ],
)
def test_a_controllers_list_that_cannot_run_is_refused_in_one_line(value, problem, capsys):
    with pytest.raises(SystemExit):
        prism.PrismOptions.parse(["--controllers", value])
    assert problem in capsys.readouterr().err


@pytest.mark.slow
def test_prism_run_reaches_with_active_inference_then_ik(tmp_path):
    targets = tmp_path / "targets.txt"
    targets.write_text("-0.325 0.10 0.05\n-0.325 0.10 0.20\n")
    out = tmp_path / "runs"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "deploy.cli",
            "experiment",
            "prism",
            "--vertices",
            str(targets),
            "--trial-timeout",
            "12",
            "--settle",
            "1",
            "--out",
            str(out),
            "--quiet",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=400,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "active-inference" in done.stdout and "ik" in done.stdout
    (results_file,) = out.glob("*/results.json")
    results = json.loads(results_file.read_text())
    figures = {Path(f).name for f in results["figures"]}
    assert {"paths_arm_ai.png", "paths_arm_ik.png", "target_error.png"} <= figures, figures
    assert all(Path(f).stat().st_size > 10_000 for f in results["figures"])
    assert results["seed"] == 0 and results["discrepancy"] == "real-robot"
    ai, ik = results["active-inference"], results["ik"]
    assert len(ai["vertices"]) == len(ik["vertices"]) == 2
    assert ai["reached"] >= 1
    for v in ai["vertices"]:
        assert v["error_cm"] is not None and v["true_error_cm"] is not None
    # IK moves open loop on the wrong model: its true error is the model's, not zero
    assert ik["mean_true_error_cm"] > 0.3
    # the metrics come from the record alone: recomputing them gives the same numbers
    again = prism.summarize(results["record"], results["seed"], results["discrepancy"])
    ticks = {c: results[c].pop("ticks_per_sim_s") for c in ("active-inference", "ik", "head")}
    assert again["active-inference"] == ai and again["ik"] == ik
    # the experiment ran in lockstep (the default): every controller ticked every period,
    # vision saw every pair, and the results name the record's digest
    assert results["clock"] == "lockstep" and results["rtf"] > 0
    assert ticks == pytest.approx({"active-inference": 50.0, "ik": 50.0, "head": 50.0}, abs=0.1)
    assert results["vision"] == {"skipped_pairs": 0}
    done = subprocess.run(
        [sys.executable, "-m", "deploy.cli", "info", "--digest", results["record"]],
        capture_output=True,
        text=True,
        check=True,
    )
    assert done.stdout.splitlines()[-1] == f"digest {results['digest']}"


@pytest.mark.slow
def test_prism_runs_a_users_class_after_ik_and_keeps_both_when_the_next_swap_fails(tmp_path):
    """Any list in order, each swapped in: IK first (on its own default timing, no active
    inference before it), then the resolved-rate example, which reaches as closed loop; then a
    class that never commands, whose swap fails: the run ends there in one line (status 1),
    and the results of the two before it are written."""
    targets = tmp_path / "targets.txt"
    targets.write_text("-0.325 0.10 0.05\n")  # one vertex: the swaps are what is tested
    reach = "examples.reach:ResolvedRateReach"
    silent = "tests.silent_controller:Silent"
    out = tmp_path / "runs"
    done = subprocess.run(
        [
            *(sys.executable, "-m", "deploy.cli", "experiment", "prism"),
            *("--controllers", f"ik,{reach},{silent}", "--vertices", str(targets)),
            *("--trial-timeout", "8", "--settle", "1", "--out", str(out), "--quiet"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=400,
    )
    assert done.returncode == 1, done.stdout + done.stderr
    (line,) = done.stderr.strip().splitlines()
    assert line.startswith(f"aicub: the run failed: the swap of right_arm to {silent} failed")
    (results_file,) = out.glob("*/results.json")
    assert str(results_file.parent) in line
    results = json.loads(results_file.read_text())
    assert results["controllers"] == ["ik", reach]
    assert results["failed"] in line
    mine = results[reach]
    assert set(mine) == set(results["ik"]) and len(mine["vertices"]) == 1
    assert mine["reached"] == 1 and mine["mean_error_cm"] < 0.5
    # its span (about 2.3 s) starts and ends on trial marks between ticks: one tick is 0.45/s
    assert mine["ticks_per_sim_s"] == pytest.approx(50.0, abs=0.5)
    again = prism.summarize(results["record"], results["seed"], results["discrepancy"])
    mine.pop("ticks_per_sim_s")
    assert again["controllers"] == ["ik", reach] and again[reach] == mine
