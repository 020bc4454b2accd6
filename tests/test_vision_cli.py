"""``aicub vision`` options: the help shows defaults in the syntax the options take, and
numbers out of range are refused by argparse with the option's name."""

from __future__ import annotations

import pytest

from components.vision.detection import AUTHORS_HAND, AUTHORS_OBJECT, SIM_HAND, HsvRange
from components.vision.service import SIM_TARGETS, _target, hsv_option, parse_args


def help_text(capsys) -> str:
    with pytest.raises(SystemExit):
        parse_args(["--help"])
    return " ".join(capsys.readouterr().out.split())


def test_the_help_shows_the_defaults_and_the_authors_values_as_the_options_take_them(capsys):
    text = help_text(capsys)
    assert "default 15,100,50:35,255,255" in text
    assert "the authors' on the real iCub: 15,101,144:34,231,255" in text
    assert "the authors' on the real iCub: 90,75,0:105,255,255" in text
    assert str(AUTHORS_HAND.ranges[0]) == "15,101,144:34,231,255"
    assert str(AUTHORS_OBJECT.ranges[0]) == "90,75,0:105,255,255"
    for name, colours in SIM_TARGETS.items():
        for hsv in colours.ranges:
            assert str(hsv) in text
            # what the help shows is what the option reads back
            parsed = _target(name, [str(hsv)], colours, 12.0)
            assert parsed.ranges == (HsvRange.parse(str(hsv)),) == (hsv,)
    assert SIM_HAND.ranges[0] == HsvRange((15, 100, 50), (35, 255, 255))


@pytest.mark.parametrize(
    ("option", "value", "rule"),
    [
        ("--pair-tolerance", "0", "> 0"),
        ("--pair-tolerance", "-0.0001", "> 0"),
        ("--max-reprojection-px", "0", "> 0"),
        ("--max-reprojection-px", "inf", "> 0"),
        ("--stats-interval", "nan", "> 0"),
        ("--stats-interval", "ten", "is not a number"),
        ("--min-area", "-1", "≥ 0"),
    ],
)
def test_numbers_out_of_range_are_refused_naming_the_option(capsys, option, value, rule):
    with pytest.raises(SystemExit):
        parse_args([option, value])
    err = capsys.readouterr().err
    assert f"argument {option}: {value!r}" in err and rule in err


def test_numbers_in_range_are_taken():
    args = parse_args(["--min-area", "0", "--pair-tolerance", "2e-4", "--max-reprojection-px", "3"])
    assert (args.min_area, args.pair_tolerance, args.max_reprojection_px) == (0.0, 2e-4, 3.0)
    assert args.stats_interval == 10.0


def test_a_bad_hsv_range_names_its_option():
    with pytest.raises(SystemExit, match="--hand-left-hsv: HSV lower: expected 3 values, got 2"):
        _target("hand_left", ["1,2:3,4,5"], SIM_TARGETS["hand_left"], 12.0)
    assert hsv_option("hand_left") == "--hand-left-hsv"
