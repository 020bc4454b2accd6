"""The fault campaign on a running reach deployment: each fault, what it did, how long it took.

:class:`Reach` runs the reaching experiment under the supervisor (``aicub up``: router, robot
server, vision, the active inference head and arm, recorder) with the object moving back and
forth in front of the robot, so that the head and the arm keep moving, and watches the bus
from the test's side (:class:`Watch`: every state, belief and observation with its wall-clock
arrival). Each ``*_episode`` function injects one fault, waits for the stack to recover, and
returns an :class:`Outcome` with its figures; the tests assert on them and
``benchmarks/faults_bench.py`` repeats them for the table of ``docs/RELIABILITY.md``.

Time: ``wall`` is ``time.monotonic()`` in the test; the robot's own figures are in sim time
``t`` (its obeyed-command log, its states), which at ``--rtf 1`` runs at wall speed.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from components.records.reader import Recording
from deploy.harness import ComponentSpec, process_tree, running, start_deployment, wait_until
from protocols import keys
from protocols.bus import Bus
from protocols.messages import Belief, JointCommand, JointState, Observation, Touch
from protocols.rpc import RpcError, encode_request

ROBOT = keys.DEFAULT_ROBOT
#: The arm controller's parts and the head's.
ARM_PARTS = ("torso", "right_arm")
HEAD_PARTS = ("head",)
#: After the last obeyed command: the board's watchdog (0.1 s) plus the servo settling.
WATCHDOG_SETTLE = 0.1 + 0.15
#: The longest gap (s of sim time) between two obeyed commands of a controller whose links to
#: the robot held: a few of its 20 ms periods, well short of the watchdog's 0.1 s.
COMMAND_GAP_KEPT_S = 0.08
#: A joint "stands still" below this speed (rad/s, 2.9 deg/s): a stopped arm leaning on the
#: moving object shows up to 2 deg/s; the controllers drive it at 5 to 10 deg/s.
STILL = 0.05
#: How far a controller's first belief about a restarted robot may be from its encoders: one
#: update step (T = 20 ms) of the belief's dynamics after the reset (0° seen, against ~18° for
#: the belief it held about the robot that died).
FIRST_STEP = np.radians(2.0)
#: Longest gap between a running controller's commands while another process restarts: the
#: restart loads both cores for a second (0.22 s seen), so the watchdog may stop the arm once.
LOADED_GAP = 0.5
#: How far a joint may pass its limit: the servo's overshoot at the speed limit (0.5°).
LIMIT_TOLERANCE = 0.012
#: The object goes back and forth between these points (m, root frame) every SWING s: in
#: view, a little beyond the hand's reach, so that the arm keeps following it (moving >2°/s
#: 83% of the time) and seldom touches it (13%; 56% at reach, where a touch stops the action
#: and the swinging object pushes the arm).
SWING_POINTS = ([-0.40, 0.02, 0.12], [-0.40, 0.16, 0.12])
SWING = 3.0
#: The recorder's --flush-interval in the deployment below (s).
FLUSH_INTERVAL = 0.5

#: The reach deployment the faults are injected into: quick restarts, generous start-up.
DEPLOYMENT_TABLES: dict[str, dict[str, Any]] = {
    "router": {"lease_ms": 1000},
    "supervisor": {"stop_timeout_s": 5, "kill_timeout_s": 3},
    "defaults": {
        "restart": "on-failure",
        "backoff_s": 0.2,
        "backoff_max_s": 1.0,
        "max_restarts": 10,
        "restart_window_s": 60,
        "start_timeout_s": 90,
    },
}
COMPONENTS = [
    ComponentSpec("sim", "sim", settings={"env": {"MUJOCO_GL": "egl"}}),
    ComponentSpec("vision", "vision"),
    ComponentSpec(
        "head", "head", ["--name", "{name}"], controls=["head"], controller="active-inference"
    ),
    ComponentSpec(
        "arm_ai",
        "arm",
        ["--arm", "right", "--controller", "active-inference", "--name", "{name}"],
        controls=["torso", "right_arm"],
        controller="active-inference",
    ),
    ComponentSpec(
        "recorder",
        "record",
        ["-o", "{run_dir}/record.mcap", "--flush-interval", str(FLUSH_INTERVAL)],
    ),
]


@dataclass
class Outcome:
    """One fault injected: what, the recovery time (wall s), other figures, problems seen."""

    fault: str
    recovery_s: float | None = None
    figures: dict[str, float] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def check(self, condition: bool, problem: str) -> None:
        if not condition:
            self.problems.append(problem)


class Watch:
    """Everything the test sees on the bus, with its wall-clock arrival (thread-safe)."""

    def __init__(self, bus: Bus) -> None:
        self._lock = threading.Lock()
        self.messages: dict[str, list[tuple[float, Any]]] = defaultdict(list)
        bus.subscribe(f"{ROBOT}/*/state", JointState, self._add)
        bus.subscribe("controllers/*/belief", Belief, self._add)
        bus.subscribe("vision/*", Observation, self._add)
        bus.subscribe(f"{ROBOT}/skin/*", Touch, self._add)
        bus.subscribe(keys.commands(ROBOT), JointCommand, self._add)

    def _add(self, key: str, message: Any) -> None:
        with self._lock:
            self.messages[key].append((time.monotonic(), message))

    def since(self, key: str, wall: float) -> list[tuple[float, Any]]:
        with self._lock:
            return [(w, m) for w, m in self.messages[key] if w >= wall]

    def first_after(
        self, key: str, wall: float, where: Callable[[Any], bool] | None = None
    ) -> tuple[float, Any] | None:
        """The first message on ``key`` that arrived after ``wall`` (and satisfies ``where``)."""
        return next((x for x in self.since(key, wall) if where is None or where(x[1])), None)

    def last_before(self, key: str, wall: float) -> tuple[float, Any] | None:
        with self._lock:
            got = [(w, m) for w, m in self.messages[key] if w < wall]
        return got[-1] if got else None


class Reach:
    """The reach deployment, its supervisor, and the test's view of the bus."""

    def __init__(self, tmp_path: Path, links: str = "direct") -> None:
        """``links``: the deployment's ``[router] links`` (direct: the components linked to
        each other; routed: every message through the router)."""
        self.links = links
        tables = DEPLOYMENT_TABLES | {"router": DEPLOYMENT_TABLES["router"] | {"links": links}}
        self.d = start_deployment(tmp_path, "faults", COMPONENTS, **tables)
        self.d.wait_up(240)
        self.bus = self.d.bus()
        self.watch = Watch(self.bus)
        self.limits = {p: self.part_info(p) for p in (*ARM_PARTS, *HEAD_PARTS)}
        self.swing()
        self.wait_moving()

    # --- the robot -------------------------------------------------------------------------

    def part_info(self, part: str, timeout: float = 5.0) -> dict[str, Any]:
        return self.bus.call(keys.part_rpc(ROBOT, part), encode_request("info"), timeout)

    def world_info(self) -> dict[str, Any]:
        return self.bus.call(keys.world_rpc(ROBOT), encode_request("info"), 5.0)

    def swing(self) -> None:
        """Move the object back and forth (again: a restarted robot server starts it still)."""
        points = [SWING_POINTS[i % 2] for i in range(200)]
        times = [SWING * i for i in range(200)]
        self.bus.call(
            keys.world_rpc(ROBOT), encode_request("set_object", waypoints=points, times=times), 5
        )

    def wait_moving(self, timeout: float = 60.0) -> None:
        """Until the arm controller has moved the arm in the last second."""

        def moving() -> bool:
            states = self.watch.since(keys.state(ROBOT, "right_arm"), time.monotonic() - 1.0)
            return any(np.max(np.abs(s.velocity)) > STILL for _, s in states)

        wait_until("the arm to move", moving, timeout, 0.2)

    def unit(self, name: str) -> dict[str, Any]:
        return self.d.unit(name)

    def replaced(self, name: str, old_pid: int, timeout: float = 60.0) -> dict[str, Any]:
        """Wait until ``name`` runs again as another process with its token; its status."""

        def again() -> dict[str, Any] | None:
            try:
                u = self.unit(name)
            except (AssertionError, RpcError):
                return None
            ok = u["state"] == "running" and u["pid"] not in (None, old_pid)
            return u if ok and (u["alive"] or name == "router") else None

        return wait_until(f"{name} to be replaced", again, timeout, 0.05)

    def all_live(self) -> dict[str, Any] | None:
        """The supervisor's status once every unit runs and every component is live."""
        status = self.d.status()
        ok = status is not None and all(
            u["state"] == "running" and u["alive"] in (True, None) for u in status["units"]
        )
        return status if ok else None

    def active_source(self, part: str) -> str | None:
        try:
            return self.part_info(part, timeout=1.0)["active_source"]
        except RpcError:
            return None

    def obeyed(self, part: str) -> list[tuple[float, str]]:
        return [(t, s) for t, s in self.part_info(part)["obeyed_log"]]

    def within_limits(self, outcome: Outcome) -> None:
        """Every state received so far within its joint limits (+ the servo overshoot)."""
        worst = 0.0
        for part, info in self.limits.items():
            lower, upper = np.array(info["lower"]), np.array(info["upper"])
            for _, s in self.watch.since(keys.state(ROBOT, part), 0.0):
                q = np.array(s.position)
                worst = max(worst, float(np.max(q - upper)), float(np.max(lower - q)))
        outcome.figures["beyond_limit_deg"] = max(0.0, np.degrees(worst))
        outcome.check(worst < LIMIT_TOLERANCE, f"a joint {np.degrees(worst):.2f}° past its limit")

    def close(self) -> None:
        self.d.close()


# --- what a fault leaves behind ----------------------------------------------------------------


def command_gap(log: list[tuple[float, str]], source: str, after_t: float) -> tuple[float, float]:
    """(sim t of the last command from ``source`` before its longest gap after ``after_t``, sim
    t of the first one after it)."""
    times = np.array([t for t, s in log if s == source and t >= after_t])
    if times.size < 2:
        raise AssertionError(f"no commands from {source} after t={after_t:.2f}: {log[-5:]}")
    i = int(np.argmax(np.diff(times)))
    return float(times[i]), float(times[i + 1])


#: A state this close (s of sim time) to a palm contact may show the object pushing the arm.
CONTACT_MARGIN = 0.1


def contact_times(watch: Watch, wall: float) -> np.ndarray:
    """Sim times of the palm contacts reported after ``wall`` (either hand)."""
    return np.array(
        [
            m.t
            for hand in ("right_hand", "left_hand")
            for _, m in watch.since(keys.skin(ROBOT, hand), wall)
            if m.contact
        ]
    )


def touched(watch: Watch, wall: float, t_from: float, t_to: float) -> bool:
    """Whether a palm touched the object in sim [t_from − margin, t_to + margin]."""
    contacts = contact_times(watch, wall)
    return bool(np.any((contacts > t_from - CONTACT_MARGIN) & (contacts < t_to + CONTACT_MARGIN)))


def stood_still(
    watch: Watch,
    parts: tuple[str, ...],
    wall: float,
    t_from: float,
    t_to: float,
    contacts_too: bool = False,
) -> tuple[float, int]:
    """(largest |joint velocity| in rad/s, number of states) of ``parts`` in sim [t_from,
    t_to), among the states that arrived after ``wall`` (a restarted robot's clock repeats).

    States near a palm contact are left out unless ``contacts_too``: the moving object brushing
    the stopped arm moves its joints (up to 16 deg/s seen) although nothing commands them."""
    contacts = contact_times(watch, wall) if not contacts_too else np.array([])
    fastest, n = 0.0, 0
    for part in parts:
        for _, s in watch.since(keys.state(ROBOT, part), wall):
            touching = contacts.size and np.min(np.abs(contacts - s.t)) < CONTACT_MARGIN
            if t_from <= s.t < t_to and not touching:
                fastest = max(fastest, float(np.max(np.abs(s.velocity))))
                n += 1
    return fastest, n


def displacement(
    watch: Watch, parts: tuple[str, ...], wall: float, t_from: float, t_to: float
) -> float | None:
    """Largest joint displacement (rad) of ``parts`` between their last states before sim
    times ``t_from`` and ``t_to`` (states arrived after ``wall``), None if either is missing."""
    moved = 0.0
    for part in parts:
        states = [s for _, s in watch.since(keys.state(ROBOT, part), wall)]
        start = [s for s in states if s.t <= t_from]
        end = [s for s in states if s.t < t_to]
        if not start or not end or end[-1].t <= start[-1].t:
            return None
        q0 = max(start, key=lambda s: s.t).position
        q1 = max(end, key=lambda s: s.t).position
        moved = max(moved, float(np.max(np.abs(np.subtract(q1, q0)))))
    return moved


def watchdog_stops(reach: Reach, parts: tuple[str, ...]) -> int:
    """How many times the robot's watchdog has stopped ``parts`` so far (summed)."""
    return sum(reach.part_info(p)["watchdog_stops"] for p in parts)


def watchdog_stopped(
    reach: Reach, outcome: Outcome, parts: tuple[str, ...], source: str, wall: float, stops: int
) -> None:
    """The parts stood still from the watchdog's stop to the next obeyed command of
    ``source``, after a fault at ``wall``; ``stops``: the parts' watchdog counts (summed)
    before it."""
    t_fault = reach.watch.last_before(keys.state(ROBOT, parts[-1]), wall)[1].t
    last, resumed = command_gap(reach.obeyed(parts[-1]), source, t_fault - 1.0)
    fastest, n = stood_still(reach.watch, parts, wall - 2.0, last + WATCHDOG_SETTLE, resumed)
    before, _ = stood_still(reach.watch, parts, wall - 2.0, last - 0.5, last, contacts_too=True)
    outcome.figures["commands_gap_s"] = resumed - last
    outcome.figures["moving_before_deg_s"] = np.degrees(before)
    outcome.figures["still_states"] = n
    # Without a router the robot's states queue up (then drop) in its outbox: the window may
    # hold none, but the robot's position across it tells as much.
    moved = displacement(reach.watch, parts, wall - 2.0, last + WATCHDOG_SETTLE, resumed)
    pushed = touched(reach.watch, wall - 2.0, last, resumed)
    outcome.figures["object_touched"] = float(pushed)
    if moved is not None and not pushed:
        outcome.figures["moved_uncommanded_deg"] = np.degrees(moved)
        outcome.check(moved < STILL * (resumed - last), f"moved {moved:.3f} rad uncommanded")
    if n:
        outcome.figures["still_max_deg_s"] = np.degrees(fastest)
        outcome.check(fastest < STILL, f"moved at {fastest:.4f} rad/s with no command")
    stopped = watchdog_stops(reach, parts) - stops
    last_commands = [reach.watch.last_before(keys.command(ROBOT, p, source), wall) for p in parts]
    moving = any(c and any(c[1].values) for c in last_commands)
    outcome.figures["last_command_moving"] = float(moving)
    # A part whose last command was "stand still" (velocity 0: the palm touches the object,
    # the target is reached) has nothing for the watchdog to stop.
    outcome.check(stopped >= 1 or not moving, "the watchdog did not stop the commanded motion")
    outcome.check(
        n > 0 or moved is not None or stopped > 0 or not moving,
        "nothing seen of the robot while nothing commanded it",
    )
    outcome.figures["watchdog_stops"] = stopped


def sim_now(reach: Reach) -> float:
    return reach.watch.since(keys.state(ROBOT, "torso"), 0.0)[-1][1].t


# --- the episodes ------------------------------------------------------------------------------


def kill_controller_episode(reach: Reach, name: str, sig: signal.Signals) -> Outcome:
    """SIGKILL or SIGSTOP a controller: the robot stops by its watchdog; the supervisor
    replaces the process (a stopped one once its liveliness lease expires); the new one starts
    from the encoders and the robot obeys it again."""
    parts = ARM_PARTS if name.startswith("arm") else HEAD_PARTS
    outcome = Outcome(f"{sig.name} {name}")
    old = reach.unit(name)
    stops = watchdog_stops(reach, parts)
    wall = time.monotonic()
    os.kill(old["pid"], sig)
    new = reach.replaced(name, old["pid"])
    outcome.figures["replaced_s"] = time.monotonic() - wall
    belief_key = keys.belief(name)
    first = wait_until(
        f"a belief from the new {name}", lambda: reach.watch.first_after(belief_key, wall + 0.3), 30
    )
    outcome.recovery_s = first[0] - wall
    belief: Belief = first[1]
    # A new process starts from the encoders (clipped to its belief's soft limits: a head
    # joint beyond them reads up to 2° off); the real test of resynchronising is the robot's.
    start_error = float(np.max(np.abs(np.subtract(belief.mu, belief.encoders))))
    outcome.figures["first_belief_vs_encoders_deg"] = np.degrees(start_error)
    outcome.check(new["restarts"] == old["restarts"] + 1, "not counted as a restart")
    outcome.check(not running(old["pid"]), "the old process still runs")
    if sig == signal.SIGSTOP:
        outcome.check("liveliness token lost" in (new["last_exit"] or ""), "not a lost lease")
    time.sleep(0.5)  # a few of the new controller's commands
    watchdog_stopped(reach, outcome, parts, name, wall, stops)
    reach.within_limits(outcome)
    return outcome


def kill_vision_episode(reach: Reach) -> Outcome:
    """SIGKILL vision: the supervisor restarts it, observations resume; the arm controller
    goes on commanding the robot on its encoders meanwhile (no watchdog stop)."""
    outcome = Outcome("SIGKILL vision")
    old = reach.unit("vision")
    t_sim = sim_now(reach)
    wall = time.monotonic()
    os.kill(old["pid"], signal.SIGKILL)
    reach.replaced("vision", old["pid"])
    # An observation in flight when the old process died arrives within milliseconds.
    first = wait_until(
        "observations again", lambda: reach.watch.first_after(keys.VISION_HAND, wall + 0.3), 30
    )
    outcome.recovery_s = first[0] - wall
    last = reach.watch.last_before(keys.VISION_HAND, wall + 0.0)
    outcome.figures["observations_gap_s"] = first[1].t - last[1].t if last else float("nan")
    log = [t for t, s in reach.obeyed("right_arm") if s == "arm_ai" and t >= t_sim]
    gaps = np.diff(log)
    outcome.figures["arm_commands_max_gap_s"] = float(gaps.max()) if gaps.size else float("nan")
    outcome.check(gaps.size > 0 and gaps.max() < LOADED_GAP, "the arm stopped being commanded")
    reach.within_limits(outcome)
    return outcome


def kill_robot_episode(reach: Reach, sig: signal.Signals = signal.SIGKILL) -> Outcome:
    """SIGKILL (or SIGSTOP) the robot server: the supervisor starts a new one (at the start
    pose, sim time from 0); the controllers drop their state and reset their belief to the new
    encoders; the supervisor hands the parts back to them."""
    outcome = Outcome(f"{sig.name} sim")
    old = reach.unit("sim")
    old_belief = reach.watch.since(keys.belief("arm_ai"), 0.0)[-1][1]
    wall = time.monotonic()
    os.kill(old["pid"], sig)
    reach.replaced("sim", old["pid"])
    state_key = keys.state(ROBOT, "right_arm")
    # The new robot's clock starts again from 0; the old one's last states, queued in its
    # outbox, may still arrive with times a little before the belief's.
    before_restart = old_belief.t - 1.0

    def new_robot(m: Any) -> bool:
        return m.t < before_restart

    first_state = wait_until(
        "states of the new robot", lambda: reach.watch.first_after(state_key, wall, new_robot), 30
    )
    outcome.recovery_s = first_state[0] - wall
    for name in ("arm_ai", "head"):
        first = wait_until(
            f"{name}'s belief about the new robot",
            lambda name=name: reach.watch.first_after(keys.belief(name), wall, new_robot),
            30,
        )
        outcome.figures[f"{name}_resumed_s"] = first[0] - wall
        error = float(np.max(np.abs(np.subtract(first[1].mu, first[1].encoders))))
        outcome.figures[f"{name}_belief_vs_encoders_deg"] = np.degrees(error)
        outcome.check(error < FIRST_STEP, f"{name} kept a stale belief ({error:.3f} rad)")
        if name == "arm_ai":
            moved = np.max(np.abs(np.subtract(old_belief.mu, first[1].mu)))
            outcome.figures["old_vs_new_belief_deg"] = np.degrees(moved)
    source = wait_until("the arm handed back", lambda: reach.active_source("right_arm"), 15)
    outcome.check(source == "arm_ai", f"the arm's active source is {source}")
    reach.swing()
    reach.within_limits(outcome)
    return outcome


def kill_recorder_episode(reach: Reach) -> Outcome:
    """SIGKILL the recorder: its file stays readable and lacks what was not flushed yet (the
    flush interval, plus whatever the writer had fallen behind on a loaded machine); the
    restarted recorder writes the rest of the run to a new file next to it."""
    outcome = Outcome("SIGKILL recorder")
    old = reach.unit("recorder")
    first_look = wait_until("the recorder's status", lambda: _recorder_status(reach), 10)
    time.sleep(1.0)
    last_look = wait_until("the recorder's status", lambda: _recorder_status(reach), 10)
    record = Path(last_look["files"][-1])
    before = record.stat().st_size
    wall, epoch = time.monotonic(), time.time()
    os.kill(old["pid"], signal.SIGKILL)
    rate = (last_look["received"] - first_look["received"]) / 1.0  # messages/s, roughly
    backlog = (last_look["received"] - last_look["written"]) / max(rate, 1.0)
    outcome.figures["writer_backlog_s"] = backlog
    reach.replaced("recorder", old["pid"])
    status = wait_until("the new recorder's status", lambda: _recorder_status(reach), 30)
    outcome.recovery_s = time.monotonic() - wall
    files = [Path(f) for f in status["files"]]
    outcome.check(record not in files, f"the restarted recorder writes {record} again")
    outcome.check(record.stat().st_size >= before, "the killed recorder's file shrank")
    last = max(m.log_time for m in Recording(record).raw()) / 1e9
    outcome.figures["lost_s"] = epoch - last
    allowed = FLUSH_INTERVAL + backlog + 1.0
    outcome.check(epoch - last < allowed, f"lost {epoch - last:.2f} s of record (> {allowed:.2f})")
    time.sleep(1.0)
    first = min(m.log_time for m in Recording(files[0]).raw()) / 1e9
    outcome.figures["not_recorded_s"] = first - last
    return outcome


def _recorder_status(reach: Reach) -> dict[str, Any] | None:
    try:
        return reach.bus.call("recorder/recorder/status", encode_request("status"), 1.0)
    except RpcError:
        return None


def kill_router_episode(reach: Reach) -> Outcome:
    """SIGKILL the router: the supervisor restarts it and every component reconnects without
    a restart. With direct links the components keep their links to each other, so the arm's
    commands reach the robot throughout; routed, they stop while it is down, and the robot's
    watchdog stops the arm."""
    outcome = Outcome(f"SIGKILL router ({reach.links} links)")
    restarts = {u["name"]: u["restarts"] for u in reach.d.status()["units"]}
    old = reach.unit("router")
    stops = watchdog_stops(reach, ARM_PARTS)
    wall = time.monotonic()
    os.kill(old["pid"], signal.SIGKILL)
    state_key = keys.state(ROBOT, "right_arm")
    before = reach.watch.last_before(state_key, wall)
    first = wait_until(
        "states through the new router",
        lambda: reach.watch.first_after(state_key, wall + 0.2),
        60,
    )
    outcome.recovery_s = first[0] - wall
    belief = wait_until(
        "beliefs through the new router",
        lambda: reach.watch.first_after(keys.belief("arm_ai"), first[0]),
        30,
    )
    outcome.figures["beliefs_resumed_s"] = belief[0] - wall
    status = wait_until("every component live again", reach.all_live, 60)
    outcome.figures["all_live_s"] = time.monotonic() - wall
    now = {u["name"]: u["restarts"] for u in status["units"]}
    outcome.check(now["router"] == restarts["router"] + 1, "the router was not restarted")
    outcome.check(
        all(now[n] == restarts[n] for n in now if n != "router"),
        f"components restarted instead of reconnecting: {now} vs {restarts}",
    )
    outcome.figures["states_gap_s"] = first[1].t - before[1].t
    if reach.links == "direct":
        # The test's own session is the router's client and saw nothing meanwhile, but the
        # robot's log of obeyed commands shows the arm's reaching it all along, from before
        # the fault to past the router's return, and its watchdog never had to stop the arm.
        t_fault, t_back = before[1].t, first[1].t
        obeyed = [(t, s) for t, s in reach.obeyed(ARM_PARTS[-1]) if t <= t_back]
        times = [t for t, s in obeyed if s == "arm_ai"]
        outcome.check(
            bool(times) and times[0] < t_fault and times[-1] > t_back - COMMAND_GAP_KEPT_S,
            "the robot's log of obeyed commands does not span the router's absence",
        )
        if times:
            last, resumed = command_gap(obeyed, "arm_ai", t_fault - 0.5)
            outcome.figures["commands_gap_s"] = resumed - last
            outcome.check(
                resumed - last < COMMAND_GAP_KEPT_S,
                f"the arm's commands stopped for {resumed - last:.2f} s of sim time",
            )
        stopped = watchdog_stops(reach, ARM_PARTS) - stops
        outcome.figures["watchdog_stops"] = stopped
        outcome.check(stopped == 0, f"the watchdog stopped the arm {stopped} times")
        reach.within_limits(outcome)
        return outcome
    # The robot ran on while the router was down; once its watchdog had stopped the arm (0.1 s
    # after the last command) it stood: it moved at most the watchdog's worth.
    moved = np.max(np.abs(np.subtract(first[1].position, before[1].position)))
    outcome.figures["moved_while_cut_deg"] = np.degrees(moved)
    limit = reach.limits["right_arm"]["velocity_limit"][0] * WATCHDOG_SETTLE
    if not touched(reach.watch, wall - 2.0, before[1].t, first[1].t):
        outcome.check(moved <= limit, f"moved {np.degrees(moved):.2f}° while cut off")
    time.sleep(0.5)
    watchdog_stopped(reach, outcome, ARM_PARTS, "arm_ai", wall, stops)
    reach.within_limits(outcome)
    return outcome


def kill_supervisor_episode(reach: Reach) -> Outcome:
    """SIGKILL the supervisor: every process it started dies with it (no orphan), and the
    record it was writing is readable."""
    outcome = Outcome("SIGKILL supervisor")
    tree = process_tree(reach.d.proc.pid)
    reach.d.close_bus()
    wall = time.monotonic()
    reach.d.proc.kill()
    reach.d.proc.wait()
    left = reach.d.wait_gone(tree - {reach.d.proc.pid}, timeout=10)
    outcome.recovery_s = time.monotonic() - wall
    outcome.figures["processes"] = len(tree)
    outcome.figures["orphans"] = len(left)
    outcome.check(not left, f"orphans: {sorted(left)}")
    for path in sorted(reach.d.run_dir.glob("record*.mcap")):
        outcome.check(any(True for _ in Recording(path).raw()), f"{path.name} unreadable")
    return outcome


# --- overload ----------------------------------------------------------------------------------


def _percentiles(values: list[float] | np.ndarray, prefix: str) -> dict[str, float]:
    v = np.asarray(values, dtype=float) * 1e3
    if v.size == 0:
        return {f"{prefix}_n": 0}
    return {
        f"{prefix}_p50_ms": float(np.median(v)),
        f"{prefix}_p99_ms": float(np.percentile(v, 99)),
        f"{prefix}_max_ms": float(v.max()),
    }


def traffic_figures(reach: Reach, wall_from: float, wall_to: float) -> dict[str, float]:
    """How the robot's traffic flowed between two wall times: states (seq gaps, wall
    inter-arrival at the test), the arm's commands as the robot obeyed them and both
    controllers' beliefs (rates per second and intervals, in sim time)."""
    arrived = reach.watch.since(keys.state(ROBOT, "right_arm"), wall_from)
    states = [(w, s) for w, s in arrived if w < wall_to]
    out: dict[str, float] = {"states": len(states)}
    if len(states) < 2:
        return out
    seqs = [s.seq for _, s in states]
    out["state_seq_gaps"] = (seqs[-1] - seqs[0] + 1) - len(set(seqs))
    out |= _percentiles(np.diff([w for w, _ in states]), "state_arrival")
    t0, t1 = states[0][1].t, states[-1][1].t
    series = {"command": [t for t, s in reach.obeyed("right_arm") if s == "arm_ai"]}
    for name in ("arm_ai", "head"):
        series[f"{name}_cycle"] = [b.t for _, b in reach.watch.since(keys.belief(name), wall_from)]
    for name, times in series.items():
        inside = [t for t in times if t0 <= t <= t1]
        out[f"{name}_hz"] = len(inside) / (t1 - t0)
        out |= _percentiles(np.diff(inside), name)
    return out


def overload_episode(reach: Reach, mb_per_s: float, seconds: float) -> Outcome:
    """Flood the bus with 1 MiB messages (half bulk-QoS, half blocking) while the robot
    reaches, with the test's own session subscribed to the flood (so that its link carries the
    flood and the robot's states, as the recorder's does). Figures before and during."""
    import json
    import subprocess
    import sys

    outcome = Outcome(f"flood {mb_per_s:g} MB/s × {seconds:g} s")
    received = [0]

    def count(_sample: Any) -> None:
        received[0] += 1

    sub = reach.bus.subscribe_raw("flood/**", count)
    dropped = reach.world_info()["dropped_messages"]
    quiet = time.monotonic()
    time.sleep(seconds)
    start = time.monotonic()
    flooder = subprocess.run(
        [sys.executable, "-m", "support.flooder", "--connect", reach.d.endpoint,
         "--mb-per-s", str(mb_per_s), "--seconds", str(seconds)],
        capture_output=True, text=True, timeout=seconds + 60, cwd=Path(__file__).parent.parent,
    )  # fmt: skip
    end = time.monotonic()
    sub.undeclare()
    if flooder.returncode != 0:
        raise AssertionError(f"flooder failed: {flooder.stderr[-2000:]}")
    sent = json.loads(flooder.stdout.splitlines()[-1])
    base = traffic_figures(reach, quiet, start)
    loaded = traffic_figures(reach, start + 0.5, end)
    outcome.figures |= {f"quiet_{k}": v for k, v in base.items()}
    outcome.figures |= {f"flood_{k}": v for k, v in loaded.items()}
    outcome.figures["flood_sent_mb_s"] = sent["mb_per_s"]
    outcome.figures["robot_outbox_dropped"] = reach.world_info()["dropped_messages"] - dropped
    outcome.figures["load_average"] = os.getloadavg()[0]
    outcome.figures["flood_received_share"] = received[0] / max(sent["sent"], 1)
    outcome.check(loaded.get("state_seq_gaps", 1) == 0, "states lost during the flood")
    outcome.check(received[0] > 0, "the flood never reached the test's session")
    return outcome
