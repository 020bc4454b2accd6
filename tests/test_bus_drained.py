"""Subscriptions into an inbox (``Bus.subscribe(..., inbox=...)``, :class:`protocols.bus.Inbox`):
samples wait in zenoh's channel until the consumer's thread takes them, every one decoded,
checked, handed on in order and accounted; a consumer that stops taking keeps its newest
samples and holds nobody back. Real zenoh sessions through a router on a free port."""

from __future__ import annotations

import threading

import pytest

from deploy.harness import wait_until
from protocols.bus import Inbox
from protocols.messages import JointState

KEY = "test/inbox/state"
OTHER = "test/inbox/other"
MARKER = "test/inbox/marker"


def state(n: int) -> JointState:
    return JointState(t=0.01 * n, seq=n, names=["a"], position=[float(n)], velocity=[0.0])


def heard(publisher, *marked: threading.Event) -> None:
    """Markers until every subscriber hears one (their subscriptions are then matched: a
    marker that only the first heard could have gone out before the router knew of the
    second's subscription, and then no later one would come)."""
    wait_until(
        "the subscribers to hear",
        lambda: publisher.publish(MARKER, state(0)) or all(m.wait(0.1) for m in marked),
        10,
    )
    for event in marked:
        event.clear()


def publish_batch(publisher, marked: threading.Event, count: int) -> None:
    """``count`` states, one bad payload among them, then a marker: when it is in, so is the
    batch (one session, one priority, in order)."""
    heard(publisher, marked)
    for n in range(count):
        publisher.publish(KEY, state(n))
        if n == 1:
            publisher.publish(KEY, b"\x93not a state")
    publisher.publish(MARKER, state(0))
    assert marked.wait(10)


def test_samples_wait_for_the_take_and_each_is_decoded_checked_and_handed_on_in_order(stack):
    publisher, subscriber = stack.bus(), stack.bus()
    inbox = Inbox()
    got: list[tuple[int, str]] = []
    marked = threading.Event()
    subscriber.subscribe(
        KEY,
        JointState,
        lambda _k, m: got.append((m.seq, threading.current_thread().name)),
        inbox=inbox,
    )
    subscriber.subscribe(MARKER, JointState, lambda _k, _m: marked.set())
    publish_batch(publisher, marked, 5)
    # Arrived (the marker after them is in), but nothing handled, not even the bad one.
    assert got == [] and subscriber.rejections.total == 0
    assert inbox.take() == 6  # 5 states and the bad payload
    here = threading.current_thread().name
    assert got == [(n, here) for n in range(5)]
    assert subscriber.rejections.snapshot() == {KEY: 1}
    assert inbox.take() == 0


def test_a_raw_subscription_waits_too_and_shares_the_inbox_with_a_typed_one(stack):
    publisher, subscriber = stack.bus(), stack.bus()
    inbox = Inbox()
    raw: list[tuple[str, bytes]] = []
    typed: list[int] = []
    marked = threading.Event()
    subscriber.subscribe_raw(
        KEY, lambda s: raw.append((str(s.key_expr), s.payload.to_bytes())), inbox=inbox
    )
    subscriber.subscribe(OTHER, JointState, lambda _k, m: typed.append(m.seq), inbox=inbox)
    subscriber.subscribe(MARKER, JointState, lambda _k, _m: marked.set())
    heard(publisher, marked)
    publisher.publish(KEY, state(7))
    publisher.publish(KEY, b"\x93not a state")  # raw: passed on as it is
    publisher.publish(OTHER, state(8))
    publisher.publish(MARKER, state(0))
    assert marked.wait(10)
    assert raw == [] and typed == []
    assert inbox.take() == 3
    assert raw == [(KEY, state(7).encode()), (KEY, b"\x93not a state")]
    assert typed == [8] and subscriber.rejections.total == 0


def test_a_consumer_that_stops_taking_keeps_its_newest_samples_and_holds_nobody_back(stack):
    """capacity 4, 40 states, never taken meanwhile: its session goes on receiving (the marker
    behind them is in at once), a plain subscriber in another session gets every state, and
    the take finds the 4 newest. (With a channel that waits for room, a hung controller held
    the router's traffic to everyone back for ~5 s, until zenoh closed its link.)"""
    publisher, subscriber, other = stack.bus(), stack.bus(), stack.bus()
    inbox = Inbox(capacity=4)
    got: list[int] = []
    everything: list[int] = []
    marked, other_marked = threading.Event(), threading.Event()
    subscriber.subscribe(KEY, JointState, lambda _k, m: got.append(m.seq), inbox=inbox)
    subscriber.subscribe(MARKER, JointState, lambda _k, _m: marked.set())
    other.subscribe(KEY, JointState, lambda _k, m: everything.append(m.seq))
    other.subscribe(MARKER, JointState, lambda _k, _m: other_marked.set())
    heard(publisher, marked, other_marked)
    everything.clear()
    for n in range(40):
        publisher.publish(KEY, state(n))
    publisher.publish(MARKER, state(0))
    assert marked.wait(10)  # not behind the full channel
    wait_until("every state at the other", lambda: len(everything) == 40, 10)
    assert everything == list(range(40))
    assert inbox.take() == 4
    assert got == [36, 37, 38, 39]


def test_a_lockstep_wait_takes_the_inbox_and_counts_what_was_delivered(stack):
    publisher, subscriber = stack.bus(), stack.bus()
    publisher.lockstep("pub")
    ledger = subscriber.lockstep("sub")
    inbox = Inbox()
    got: list[int] = []
    subscriber.subscribe(KEY, JointState, lambda _k, m: got.append(m.seq), inbox=inbox)
    marked = threading.Event()
    subscriber.subscribe(MARKER, JointState, lambda _k, _m: marked.set())
    publish_batch(publisher, marked, 4)
    watermark = {("pub", KEY): 5}  # 4 states and the bad one, numbered alike
    # Not taken: not received, so a tick would wait for it.
    assert ledger.missing(watermark) == watermark
    assert ledger.wait(watermark, timeout=0.05) == watermark and got == []
    assert ledger.wait(watermark, timeout=10, take=inbox.take) == {}
    assert got == [0, 1, 2, 3]
    assert subscriber.rejections.snapshot() == {KEY: 1}


def test_an_inbox_needs_room():
    with pytest.raises(ValueError, match="capacity"):
        Inbox(capacity=0)
