"""The active inference arm controller: perception and action by descent on the free energy.

Each period it takes the encoders s_p of the belief's joints, the hand as vision sees it s_v
(stereo xyz in 3-D, the left-eye pixel in 2-D) and the causal variable ρ (the object as vision
sees it, or a target), evaluates the arm model at the belief, and takes one Euler step of
μ, μ′ and a (:mod:`components.active_inference.free_energy`). The action a (rad/s) is the
velocity command of the belief's joints.

- The visual term drops out while the hand is unseen or its observation is older than
  ``max_observation_age``; the arm then runs on encoders and the forward model.
- A hand observation is from its image's time, up to a few frames ago: it is carried to
  the tick by the forward model's motion under the actions commanded since then (an
  efference copy), s_v ← s_v + g_v(μ) − g_v(μ − Δ), Δ = ∫ a dt from the image's time, the
  joints outside the belief at their encoders now and then. The visual error is then the
  image's against the belief rewound by that motion, and does not lag the arm. Neither the
  encoders (differencing two noisy readings adds their noise twice: at σ = 10° it swamped
  the hand) nor the belief's own past (which moves ahead of the arm, and delayed feedback on
  it oscillates) would do.
- The model learns its visual offset b̂ from the real body (``learn_visual_offset``,
  :mod:`components.active_inference.visual_offset`): each tick b̂ steps on the visual
  prediction error, so that the reach rests with the seen hand, not the predicted one, on
  ρ. It is zero after a reset and kept while the hand is unseen.
- ρ keeps its last value while the object is unseen; a Target message, once received, takes
  over from vision (``attractor="auto"``), or only one source is used. A ``start_target``
  is the target until the first Target message arrives.
- With ``learn_precisions`` Σ_p (per joint) and Σ_v are learned and channels flagged faulty
  (:mod:`components.active_inference.precisions`): the hand is *expected* seen when its
  predicted marker projects into the image (by ``EXPECTED_MARGIN_PX``) of every eye the
  visual term reads; an eye *misses* the hand when it does not see it there while the other
  eye does (only an eye that saw the hand since the reset is expected to).
- Palm contact stops the action (a = 0) while it lasts, when the attractor is the object
  (as touch did in the paper: the hand got what it reached for). Reaching for a target
  point, touching the object is a collision on the way and does not stop the arm.
"""

from __future__ import annotations

import bisect
import dataclasses
from collections.abc import Mapping
from typing import Literal

import numpy as np

from components.active_inference.arm_model import ArmModel
from components.active_inference.descent import Descent, RuntimeParameters
from components.active_inference.free_energy import Sensation, State
from components.active_inference.params import ArmParams, model_joint_limits, model_options
from components.active_inference.precisions import EYES, SensorPrecisions
from components.active_inference.visual_offset import learned_offset
from components.control.controller import (
    AttractorSource,
    Command,
    Inputs,
    Output,
    belief_message,
    follows_target,
    fresh,
)
from components.history import nearest_index
from kinematics import ICubModel, nominal_model
from protocols.messages import Observation

#: A predicted hand pixel this far inside the image border (px) is expected to be seen: the
#: marker's radius and the model's bias (1–2 cm on the real-robot discrepancy) keep a hand
#: predicted nearer the border possibly out of view.
EXPECTED_MARGIN_PX = 30.0


class CommandedMotion:
    """The efference copy: the displacement D(t) = ∫ a dt (rad) commanded to the belief's
    joints, at each tick of the last ``horizon`` s of sim time.

    :meth:`since` is Δ = D(now) − D(tₖ) for the tick tₖ nearest to a time, picked as
    :meth:`components.history.JointHistory.nearest` picks the encoders of a tick, so that both
    are of one tick.
    One vector per tick: a JointHistory would split each by part and into dicts, some ten
    times the cost.
    """

    def __init__(self, size: int, horizon: float = 1.0) -> None:
        self.horizon = horizon
        self.total = np.zeros(size)
        self._times: list[float] = []
        self._totals: list[np.ndarray] = []

    def clear(self) -> None:
        """Nothing commanded yet: D = 0, no ticks."""
        self.total = np.zeros_like(self.total)
        self._times.clear()
        self._totals.clear()

    def add(self, t: float, step: np.ndarray) -> None:
        """The tick at sim time ``t`` moved the joints by ``step`` = a·dt (rad). A tick of a
        time already stored replaces it; one before the newest starts over (the robot
        restarted)."""
        self.total = self.total + step
        if self._times and t <= self._times[-1]:
            if t < self._times[-1]:
                self._times.clear()
                self._totals.clear()
            else:
                self._times.pop()
                self._totals.pop()
        self._times.append(t)
        self._totals.append(self.total)
        cut = bisect.bisect_left(self._times, t - self.horizon)
        if cut:
            del self._times[:cut], self._totals[:cut]

    def since(self, t: float) -> np.ndarray | None:
        """Δ (rad): what was commanded after the tick nearest to sim time ``t``; None before
        the first tick."""
        if not self._times:
            return None
        return self.total - self._totals[nearest_index(self._times, t)]


class ActiveInferenceArm(RuntimeParameters):
    """One arm (and the torso joints in its belief) driven by active inference."""

    def __init__(
        self,
        name: str,
        arm: Literal["right", "left"],
        params: ArmParams,
        attractor: AttractorSource = "auto",
        body: ICubModel | None = None,
        start_target: np.ndarray | None = None,
    ) -> None:
        if start_target is not None and attractor == "object":
            raise ValueError("a start target needs the target as the attractor, not the object")
        body = body or nominal_model()
        self.name = name
        self.params = params
        self.attractor_source = "target" if start_target is not None else attractor
        self.start_target = start_target
        self.joints = params.joint_ids(arm)
        self.period = params.period
        self.parts = ("torso", f"{arm}_arm") + (("head",) if params.space == "2d" else ())
        self.limits = params.step_limits(model_joint_limits(body))
        self.model = ArmModel(
            arm, self.joints, params.space, **model_options(params, self.limits, body)
        )
        self.descent = Descent.from_params(params, self.limits)
        self.rho: np.ndarray | None = None
        #: b̂, the learned offset of g_v from the real body (m or px; :mod:`.visual_offset`).
        self.visual_offset = np.zeros(self.model.visual_size)
        self._commanded = CommandedMotion(len(self.joints))
        self._eyes_seen = dict.fromkeys(EYES, False)

    @property
    def state(self) -> State | None:
        return self.descent.state

    def reset(self, t: float, encoders: Mapping[str, float]) -> None:
        """Belief at rest at the encoders (clipped into the belief limits), no attractor."""
        self.descent.reset(t, self._encoders(encoders))
        self.rho = None
        self.visual_offset = np.zeros(self.model.visual_size)
        self._commanded.clear()
        if self.params.learn_precisions:
            self.descent.learned = SensorPrecisions(
                self.params, self.joints, self.params.use_vision
            )
        self._eyes_seen = dict.fromkeys(EYES, False)

    def update(self, inputs: Inputs) -> Output:
        if self.descent.state is None:
            self.reset(inputs.t, inputs.encoders)
        dt = self.descent.tick(inputs.t)
        state = self.descent.state
        self._commanded.add(inputs.t, state.action * dt)
        s_p = self._encoders(inputs.encoders)
        self.rho = self._attractor(inputs)
        prediction = self.model.predict(
            state.mu,
            inputs.encoders,
            self.rho,
            self.params.exact_attractor_gradient,
            self.visual_offset,
        )
        nominal = prediction.g_v - self.visual_offset
        s_v = self.seen_hand(inputs, nominal) if self.params.use_vision else None
        s_p_dot = self._encoders(inputs.velocities) if self.params.use_velocity else None
        sensation = Sensation(s_p if self.params.use_encoders else None, s_v, s_p_dot)
        step = self.descent.step(sensation, prediction, dt)
        if self.params.learn_visual_offset and self.params.use_encoders:
            # b̂ is what vision sees beyond the encoders' prediction: without the encoders
            # nothing tells it from μ, and μ alone already puts the seen hand on ρ.
            self.visual_offset = learned_offset(
                self.visual_offset,
                step.errors.visual,
                dt,
                self.params.visual_offset_time,
                self.params.visual_offset_limit(),
            )
        if inputs.touch and not follows_target(self.attractor_source, inputs.target):
            new = step.state
            self.descent.state = State(new.mu, new.mu_dot, np.zeros_like(new.action))
            step = dataclasses.replace(step, state=self.descent.state)
        learned = self.descent.learned
        if learned is not None:
            expected, missing = self._hand_expectations(inputs, state.mu)
            learned.update(step.errors, expected, missing, dt)
        belief = belief_message(
            inputs.t,
            self.name,
            self.params.space,
            self.joints,
            step.free_energy,
            **step.belief_vectors(s_p),
            hand_predicted=prediction.g_v,
            hand_seen=s_v,
            attractor=self.rho,
            **({} if learned is None else learned.belief_fields()),
        )
        return Output(Command("velocity", self.joints, step.state.action.copy()), belief)

    def _encoders(self, encoders: Mapping[str, float]) -> np.ndarray:
        return np.array([encoders.get(j, 0.0) for j in self.joints])

    def _hand_expectations(self, inputs: Inputs, mu: np.ndarray) -> tuple[bool, list[bool]]:
        """(whether the visual term expects the hand seen, per eye of :data:`EYES` whether it
        misses the hand it should see while the other eye sees it), at the belief ``mu``."""
        q = self.model.configuration(mu, inputs.encoders)
        body, camera = self.model.body, self.model.camera
        marker = body.marker_position(self.model.arm, q)
        in_view = {}
        for eye in EYES:
            ahead = body.to_camera(eye, q, marker)[2] > 0
            pixel = body.pixel(eye, camera, q, marker) if ahead else None
            in_view[eye] = pixel is not None and bool(
                EXPECTED_MARGIN_PX <= pixel[0] <= camera.width - EXPECTED_MARGIN_PX
                and EXPECTED_MARGIN_PX <= pixel[1] <= camera.height - EXPECTED_MARGIN_PX
            )
        hand = fresh(inputs.hand, inputs.t, self.params.max_observation_age)
        seen = {eye: hand is not None and getattr(hand, eye).visible for eye in EYES}
        for eye in EYES:
            self._eyes_seen[eye] |= seen[eye]
        expected = {eye: in_view[eye] and self._eyes_seen[eye] for eye in EYES}
        needed = EYES if self.params.space == "3d" else ("left",)
        missing = [
            expected[eye] and not seen[eye] and seen[other]
            for eye, other in zip(EYES, reversed(EYES), strict=True)
        ]
        return all(expected[eye] for eye in needed), missing

    def _feature(self, observation: Observation, whole: bool) -> np.ndarray | None:
        """The observation in the model's visual space, or None if not seen there (or, with
        ``whole``, not seen whole: a clipped blob's centroid is biased)."""
        if self.params.space == "3d":
            return None if observation.xyz is None else np.array(observation.xyz)
        left = observation.left
        if not left.visible or (whole and left.clipped):
            return None
        return np.array([left.u, left.v])

    def seen_hand(self, inputs: Inputs, predicted: np.ndarray) -> np.ndarray | None:
        """s_v: the fresh hand observation carried to the tick's time, or None; ``predicted``
        is the nominal hand g(μ) at the tick's encoders (the tick's prediction has it, plus
        the learned offset)."""
        hand = fresh(inputs.hand, inputs.t, self.params.max_observation_age)
        s_v = None if hand is None else self._feature(hand, whole=True)
        if s_v is None or inputs.history is None:
            return s_v
        then = inputs.history.nearest(hand.t)
        moved = self._commanded.since(hand.t)
        if then is None or moved is None or self.state is None:
            return s_v
        return s_v + predicted - self.model.g_v(self.state.mu - moved, then)

    def _attractor(self, inputs: Inputs) -> np.ndarray | None:
        if follows_target(self.attractor_source, inputs.target):
            if inputs.target is None:
                return self.start_target
            return np.array(inputs.target.position)
        seen = None if inputs.object is None else self._feature(inputs.object, whole=False)
        return self.rho if seen is None else seen
