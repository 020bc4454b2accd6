"""The active inference head controller: keep the object at the centre of the left image.

Belief μ_e over neck_pitch, neck_yaw, eyes_tilt with the encoders as the only sensor
(:mod:`components.active_inference.head_model`). The causal variable is the object's
root-frame position: the stereo point when both eyes see it, else the left-eye pixel
back-projected at ``object_depth`` with the encoders of the image's time. While no fresh
observation of the object exists (older than ``max_observation_age``) there is no pull and
the head comes to rest. Each period is one Euler step on the head's free energy; the action
(rad/s) is the velocity command of the belief's joints, the other head joints are held.

The Belief message's ``hand_predicted`` is the object's predicted pixel y(μ_e),
``hand_seen`` its observed left-eye pixel, ``attractor`` the image centre (px).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from components.active_inference.descent import Descent, RuntimeParameters
from components.active_inference.free_energy import Sensation, State
from components.active_inference.head_model import HeadModel
from components.active_inference.params import HeadParams, model_joint_limits, model_options
from components.active_inference.precisions import SensorPrecisions
from components.control.controller import Command, Inputs, Output, belief_message, fresh
from kinematics import ICubModel, nominal_model


class ActiveInferenceHead(RuntimeParameters):
    parts = ("torso", "head")

    def __init__(self, name: str, params: HeadParams, body: ICubModel | None = None) -> None:
        body = body or nominal_model()
        self.name = name
        self.params = params
        self.period = params.period
        self.joints = params.joint_ids()
        self.limits = params.step_limits(model_joint_limits(body))
        self.model = HeadModel(self.joints, **model_options(params, self.limits, body))
        self.descent = Descent.from_params(params, self.limits)

    @property
    def state(self) -> State | None:
        return self.descent.state

    def reset(self, t: float, encoders: Mapping[str, float]) -> None:
        """Belief at rest at the encoders (clipped into the belief limits); learned variances
        (``learn_precisions``: Σ_p per joint, the encoders its only sensor) start over."""
        self.descent.reset(t, self._encoders(encoders))
        if self.params.learn_precisions:
            self.descent.learned = SensorPrecisions(self.params, self.joints, visual=False)

    def update(self, inputs: Inputs) -> Output:
        if self.descent.state is None:
            self.reset(inputs.t, inputs.encoders)
        dt = self.descent.tick(inputs.t)
        state = self.descent.state
        s_p = self._encoders(inputs.encoders)
        point, seen_pixel = self.object_point(inputs)
        prediction = self.model.predict(
            state.mu,
            inputs.encoders,
            point,
            self.params.exact_attractor_gradient,
            inputs.velocities,
        )
        s_p_dot = self._encoders(inputs.velocities) if self.params.use_velocity else None
        sensation = Sensation(s_p, None, s_p_dot)
        step = self.descent.step(sensation, prediction, dt)
        learned = self.descent.learned
        if learned is not None:
            learned.update(step.errors, False, [False, False], dt)
        belief = belief_message(
            inputs.t,
            self.name,
            "2d",
            self.joints,
            step.free_energy,
            **step.belief_vectors(s_p),
            hand_predicted=prediction.pixel,
            hand_seen=seen_pixel,
            attractor=self.model.camera.centre,
            **({} if learned is None else learned.belief_fields()),
        )
        return Output(Command("velocity", self.joints, step.state.action.copy()), belief)

    def _encoders(self, encoders: Mapping[str, float]) -> np.ndarray:
        return np.array([encoders.get(j, 0.0) for j in self.joints])

    def object_point(self, inputs: Inputs) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(root-frame object point or None, its observed left-eye pixel or None)."""
        seen = fresh(inputs.object, inputs.t, self.params.max_observation_age)
        if seen is None:
            return None, None
        pixel = np.array([seen.left.u, seen.left.v]) if seen.left.visible else None
        if seen.xyz is not None:
            return np.array(seen.xyz), pixel
        if pixel is None:
            return None, None
        then = inputs.history.nearest(seen.t) if inputs.history is not None else None
        encoders = inputs.encoders if then is None else then
        return self.model.locate(pixel, encoders, self.params.object_depth), pixel
