"""Live steps that the trial-based experiments share: a fresh start, a target held, a reach.

A trial starts from the start pose with the controllers' beliefs at the encoders, as a new run
of the controller would: the controllers are stopped (the robot's boards hold the arm), the
world is reset (arm pose, object, markers) and the controllers are started again through the
supervisor. Resetting the world under a running controller instead leaves its belief and its
integrated action at the previous trial's end, and the arm drifts off the start pose before
the belief catches up.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from experiments.stack import RunningStack
from experiments.watch import Latest, Watcher
from protocols import keys
from protocols.rpc import RpcError

log = logging.getLogger("aicub.experiments")

#: Sim seconds between two repeats of a held target (the controllers keep the last one).
TARGET_REPEAT_S = 0.5


def fresh_start(
    stack: RunningStack,
    watcher: Watcher,
    controllers: Sequence[str],
    pose: Mapping[str, float] | None = None,
    settle_s: float = 0.3,
    on_reset: Callable[[float], None] | None = None,
) -> float:
    """Stop ``controllers``, reset the world (to ``pose``, joint id → rad, else the start
    pose), start them again in order and let ``settle_s`` sim seconds pass; returns the sim
    time. ``on_reset(t)`` runs between the reset and the first start (the supervisor starts
    one controller at a time, so a controller started early may move before the last one is
    up: a record tells each one's start by its first Belief)."""
    for name in controllers:
        stack.supervisor("stop", name=name)
    if pose:
        stack.world("reset", pose=dict(pose))
    else:
        stack.world("reset")
    if on_reset is not None:
        on_reset(watcher.wait_sim(watcher.t + 0.01))
    for name in controllers:
        stack.supervisor("start", name=name)
    return watcher.wait_sim(watcher.t + settle_s)


def hold(
    watcher: Watcher,
    send: Callable[[float], None],
    sim_s: float,
    done: Callable[[Latest], bool] | None = None,
    every: float = 0.02,
) -> bool:
    """Run for up to ``sim_s`` sim seconds calling ``send(t)`` every ``TARGET_REPEAT_S`` (first
    at once); stop early once ``done(latest)`` holds. Returns whether ``done`` held."""
    last = [-np.inf]

    def tick(t: float) -> None:
        if t - last[0] >= TARGET_REPEAT_S:
            send(t)
            last[0] = t

    tick(watcher.t)
    return watcher.wait_until(done or (lambda _s: False), sim_s, every, tick)


def seen_pixel_error(latest: Latest, target: np.ndarray) -> float | None:
    """Distance (px) of the hand's left-eye pixel from a 2-D target, None while unseen."""
    hand = latest.hand
    if hand is None or not hand.left.visible:
        return None
    return float(np.hypot(hand.left.u - target[0], hand.left.v - target[1]))


def finish(
    stack: RunningStack,
    watcher: Watcher,
    experiment: str,
    wall_timeout: float = 30.0,
    **fields,
) -> bool:
    """Mark the run's end, then wait until the recorder has written every mark this stack
    published (its ``status`` counts per key): on a loaded machine the recorder runs a second
    or more behind, and what it has not received when the deployment stops is lost. Returns
    whether it caught up within ``wall_timeout`` s."""
    stack.event(experiment, watcher.t, "end", **fields)
    key = keys.experiment_events(experiment)
    deadline = time.monotonic() + wall_timeout
    while time.monotonic() < deadline:
        try:
            counts = stack.recorder_status()["counts"]
        except RpcError:
            counts = {}
        if counts.get(key, 0) >= stack.published.get(key, 0):
            return True
        time.sleep(0.2)
    log.warning("the recorder did not write every %s mark within %.0f s", key, wall_timeout)
    return False
