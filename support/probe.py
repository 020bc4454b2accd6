"""Measuring a running vision service against a running simulator, over the bus.

A :class:`TruthProbe` listens to the simulator's joint states and world truth and to the
vision observations; each observation is compared with the truth at its image time,
interpolated between the WorldTruth messages around it (100 Hz; images come at 30 Hz), and its
pixels with that truth projected through the eyes at the encoders of the image time (a
history of the head and torso states, as the service keeps: the head may be moving).
Poses are commanded as any controller would, with JointCommand in position mode. Used by
the live test and by ``benchmarks/vision_bench.py``.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Mapping

import numpy as np

from components.history import JointHistory
from components.vision.service import EYE_PARTS, OBSERVATION_KEYS
from kinematics import ICubModel, PinholeCamera
from protocols import keys
from protocols.bus import Bus
from protocols.joints import PARTS
from protocols.messages import JointCommand, JointState, Observation, WorldTruth

#: The parts a sweep moves, and the truth field of each target.
MOVED_PARTS = ("torso", "right_arm", "head")
TRUTH_FIELD = {"hand": "hand_right", "hand_left": "hand_left", "object": "object"}
#: Moved too when a pose names its joints (the left arm stays put in one-hand sweeps).
OPTIONAL_PARTS = ("left_arm",)


def moved_parts(q: Mapping[str, float]) -> tuple[str, ...]:
    """The parts a pose moves: :data:`MOVED_PARTS` and any optional part it names."""
    named = {joint.split("/")[0] for joint in q}
    return MOVED_PARTS + tuple(part for part in OPTIONAL_PARTS if part in named)


class TruthProbe:
    """The latest states, the recent truths, and every observation of each target."""

    def __init__(self, bus: Bus, robot: str = keys.DEFAULT_ROBOT) -> None:
        self._lock = threading.Lock()
        self.states: dict[str, JointState] = {}
        #: the eyes' parts over the last 5 s of sim time (a sweep's window)
        self.history = JointHistory(EYE_PARTS, horizon=5.0)
        self.truths: deque[WorldTruth] = deque(maxlen=400)
        self.observations: dict[str, list[Observation]] = {name: [] for name in TRUTH_FIELD}
        for part in MOVED_PARTS + OPTIONAL_PARTS:
            bus.subscribe(keys.state(robot, part), JointState, self._on_state(part))
        bus.subscribe(keys.world_truth(robot), WorldTruth, self._on_truth)
        for name, key in OBSERVATION_KEYS.items():
            bus.subscribe(key, Observation, self._on_observation(name))

    def _on_state(self, part: str) -> Callable[[str, JointState], None]:
        def on(_key: str, state: JointState) -> None:
            with self._lock:
                self.states[part] = state
                if part in EYE_PARTS:
                    self.history.add(part, state)

        return on

    def _on_truth(self, _key: str, truth: WorldTruth) -> None:
        with self._lock:
            self.truths.append(truth)

    def _on_observation(self, name: str) -> Callable[[str, Observation], None]:
        def on(_key: str, obs: Observation) -> None:
            with self._lock:
                self.observations[name].append(obs)

        return on

    def ready(self) -> bool:
        """Whether every part's state and some world truth have arrived."""
        with self._lock:
            return len(self.states) == len(MOVED_PARTS + OPTIONAL_PARTS) and bool(self.truths)

    def q(self) -> dict[str, float]:
        """The latest encoder values of the moved parts (joint id → rad)."""
        with self._lock:
            return {
                f"{part}/{n}": x
                for part, state in self.states.items()
                for n, x in zip(state.names, state.position, strict=True)
            }

    def now(self) -> float:
        """The latest sim time seen (s)."""
        with self._lock:
            return self.truths[-1].t if self.truths else 0.0

    def since(self, name: str, t0: float) -> list[Observation]:
        """Observations of ``name`` with image time after ``t0`` and that the truth received
        so far covers (an observation can overtake the truth message of its instant)."""
        with self._lock:
            t1 = self.truths[-1].t if self.truths else -np.inf
            return [o for o in self.observations[name] if t0 < o.t <= t1]

    def truth_of(self, name: str, t: float, max_gap: float = 0.25) -> np.ndarray:
        """The true centre of ``name`` (m) at sim time ``t``: interpolated between the truth
        messages around ``t``, at most ``max_gap`` s apart (they come at 100 Hz, but a loaded
        machine drops some; the sweeps measure targets that stand still)."""
        with self._lock:
            truths = sorted(self.truths, key=lambda tr: tr.t)
        before = [tr for tr in truths if tr.t <= t]
        after = [tr for tr in truths if tr.t >= t]
        if not before or not after or after[0].t - before[-1].t > max_gap:
            raise LookupError(f"no world truth around t={t:.3f} within {max_gap} s")
        a, b = before[-1], after[0]
        pa, pb = (np.array(getattr(tr, TRUTH_FIELD[name])) for tr in (a, b))
        w = 0.0 if b.t == a.t else (t - a.t) / (b.t - a.t)
        return (1.0 - w) * pa + w * pb

    def xyz_errors(self, name: str, observations: list[Observation]) -> np.ndarray:
        """3-D errors (m) of observations that have ``xyz``."""
        return np.array(
            [
                np.linalg.norm(np.array(o.xyz) - self.truth_of(name, o.t))
                for o in observations
                if o.xyz is not None
            ]
        )

    def q_at(self, t: float) -> dict[str, float]:
        """The head and torso encoders (joint id → rad) at sim time ``t``."""
        with self._lock:
            q = self.history.at(t)
        if q is None:
            raise LookupError(f"no head/torso state around t={t:.3f}")
        return q

    def pixel_errors(
        self, name: str, observations: list[Observation], model: ICubModel, camera: PinholeCamera
    ) -> np.ndarray:
        """Pixel errors (px, both eyes) against the truth projected at the encoders of each
        observation's image time, of the detections seen whole (a ``clipped`` one, cut by the
        border or partly hidden, is flagged as biased)."""
        out = []
        for obs in observations:
            truth = self.truth_of(name, obs.t)
            q = self.q_at(obs.t)
            for eye, det in (("left", obs.left), ("right", obs.right)):
                if det.visible and not det.clipped:
                    u, v = model.pixel(eye, camera, q, truth)
                    out.append(float(np.hypot(det.u - u, det.v - v)))
        return np.array(out)

    def settled(self, q: Mapping[str, float], tolerance: float = np.radians(0.05)) -> bool:
        """Whether every joint of the parts ``q`` moves is within ``tolerance`` of ``q``."""
        now = self.q()
        joints = [f"{p}/{n}" for p in moved_parts(q) for n in PARTS[p]]
        return all(j in now and abs(now[j] - q.get(j, 0.0)) < tolerance for j in joints)

    def wait(self, condition: Callable[[], bool], timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return
            time.sleep(0.02)
        raise TimeoutError(f"{what} within {timeout} s")

    def wait_sim_time(self, duration: float) -> None:
        """Wait until ``duration`` seconds of sim time have passed."""
        end = self.now() + duration
        self.wait(lambda: self.now() >= end, 10.0 * duration + 10.0, f"{duration} s of sim time")


def command_pose(
    bus: Bus,
    q: Mapping[str, float],
    source: str,
    seq: int = 0,
    speed: float = np.radians(60.0),
    robot: str = keys.DEFAULT_ROBOT,
) -> None:
    """Send the parts ``q`` moves to ``q`` (missing joints 0) in position mode at ``speed``
    rad/s."""
    for part in moved_parts(q):
        names = list(PARTS[part])
        values = [q.get(f"{part}/{n}", 0.0) for n in names]
        command = JointCommand(
            0.0, seq, source, "position", names, values, ref_speed=[speed] * len(names)
        )
        bus.publish(keys.command(robot, part, source), command)
