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
per simulated second: one set of numpy operations instead of one per part. Stepping a board
that is at rest changes nothing (its rate is already exactly 0), so stepping all of them
whenever one moves gives, bit for bit, what stepping only the moving ones gives.

**Handover** (a controller swap): ``set_active_source(new, handover=True)`` keeps the current
source in charge until ``new``'s first command arrives; that command is obeyed and makes
``new`` the active source. So the handover adds no gap beyond the old controller's own
command interval, and the part never obeys two sources in one period, whatever the delays of
the rpc and of the processes.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Mapping, Sequence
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
    # np.minimum/np.maximum rather than np.clip: a third of the cost on small vectors.
    commanded = j.velocity_mode & (j.velocity_command != 0.0)
    expired = commanded & (t - j.last_velocity_t > j.watchdog)
    any_expired = bool(expired.any())
    if any_expired:
        j.velocity_command[expired] = 0.0
        commanded &= ~expired
    to_target = np.minimum(np.maximum((j.target - j.reference) / dt, -j.speed), j.speed)
    rate = np.where(j.velocity_mode, j.velocity_command, to_target)
    new = np.minimum(np.maximum(j.reference + rate * dt, j.lower), j.upper)
    j.rate[:] = (new - j.reference) / dt
    j.reference[:] = new
    return (expired if any_expired else None), bool(j.rate.any() or commanded.any())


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
        #: would repeat it, so :meth:`step` returns at once (physics runs 1000 steps/s).
        self.active = True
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
        self.active = True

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
        if np.any(clamped != values):
            self.clamped += 1
        self.active = True
        return True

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
    joint names), advanced in one step (see the module docstring)."""

    def __init__(
        self,
        parts: Mapping[str, tuple[slice, Sequence[str]]],
        limits: Mapping[str, PartLimits],
        positions: np.ndarray,
    ) -> None:
        self.joints = JointArrays(len(positions))
        self.parts = {
            part: PartController(
                part, names, limits[part], positions[s], joints=self.joints.view(s)
            )
            for part, (s, names) in parts.items()
        }
        self._slices = {part: s for part, (s, _) in parts.items()}

    @property
    def active(self) -> bool:
        """Whether a step could change a reference (some board moves or was commanded)."""
        return any(board.active for board in self.parts.values())

    def step(self, t: float, dt: float) -> None:
        """Advance every board's reference to sim time ``t`` by ``dt`` (in
        :attr:`joints`' reference and rate)."""
        expired, moving = advance(self.joints, t, dt)
        if expired is not None:
            for part, s in self._slices.items():
                if expired[s].any():
                    self.parts[part].watchdog_stops += 1
        for board in self.parts.values():
            board.active = moving
