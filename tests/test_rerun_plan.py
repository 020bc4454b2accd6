"""The re-run's plan (what to feed before each tick) and its comparison, on made-up records."""

from __future__ import annotations

import math

import msgpack
import pytest

from components.records.reader import RawMessage
from components.rerun.divergence import compare, largest_difference
from components.rerun.plan import PlanError, make_plan
from protocols.messages import ClockDone, ClockTick


def raw(key: str, payload: bytes) -> RawMessage:
    return RawMessage(key, 0, 0, payload, "")


def tick(t: float, *members: str) -> RawMessage:
    message = ClockTick(
        t=t,
        seq=0,
        members=list(members),
        due=list(members),
        producers=[],
        keys=[],
        counts=[],
        command_latency=0.013,
        observation_latency=0.01,
    )
    return raw("icubSim/clock/tick", message.encode())


def data(key: str, t: float, **fields) -> RawMessage:
    return raw(key, msgpack.packb({"v": 1, "t": t, "seq": 0, **fields}))


def done(name: str, t: float, keys: list[str]) -> RawMessage:
    message = ClockDone(t=t, seq=0, name=name, keys=keys, counts=[1] * len(keys))
    return raw(f"icubSim/clock/done/{name}", message.encode())


RECORD = [
    tick(0.010, "vision"),  # before the arm joined
    data("icubSim/torso/state", 0.010),
    tick(0.020, "arm", "vision"),
    data("icubSim/torso/state", 0.020),
    data("vision/hand", 0.015),
    data("icubSim/torso/command/arm", 0.020, source="arm"),
    data("icubSim/torso/command/other", 0.020, source="other"),
    done("arm", 0.020, ["icubSim/torso/command/arm"]),
    tick(0.030, "arm", "vision"),
    data("icubSim/torso/state", 0.030),
    data("controllers/arm/target", 0.025),
    data("icubSim/torso/command/arm", 0.030, source="arm"),
    data("icubSim/torso/state", 0.040),  # after the last tick: not fed
    data("aicub/liveliness", 0.030),
]


def test_inputs_go_before_the_first_tick_at_or_after_their_stamp_from_the_members_join():
    plan = make_plan(RECORD, "icubSim", "arm")
    assert [i.tick.t for i in plan.instants] == [0.020, 0.030]
    fed = [[(m.key, msgpack.unpackb(m.payload)["t"]) for m in i.inputs] for i in plan.instants]
    assert fed == [
        [
            ("icubSim/torso/state", 0.020),
            ("vision/hand", 0.015),
            ("icubSim/torso/command/other", 0.020),  # another sender's: an input like any other
        ],
        [("icubSim/torso/state", 0.030), ("controllers/arm/target", 0.025)],
    ]


def test_outputs_are_the_members_own_messages_on_the_keys_it_reported():
    plan = make_plan(RECORD, "icubSim", "arm")
    assert plan.output_keys == ["icubSim/torso/command/arm"]
    sources = [msgpack.unpackb(p)["source"] for p in plan.outputs["icubSim/torso/command/arm"]]
    assert sources == ["arm", "arm"]


def test_a_record_without_ticks_or_without_the_member_is_refused():
    with pytest.raises(PlanError, match="not recorded in lockstep"):
        make_plan(RECORD[1:2], "icubSim", "arm")
    with pytest.raises(PlanError, match=r"never took part.*arm, vision"):
        make_plan(RECORD, "icubSim", "head")


def test_largest_difference_of_numbers_at_the_same_place_and_other_shapes():
    assert largest_difference({"a": [1.0, 2.0]}, {"a": [1.0, 2.5]}) == 0.5
    assert largest_difference({"a": [1.0]}, {"a": [1.0, 2.0]}) == math.inf
    assert largest_difference({"a": None}, {"a": [1.0]}) == math.inf
    assert largest_difference({"a": "x"}, {"a": "x"}) == 0.0
    assert largest_difference({"a": True}, {"a": 1}) == math.inf


def test_compare_counts_identical_messages_and_the_first_difference():
    a = [msgpack.packb({"t": t, "values": [t]}) for t in (0.02, 0.04, 0.06)]
    b = [a[0], msgpack.packb({"t": 0.04, "values": [0.1]}), a[2]]
    (row,) = compare({"k": a}, {"k": b})
    assert (row.recorded, row.rerun, row.identical) == (3, 3, 2)
    assert row.first_difference_t == 0.04
    assert row.largest == pytest.approx(0.06)
    assert not row.same
    (short,) = compare({"k": a}, {"k": a[:2]})
    assert (short.identical, short.same) == (2, False)
