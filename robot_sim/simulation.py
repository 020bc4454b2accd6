"""The simulated robot without the bus: MuJoCo physics, the motor boards, the world, sensors.

One :class:`Simulation` owns an MjModel, its MjData and the eye renderer; call it from one
thread only. Each :meth:`step` advances 1 ms: every part's board moves its reference
(:mod:`robot_sim.joint_control`), the hinge servos get ctrl = h_ref + (kv/kp)·ḣ_ref with
h = A·m (:mod:`robot_sim.layout`), the object follows its path (:mod:`robot_sim.world`), and
MuJoCo integrates. Sensors read MuJoCo: encoders are qpos (+ Gaussian noise σ if set), world
truth is the marker geoms' and the object's simulated positions, touch is the summed normal
contact force between a hand's geoms and the object. Injected sensor faults
(:mod:`robot_sim.faults`) change the encoders and the images, and hide markers from the eyes;
never the truth.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np

from kinematics import ICubModel, nominal_model
from protocols.joints import PARTS
from protocols.messages import Image, JointCommand, JointState, SensorFault, Touch, WorldTruth
from robot_sim import mjcf
from robot_sim.discrepancy import Discrepancy
from robot_sim.faults import FaultSchedule
from robot_sim.joint_control import Boards, PartLimits, Plan
from robot_sim.layout import JointLayout
from robot_sim.poses import SEED_START_POSE_DEG, radians
from robot_sim.rendering import EyeRenderer
from robot_sim.world import ObjectPath, World

#: Where the object starts: in both eyes' view at the seed's start pose, left of the hand.
DEFAULT_OBJECT_POSITION = (-0.30, 0.04, 0.10)


@dataclass(frozen=True)
class SimConfig:
    """Everything that makes one simulated robot (SI units)."""

    camera: mjcf.CameraSpec = field(default_factory=mjcf.CameraSpec)
    discrepancy: Discrepancy = field(default_factory=Discrepancy)
    encoder_noise: float = 0.0  # rad, σ of the Gaussian noise on published positions
    #: Parts ("right_arm") or joint ids ("right_arm/elbow") whose encoders get the noise;
    #: None: every joint.
    encoder_noise_on: tuple[str, ...] | None = None
    noise_seed: int = 0
    velocity_limit: float = math.radians(10.0)  # rad/s, velocity-mode clamp
    ref_speed_limit: float = math.radians(100.0)  # rad/s, position-mode speed clamp
    default_ref_speed: float = math.radians(10.0)  # rad/s, position mode without ref_speed
    start_pose: Mapping[str, float] = field(default_factory=lambda: radians(SEED_START_POSE_DEG))
    object_position: tuple[float, float, float] = DEFAULT_OBJECT_POSITION


def noisy_joints(motor_ids: Sequence[str], selection: tuple[str, ...] | None) -> np.ndarray:
    """1.0 for each motor joint (``motor_ids`` order) whose encoder gets the noise, else 0.0.

    ``selection`` names parts or joint ids; None selects every joint. ValueError names an
    unknown entry."""
    if selection is None:
        return np.ones(len(motor_ids))
    for item in selection:
        if item not in PARTS and item not in motor_ids:
            raise ValueError(
                f"encoder noise on {item!r}: not a part ({', '.join(PARTS)}) or a joint id"
                " such as 'right_arm/elbow'"
            )
    return np.array([float(j in selection or j.split("/")[0] in selection) for j in motor_ids])


class Simulation:
    """The robot and its world, stepped at the model's 1 ms time step."""

    def __init__(self, config: SimConfig | None = None) -> None:
        self.config = config or SimConfig()
        self.body: ICubModel = self.config.discrepancy.apply(nominal_model())
        self.model = mjcf.build_model(self.body, self.config.camera)
        self.data = mujoco.MjData(self.model)
        self.layout = JointLayout(self.model, self.body)
        self.dt = float(self.model.opt.timestep)
        self.camera = self.config.camera.pinhole
        self._lead = mjcf.servo_lead(self.model)[self.layout.actuator_of_hinge]
        self._noise = np.random.default_rng(self.config.noise_seed)
        self._noisy = noisy_joints(self.layout.motor_ids, self.config.encoder_noise_on)
        self.faults = FaultSchedule(self.layout.motor_ids, self.config.noise_seed)
        self._renderer: EyeRenderer | None = None
        #: The path the object was last placed on, and whether it stays put on it.
        self._placed_path: ObjectPath | None = None
        self._object_settled = False
        self._ids = _ElementIds(self.model)
        #: The boards' plan the servos' ctrl rows were computed for, and those rows.
        self._ctrl_plan: Plan | None = None
        self._ctrl_rows = np.empty((0, self.model.nu))
        self.world = World(np.array(self.config.object_position), self.body.marker_offset)
        start = self.layout.motor_vector(self.config.start_pose)
        self.start_positions = start
        self.boards = Boards(
            {part: (self.layout.part_slices[part], names) for part, names in PARTS.items()},
            {
                part: PartLimits(
                    lower=self.layout.motor_lower[s],
                    upper=self.layout.motor_upper[s],
                    velocity=self.config.velocity_limit,
                    ref_speed=self.config.ref_speed_limit,
                    default_ref_speed=self.config.default_ref_speed,
                )
                for part in PARTS
                for s in (self.layout.part_slices[part],)
            },
            start,
        )
        self.controllers = self.boards.parts
        self.reset()

    @property
    def t(self) -> float:
        """Sim time (s)."""
        return float(self.data.time)

    # --- control ---------------------------------------------------------------------------

    def reset(self, pose: Mapping[str, float] | None = None) -> None:
        """Put the robot at rest at ``pose`` (joint id → rad; default the start pose; joints
        not named keep the start pose), the object and markers back to their initial
        state, every sensor fault ended at the next step. Sim time keeps running, so every
        message's ``t`` stays monotonic."""
        motor = self.layout.motor_vector(pose or {}, default=self.start_positions)
        self.faults.clear(cause="reset")
        self.world.reset()
        for arm, offset in self.world.markers.items():
            self._apply_marker(arm, offset)
        self.layout.set_positions(self.data, motor)
        self._place_object(self.t)
        for part, board in self.controllers.items():
            board.hold(motor[self.layout.part_slices[part]])
        self._apply_references(self.t, force=True)
        mujoco.mj_forward(self.model, self.data)

    def command(self, part: str, cmd: JointCommand) -> bool:
        """Give a part's board a (validated) command now; returns whether it was obeyed."""
        return self.controllers[part].command(self.t, cmd)

    def home(self, part: str) -> None:
        """Move a part to the start pose at the default reference speed."""
        s = self.layout.part_slices[part]
        self.controllers[part].move_to(self.start_positions[s], self.config.default_ref_speed)

    def set_object(self, position: list[float]) -> None:
        self.world.set_object(position)

    def set_object_path(self, waypoints: list[list[float]], times: list[float]) -> None:
        self.world.set_object_path(waypoints, times, self.t)

    def set_marker_offset(self, arm: str, offset: list[float]) -> None:
        self.world.set_marker_offset(arm, offset)
        self._apply_marker(arm, self.world.markers[arm])
        mujoco.mj_kinematics(self.model, self.data)

    def step(self) -> None:
        """Advance one physics step (dt = 1 ms)."""
        t = self.t
        self._apply_references(t)
        self._place_object(t + self.dt)
        mujoco.mj_step(self.model, self.data)

    def update_faults(self) -> list[SensorFault]:
        """After a step: the faults' onsets and ends at this step's time (see
        :meth:`FaultSchedule.advance`), the markers hidden or shown to match."""
        if not self.faults.due(self.t):
            return []
        events = self.faults.advance(self.t, lambda: self.layout.positions(self.data))
        for arm, geom in self._ids.markers.items():
            hidden = arm in self.faults.hidden_arms
            self.model.geom_group[geom] = mjcf.HIDDEN_GROUP if hidden else mjcf.TARGET_GROUP
        return events

    def _place_object(self, t: float) -> None:
        """The object where its path has it at ``t``; once it stays put, left there."""
        path = self.world.path
        if path is self._placed_path and self._object_settled:
            return
        self.data.mocap_pos[self._ids.object_mocap] = path.position(t)
        self._placed_path, self._object_settled = path, path.settled(t)

    def _apply_references(self, t: float, force: bool = False) -> None:
        """Servo ctrl from the boards' references at sim time ``t``; skipped when no board can
        change them."""
        boards = self.boards
        if boards.active:
            plan, k = boards.step(t, self.dt)
            if plan is not self._ctrl_plan:
                self._ctrl_plan, self._ctrl_rows = plan, self._servo_ctrl(plan.reference, plan.rate)
            self.data.ctrl[:] = self._ctrl_rows[k]
        elif force:
            self.data.ctrl[:] = self._servo_ctrl(boards.joints.reference, boards.joints.rate)

    def _servo_ctrl(self, reference: np.ndarray, rate: np.ndarray) -> np.ndarray:
        """ctrl (actuator order) for motor references and rates (one row per step, or one
        vector): the hinge references within their limits plus the feed-forward lead."""
        layout = self.layout
        hinge_ref = np.minimum(
            np.maximum(layout.hinges(reference), layout.hinge_lower), layout.hinge_upper
        )
        ctrl = np.zeros((*np.shape(reference)[:-1], self.model.nu))  # an actuator of no hinge: 0
        ctrl[..., layout.actuator_of_hinge] = hinge_ref + self._lead * layout.hinges(rate)
        return ctrl

    def _apply_marker(self, arm: str, offset: tuple[float, float, float]) -> None:
        self.model.geom_pos[self._ids.markers[arm]] = offset

    # --- sensors ---------------------------------------------------------------------------

    def joint_states(self, seq: int) -> dict[str, JointState]:
        """Every part's encoders now (with encoder noise if configured, and the faults)."""
        position = self.layout.positions(self.data)
        velocity = self.layout.velocities(self.data)
        if self.config.encoder_noise > 0.0:
            noise = self._noise.normal(0.0, self.config.encoder_noise, len(position))
            position = position + noise * self._noisy
        position, velocity = self.faults.encoders(position, velocity)
        t = self.t
        out = {}
        for part, names in PARTS.items():
            s = self.layout.part_slices[part]
            out[part] = JointState(
                t=t,
                seq=seq,
                names=list(names),
                position=position[s].tolist(),
                velocity=velocity[s].tolist(),
            )
        return out

    def truth(self, seq: int) -> WorldTruth:
        """Ground truth from MuJoCo: marker centres and the object centre (root frame, m)."""
        xpos = self.data.geom_xpos
        return WorldTruth(
            t=self.t,
            seq=seq,
            hand_right=xpos[self._ids.markers["right"]].tolist(),
            hand_left=xpos[self._ids.markers["left"]].tolist(),
            object=self.data.xpos[self._ids.object_body].tolist(),
        )

    def touch(self, arm: str, seq: int) -> Touch:
        """Total normal force (N) of the contacts between ``arm``'s hand and the object."""
        force = 0.0
        wrench = np.zeros(6)
        hand = self._ids.touch[arm]
        for i in range(self.data.ncon):
            contact = self.data.contact[i]
            if {contact.geom1, contact.geom2} & hand and self._ids.object_geom in (
                contact.geom1,
                contact.geom2,
            ):
                mujoco.mj_contactForce(self.model, self.data, i, wrench)
                force += abs(float(wrench[0]))
        return Touch(t=self.t, seq=seq, force=force, contact=force > 0.0)

    def render(self, eye: str) -> np.ndarray:
        """The eye's image now: (height, width, 3) uint8 RGB, in a buffer the next render
        overwrites. The renderer is created on the first call, so call this from the thread
        that steps the simulation."""
        if self._renderer is None:
            self._renderer = EyeRenderer(self.model, self.camera.width, self.camera.height)
        return self._renderer.render(self.data, eye)

    def image(self, eye: str, seq: int) -> Image:
        pixels = self.render(eye)
        return Image(
            t=self.t,
            seq=seq,
            frame_id=f"{eye}_eye",
            width=self.camera.width,
            height=self.camera.height,
            encoding="rgb8",
            data=self.faults.image(eye, pixels.tobytes()),
            K=self.camera.matrix.ravel().tolist(),
        )

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class _ElementIds:
    """MuJoCo ids of the elements the simulation reads and writes."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.markers = {arm: model.geom(name).id for arm, name in mjcf.MARKERS.items()}
        self.touch = {
            arm: {model.geom(g).id for g in names} for arm, names in mjcf.TOUCH_GEOMS.items()
        }
        self.object_body = model.body(mjcf.OBJECT_BODY).id
        self.object_geom = model.geom(mjcf.OBJECT_GEOM).id
        self.object_mocap = int(model.body_mocapid[self.object_body])
