"""One part's motor board, as the iCub's: a position reference that the joint servos track.

Per joint, in sim time t (s) with control step dt (s), the reference r moves at a rate ṙ:

- **velocity mode**: ṙ = clip(v_cmd, ±v_max), the commanded velocity clamped to the velocity
  limit; a **watchdog** sets v_cmd = 0 when a joint has had no velocity command for
  ``watchdog`` seconds (100 ms, as the iCub boards), so a dead controller stops the arm;
- **position mode**: ṙ = clip((r_target − r)/dt, ±s), moving to the target at the reference
  speed s (clamped to ``ref_speed_limit``) and landing on it exactly;
- then r ← clip(r + ṙ·dt, lower, upper) (joint limits) and the servo feed-forward velocity is
  the rate actually taken, (r_new − r_old)/dt.

**Active source**: with none set, every command is obeyed; once set (part rpc), only commands
whose ``source`` equals it are. Obeyed and ignored commands are counted per source, and a
bounded log keeps (sim t, source) of the obeyed ones so that a test can tell, cycle by cycle,
whom the robot obeyed.

**All boards in one step**: :class:`Boards` keeps every part's per-joint state in one motor
vector (each board's arrays are views of its slice) and advances them all at once, 1000 times
per simulated second. Stepping a board that is at rest changes nothing (its rate is already
exactly 0), so stepping all of them whenever one moves gives, bit for bit, what stepping only
the moving ones gives. **Planned ahead**: between two commands the steps are computed at once,
for up to ``horizon`` steps (:func:`plan_steps`, bit for bit :func:`advance`'s), so that a
physics step copies a row instead of running the rules: one set of numpy operations per
command, not per step.

**Handover** (a controller swap): ``set_active_source(new, handover=True)`` keeps the current
source in charge until ``new``'s first command arrives; that command is obeyed and makes
``new`` the active source. So the handover adds no gap beyond the old controller's own
command interval, and the part never obeys two sources in one period, whatever the delays of
the rpc and of the processes.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from protocols.messages import JointCommand

WATCHDOG_S = 0.1
OBEYED_LOG_SIZE = 2000


@dataclass(frozen=True)
class PartLimits:
    """Joint and speed limits of one part (rad, rad/s)."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: float  # |velocity command| limit
    ref_speed: float  # position-mode reference speed limit
    default_ref_speed: float  # position-mode speed when a command gives none


class JointArrays:
    """The per-joint state of some boards' joints (SI units): the reference r and its rate ṙ,
    each joint's mode, velocity command and its time, position target and speed, and the
    joint limits. :meth:`view` gives a slice that shares the memory."""

    def __init__(self, n: int) -> None:
        self.reference = np.zeros(n)
        self.rate = np.zeros(n)
        self.velocity_mode = np.zeros(n, dtype=bool)
        self.velocity_command = np.zeros(n)
        self.last_velocity_t = np.full(n, -np.inf)
        self.target = np.zeros(n)
        self.speed = np.zeros(n)
        self.lower = np.zeros(n)
        self.upper = np.zeros(n)
        self.watchdog = np.full(n, WATCHDOG_S)

    def view(self, part: slice) -> JointArrays:
        """The joints of ``part``, sharing this object's memory."""
        out = JointArrays.__new__(JointArrays)
        for name, array in vars(self).items():
            setattr(out, name, array[part])
        return out


def advance(joints: JointArrays, t: float, dt: float) -> tuple[np.ndarray | None, bool]:
    """Move every joint's reference to sim time ``t`` by ``dt`` (in place, the module
    docstring's rules); returns the joints whose watchdog expired (None: none) and whether
    anything still moves or is commanded to."""
    j = joints
    commanded = j.velocity_mode & (j.velocity_command != 0.0)
    expired = commanded & (t - j.last_velocity_t > j.watchdog)
    any_expired = bool(expired.any())
    if any_expired:
        j.velocity_command[expired] = 0.0
        commanded &= ~expired
    new = _moved(j, j.reference, _rate(j, j.reference, j.velocity_command, dt), dt)
    j.rate[:] = (new - j.reference) / dt
    j.reference[:] = new
    return (expired if any_expired else None), bool(j.rate.any() or commanded.any())


def _rate(
    j: JointArrays, reference: np.ndarray, velocity_command: np.ndarray, dt: float
) -> np.ndarray:
    """ṙ as each joint's mode has it (the module docstring's rules), from ``reference`` with
    the velocity commands ``velocity_command`` (the watchdog applied). Either may hold one
    row per step (K × n)."""
    # np.minimum/np.maximum rather than np.clip: a third of the cost on small vectors.
    to_target = np.minimum(np.maximum((j.target - reference) / dt, -j.speed), j.speed)
    return np.where(j.velocity_mode, velocity_command, to_target)


def _moved(j: JointArrays, reference: np.ndarray, rate: np.ndarray, dt: float) -> np.ndarray:
    """The reference after a step at ``rate``, within the joint limits."""
    return np.minimum(np.maximum(reference + rate * dt, j.lower), j.upper)


@dataclass(frozen=True)
class Plan:
    """The next steps of some joints, each exactly what :func:`advance` would make of it."""

    t: list[float]  #: (K) the sim time each step is taken at
    reference: np.ndarray  #: (K, n) r after each step
    rate: np.ndarray  #: (K, n) ṙ of each step
    #: Step → the joints whose watchdog expires at it (their velocity command turns 0).
    expiries: dict[int, np.ndarray]
    moving: list[bool]  #: (K) whether anything moves or is commanded after each step


def plan_steps(joints: JointArrays, t: float, dt: float, steps: int) -> Plan:
    """:func:`advance` from sim time ``t`` for up to ``steps`` steps (at least one), without
    changing ``joints``: the steps up to the first one these rows cannot predict.

    Between two commands a joint's rate is constant: the velocity command until its
    watchdog expires, then 0; in position mode the reference speed towards the target (or 0
    at it) until it lands. So the references are a running sum, r_{k+1} = r_k + ṙ_k·dt,
    clipped to the limits (``np.add.accumulate`` adds in that order). Each row is then put
    through the step's own rule from the row before: the rows up to the first that the rule
    does not give, bit for bit (a landing), are the steps ``advance`` would take."""
    j = joints
    times = np.full(steps, dt)
    times[0] = t
    np.add.accumulate(times, out=times)
    commanded = j.velocity_mode & (j.velocity_command != 0.0)
    late = commanded & (times[:, None] - j.last_velocity_t > j.watchdog)  # monotone in k
    expiring = bool(late.any())
    command = np.where(late, 0.0, j.velocity_command) if expiring else j.velocity_command
    # Candidate rows: the position-mode rates of the first step held throughout.
    candidate = np.empty((steps, len(j.reference)))
    candidate[:] = _rate(j, j.reference, command, dt) * dt
    candidate[0] += j.reference
    np.add.accumulate(candidate, out=candidate)
    candidate = np.minimum(np.maximum(candidate, j.lower), j.upper)
    before = np.vstack((j.reference, candidate[:-1]))
    new = _moved(j, before, _rate(j, before, command, dt), dt)
    agrees = (new.view(np.int64) == candidate.view(np.int64)).all(axis=1)
    # Row k is right when the row before it is: every row up to the first miss, and that one.
    count = steps if agrees.all() else int(np.argmin(agrees)) + 1
    new, before = new[:count], before[:count]
    rates = (new - before) / dt
    expiries: dict[int, np.ndarray] = {}
    if expiring:
        late = late[:count]
        starts = late & ~np.vstack((np.zeros_like(late[0]), late[:-1]))
        expiries = {int(k): starts[k] for k in np.flatnonzero(starts.any(axis=1))}
        commanded = (commanded & ~late).any(axis=1)
    else:
        commanded = commanded.any()
    moving = rates.any(axis=1) | commanded
    return Plan(times[:count].tolist(), new, rates, expiries, moving.tolist())


class PartController:
    """The motor board of one part (joints in board order). ``joints``: where its per-joint
    state lives (a view of :class:`Boards`' motor vector); by default arrays of its own."""

    def __init__(
        self,
        part: str,
        names: Sequence[str],
        limits: PartLimits,
        positions: np.ndarray,
        watchdog: float = WATCHDOG_S,
        joints: JointArrays | None = None,
        on_change: Callable[[], None] | None = None,
    ) -> None:
        self.part = part
        self.names = tuple(names)
        self.index = {n: i for i, n in enumerate(self.names)}
        self.limits = limits
        self.watchdog = watchdog
        self.joints = JointArrays(len(self.names)) if joints is None else joints
        self.joints.lower[:], self.joints.upper[:] = limits.lower, limits.upper
        self.joints.watchdog[:] = watchdog
        self.joints.speed[:] = limits.default_ref_speed
        self.active_source: str | None = None
        self.pending_source: str | None = None
        self.obeyed: Counter[str] = Counter()
        self.ignored: Counter[str] = Counter()
        self.obeyed_log: deque[tuple[float, str]] = deque(maxlen=OBEYED_LOG_SIZE)
        self.clamped = 0
        self.watchdog_stops = 0
        #: False when the last step moved nothing and no velocity is commanded: the next step
        #: would repeat it, so :meth:`step` returns at once (physics runs 1000 steps/s). For a
        #: board stepped alone: :class:`Boards` keeps the flag of all its boards.
        self.active = True
        #: Called whenever a command or a move changes the joints' state (:class:`Boards`
        #: plans their steps ahead).
        self._on_change = on_change
        self.hold(positions)

    @property
    def reference(self) -> np.ndarray:
        """The position reference r (rad) the servos track."""
        return self.joints.reference

    @property
    def rate(self) -> np.ndarray:
        """ṙ (rad/s), the servos' feed-forward velocity."""
        return self.joints.rate

    # --- commands --------------------------------------------------------------------------

    def hold(self, positions: np.ndarray) -> None:
        """Stop and hold ``positions`` (clamped to the limits) in position mode."""
        self.joints.reference[:] = np.clip(
            np.asarray(positions, dtype=float), self.limits.lower, self.limits.upper
        )
        self.move_to(self.joints.reference, self.limits.default_ref_speed)

    def move_to(self, positions: np.ndarray, speed: float) -> None:
        """Move every joint to ``positions`` at ``speed`` (position mode, source-independent)."""
        j = self.joints
        j.velocity_mode[:] = False
        j.velocity_command[:] = 0.0
        j.target[:] = np.clip(
            np.asarray(positions, dtype=float), self.limits.lower, self.limits.upper
        )
        j.speed[:] = min(speed, self.limits.ref_speed)
        self._changed()

    def set_active_source(self, source: str | None, handover: bool = False) -> None:
        """Obey only ``source`` (None or "": anyone); with ``handover``, from its first
        command on (see the module docstring)."""
        if handover and source and self.active_source is not None:
            self.pending_source = source
        else:
            self.active_source, self.pending_source = source or None, None

    def command(self, t: float, cmd: JointCommand) -> bool:
        """Apply a command received at sim time ``t``; returns whether it was obeyed.

        The command must already be valid for this part (``JointCommand.check_part``).
        """
        if self.pending_source is not None and cmd.source == self.pending_source:
            self.active_source, self.pending_source = self.pending_source, None
        if self.active_source is not None and cmd.source != self.active_source:
            self.ignored[cmd.source] += 1
            return False
        self.obeyed[cmd.source] += 1
        self.obeyed_log.append((t, cmd.source))
        idx = np.array([self.index[n] for n in cmd.names])
        values = np.asarray(cmd.values, dtype=float)
        j = self.joints
        if cmd.mode == "velocity":
            limit = self.limits.velocity
            clamped = np.clip(values, -limit, limit)
            j.velocity_mode[idx] = True
            j.velocity_command[idx] = clamped
            j.last_velocity_t[idx] = t
        else:
            lower, upper = self.limits.lower[idx], self.limits.upper[idx]
            clamped = np.clip(values, lower, upper)
            speeds = self.limits.default_ref_speed if cmd.ref_speed is None else cmd.ref_speed
            speeds = np.minimum(np.asarray(speeds, dtype=float), self.limits.ref_speed)
            j.velocity_mode[idx] = False
            j.velocity_command[idx] = 0.0
            j.target[idx] = clamped
            j.speed[idx] = speeds
        if (clamped != values).any():  # the method: np.any costs 3 µs more
            self.clamped += 1
        self._changed()
        return True

    def _changed(self) -> None:
        self.active = True
        if self._on_change is not None:
            self._on_change()

    # --- control step ----------------------------------------------------------------------

    def step(self, t: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Advance the reference to sim time ``t`` by ``dt``; returns (r, ṙ) in rad, rad/s."""
        if self.active:
            expired, self.active = advance(self.joints, t, dt)
            if expired is not None:
                self.watchdog_stops += 1
        return self.joints.reference, self.joints.rate

    # --- introspection ---------------------------------------------------------------------

    def info(self, log_entries: int = OBEYED_LOG_SIZE) -> dict[str, Any]:
        """The board's configuration and counters (msgpack-ready; SI units)."""
        log = list(self.obeyed_log)[-log_entries:] if log_entries > 0 else []
        return {
            "part": self.part,
            "names": list(self.names),
            "lower": self.limits.lower.tolist(),
            "upper": self.limits.upper.tolist(),
            "velocity_limit": [self.limits.velocity] * len(self.names),
            "ref_speed_limit": [self.limits.ref_speed] * len(self.names),
            "modes": ["velocity" if v else "position" for v in self.joints.velocity_mode],
            "reference": self.joints.reference.tolist(),
            "active_source": self.active_source,
            "pending_source": self.pending_source,
            "watchdog": self.watchdog,
            "watchdog_stops": self.watchdog_stops,
            "clamped": self.clamped,
            "obeyed": dict(self.obeyed),
            "ignored": dict(self.ignored),
            "obeyed_log": [[t, s] for t, s in log],
        }


class Boards:
    """Every part's board over one motor vector (``parts``: part → its slice of it and its
    joint names), advanced in one step (see the module docstring) taken from a :class:`Plan`
    of the next ``horizon`` steps, made anew when a command changes the joints or it runs
    out."""

    def __init__(
        self,
        parts: Mapping[str, tuple[slice, Sequence[str]]],
        limits: Mapping[str, PartLimits],
        positions: np.ndarray,
        horizon: int = 20,
    ) -> None:
        self.joints = JointArrays(len(positions))
        self.horizon = horizon
        self._plan: Plan | None = None
        self._next = 0  # the plan's step to take next
        #: Whether a step could change a reference (some board moves or was commanded).
        self.active = True
        self.parts = {
            part: PartController(
                part,
                names,
                limits[part],
                positions[s],
                joints=self.joints.view(s),
                on_change=self._changed,
            )
            for part, (s, names) in parts.items()
        }
        self._slices = {part: s for part, (s, _) in parts.items()}

    def _changed(self) -> None:
        self._plan = None
        self.active = True

    def step(self, t: float, dt: float) -> tuple[Plan, int]:
        """Advance every board's reference to sim time ``t`` by ``dt`` (in
        :attr:`joints`' reference and rate); returns the plan and the index of the step
        taken (what the servos need of it can be computed once per plan)."""
        plan, k = self._plan, self._next
        if plan is None or k == len(plan.t) or plan.t[k] != t:
            plan = self._plan = plan_steps(self.joints, t, dt, self.horizon)
            k = 0
        j = self.joints
        j.reference[:] = plan.reference[k]
        j.rate[:] = plan.rate[k]
        expired = plan.expiries.get(k)
        if expired is not None:
            j.velocity_command[expired] = 0.0
            for part, s in self._slices.items():
                if expired[s].any():
                    self.parts[part].watchdog_stops += 1
        self._next = k + 1
        self.active = plan.moving[k]
        return plan, k
