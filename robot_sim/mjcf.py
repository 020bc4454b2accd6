"""The simulated iCub upper body as a MuJoCo model, built in code from an :class:`ICubModel`.

Tree (the reference's recipe, MuJoCo FK equal to the DH product): every DH link i is a body
placed at DH frame i that holds a hinge about its own z axis, and its child sits at the
link's fixed transform Rz(θ₀ᵢ)·Tz(dᵢ)·Tx(aᵢ)·Rx(αᵢ). With the joint angle q the body frame
is frameᵢ·Rz(q), so the child lands on frame i+1 and MuJoCo's qpos *is* the iKin joint angle,
sign included; the joint ranges are the link limits.

- The chains share bodies where the robot shares links: torso_pitch and torso_roll for all
  chains; the torso_yaw body (one hinge) carries the right arm, the left arm and the neck,
  each with its own link-2 transform; the neck is shared up to the eyes_tilt hinge, then each
  eye branches with its own link 6 and its own pan hinge. The pans are driven as
  left = version + vergence/2, right = version − vergence/2 (see :mod:`robot_sim.layout`).
- Each eye's end body carries a camera. A MuJoCo camera looks along its −z with +y up, the
  iKin eye frame has z forward and y down: the camera sits at mount·Rx(π) in the end frame.
- Each palm (arm end frame) carries a marker sphere at the marker offset (palm frame), yellow
  on the right hand and magenta on the left so that vision tells the hands apart;
  it and the hand capsule collide with the object (a blue mocap ball) for palm touch; nothing
  else collides. Every body has gravity compensation; each joint has a position servo.

Geometry that only decorates (link capsules, head) is placed from the zero pose of the given
model, so a perturbed model gets a matching body. The hand is a thin capsule and the forearm
stops short of the wrist so that the body does not hide the marker: over 600 random poses of
the seed's reaching joints (torso_yaw, shoulder roll/yaw, elbow) with head poses that see the
marker, no marker pixel is covered by the body; with random wrist angles too, 1 view in 1200
(wrist_pitch −61°, the hand flexed back onto the forearm) lost 10 % of it.

Pixel coordinates: MuJoCo renders pixel (i, j) over [i, i+1) × [j, j+1) of the continuous
image plane in which K (cx = width/2, cy = height/2) holds, so a pixel's centre is at
(i + 0.5, j + 0.5).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from kinematics import Chain, DHLink, ICubModel, PinholeCamera

#: Vertical field of view of the iCub simulator's eyes (deg); fx = fy = 257.34 at 320×240.
FOVY_DEG = 50.0
CAMERA_SIZES: dict[str, tuple[int, int]] = {"320x240": (320, 240), "640x480": (640, 480)}

#: MuJoCo element names.
CAMERAS = {"left": "left_eye_camera", "right": "right_eye_camera"}
MARKERS = {"right": "right_marker", "left": "left_marker"}
HANDS = {"right": "right_hand", "left": "left_hand"}
PALMS = {"right": "right_palm", "left": "left_palm"}
#: The geoms of each hand whose contacts with the object count as palm touch.
TOUCH_GEOMS = {arm: (HANDS[arm], MARKERS[arm]) for arm in ("right", "left")}
OBJECT_BODY = "object"
OBJECT_GEOM = "object"
EYE_PANS = {"left": "head/left_eye_pan", "right": "head/right_eye_pan"}

MARKER_RADIUS = 0.012  # m: about 10 px across at 0.3 m in a 320×240 eye
OBJECT_RADIUS = 0.025  # m
HAND_RADIUS = 0.011  # m: thin, so that the hand does not hide the marker 4 cm beside it

#: sRGB colours (0..1). HSV in OpenCV units (H 0–180) of their pixels as rendered under the
#: scene's lights (20 poses with both hands in view): right marker H 24–30 S 187–208, object
#: H 96–102 S 215–228, inside the seed authors' thresholds (marker H 15–34, S 101–231; object
#: H 90–105, S ≥ 75); left marker H 150–155 S 197–212, about 50 hue units from both (the hue
#: circle is 180 units); V 76–255 for all three (shaded rim to highlight).
MARKER_RGBA = (0.95, 0.80, 0.18, 1.0)
LEFT_MARKER_RGBA = (0.85, 0.15, 0.75, 1.0)
MARKER_COLOURS = {"right": MARKER_RGBA, "left": LEFT_MARKER_RGBA}
OBJECT_RGBA = (0.10, 0.60, 0.90, 1.0)
BODY_RGBA = (0.72, 0.72, 0.70, 1.0)
JOINT_RGBA = (0.45, 0.45, 0.47, 1.0)
BACKGROUND_RGB = (0.55, 0.55, 0.55)
FLOOR_RGBA = (0.42, 0.42, 0.42, 1.0)

#: Geom groups: the robot's own body, and what the eyes are meant to find (markers, object).
BODY_GROUP = 1
TARGET_GROUP = 0
#: A group the eyes' renderer does not draw (MuJoCo draws groups 0–2 by default): a hidden
#: marker's (``marker_hidden``), which physics and the truth still have.
HIDDEN_GROUP = 5

# Collision bits: hand geoms (contype) meet the object (conaffinity); nothing else collides.
_HAND_BIT = 2

#: Capsule radius (m) of a link's geometry, by the link's DH index in an arm / eye chain.
_ARM_RADII = {2: 0.045, 3: 0.022, 4: 0.03, 5: 0.026, 6: 0.024, 7: 0.021, 8: 0.012}
#: The forearm (link 7) ends one radius short of the wrist and the wrist is thin: a full cap
#: there hid part of the marker (7 cm beyond the wrist) when the eyes look along the forearm.
_FOREARM = 7
_TORSO_RADII = {0: 0.05, 1: 0.05}
_NECK_RADII = {2: 0.035, 3: 0.022, 4: 0.022, 5: 0.022}
_HEAD_RADIUS = 0.055

_SERVO_HZ = 12.0  # natural frequency of every position servo, critically damped
_ARMATURE = 0.02  # kg·m² reflected rotor inertia per joint: keeps the 1 ms servo loop stable


@dataclass(frozen=True)
class CameraSpec:
    """Image size and vertical field of view of both eye cameras."""

    width: int = 320
    height: int = 240
    fovy_deg: float = FOVY_DEG

    @classmethod
    def named(cls, size: str) -> CameraSpec:
        """``"320x240"`` or ``"640x480"``."""
        if size not in CAMERA_SIZES:
            raise ValueError(f"camera size {size!r}: expected one of {', '.join(CAMERA_SIZES)}")
        width, height = CAMERA_SIZES[size]
        return cls(width, height)

    @property
    def pinhole(self) -> PinholeCamera:
        """The intrinsics MuJoCo renders with (square pixels, centred principal point)."""
        return PinholeCamera.from_fovy(self.width, self.height, self.fovy_deg)


def build_model(model: ICubModel, camera: CameraSpec | None = None) -> mujoco.MjModel:
    """The compiled MuJoCo model of ``model`` with eye cameras of ``camera`` (default 320×240)."""
    spec = build_spec(model, camera or CameraSpec())
    compiled = spec.compile()
    tune_servos(compiled)
    return compiled


def build_spec(model: ICubModel, camera: CameraSpec) -> mujoco.MjSpec:
    """The MjSpec (editable, ``.to_xml()`` for inspection) of the robot, object and scene."""
    _check_shared_links(model)
    spec = mujoco.MjSpec()
    spec.modelname = "icub_v1"
    spec.compiler.degree = False  # joint ranges in rad, as in the tables
    spec.option.timestep = 0.001
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    # The offscreen buffer the eyes' size: a 640×480 buffer for 320×240 images cost llvmpipe
    # 0.2 ms more per image (same pixels).
    spec.visual.global_.offwidth = camera.width
    spec.visual.global_.offheight = camera.height
    spec.visual.quality.shadowsize = 0
    spec.visual.quality.offsamples = 0  # no multisampling: 2.6 instead of 8 ms per image
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.45, 0.45, 0.45]
    spec.visual.headlight.specular = [0.0, 0.0, 0.0]
    spec.stat.extent = 1.0
    spec.stat.center = [0.0, 0.0, 0.1]
    _add_scene(spec)

    right, left = model.arms["right"], model.arms["left"]
    base = spec.worldbody.add_body(name="root")
    torso_pitch = _link_body(base, "torso/torso_pitch", right.base, right.links[0])
    torso_roll = _link_body(
        torso_pitch, "torso/torso_roll", _placement(right.links[0]), right.links[1]
    )
    torso_yaw = _link_body(
        torso_roll, "torso/torso_yaw", _placement(right.links[1]), right.links[2]
    )
    _capsule(torso_pitch, _placement(right.links[0])[:3, 3], _TORSO_RADII[0])
    _capsule(torso_roll, _placement(right.links[1])[:3, 3], _TORSO_RADII[1])

    for arm, chain in (("right", right), ("left", left)):
        _add_arm(torso_yaw, arm, chain, model.marker_offset[arm])
    _add_head(torso_yaw, model, camera)
    _add_object(spec)
    _add_servos(spec)
    return spec


def tune_servos(compiled: mujoco.MjModel, hz: float = _SERVO_HZ) -> None:
    """Give each position servo the gains of a critically damped ``hz`` loop on its joint.

    With I the joint's inertia (mass-matrix diagonal at the zero pose, armature included),
    kp = I·ω² and kv = 2·I·ω, ω = 2π·hz. The server commands ``ctrl = q_ref + (kv/kp)·q̇_ref``
    so that the force kp·(q_ref − q) + kv·(q̇_ref − q̇) tracks a moving reference without lag.
    A reference that stops abruptly from speed v is overshot by about v/(e·ω) for ~50 ms
    (0.05° from 10 deg/s, 0.3° from 60 deg/s, also into a joint limit).
    """
    data = mujoco.MjData(compiled)
    mujoco.mj_forward(compiled, data)
    mass = np.zeros((compiled.nv, compiled.nv))
    mujoco.mj_fullM(compiled, data, mass)
    omega = 2.0 * np.pi * hz
    for a in range(compiled.nu):
        dof = compiled.jnt_dofadr[compiled.actuator_trnid[a, 0]]
        inertia = mass[dof, dof]
        kp, kv = inertia * omega**2, 2.0 * inertia * omega
        compiled.actuator_gainprm[a, 0] = kp
        compiled.actuator_biasprm[a, :3] = (0.0, -kp, -kv)


def servo_lead(compiled: mujoco.MjModel) -> np.ndarray:
    """kv/kp per actuator (s): the velocity feed-forward time of ``ctrl = q_ref + lead·q̇_ref``."""
    return -compiled.actuator_biasprm[:, 2] / compiled.actuator_gainprm[:, 0]


# --- chains ----------------------------------------------------------------------------------


def _check_shared_links(model: ICubModel) -> None:
    """The MuJoCo tree shares bodies; refuse a model whose chains disagree on shared links."""
    chains = {
        **{f"{a} arm": c for a, c in model.arms.items()},
        **{f"{e} eye": c for e, c in model.eyes.items()},
    }
    ref = model.arms["right"]
    for name, chain in chains.items():
        if chain.links[:2] != ref.links[:2] or not np.array_equal(chain.base, ref.base):
            raise ValueError(f"{name}: torso links 0–1 differ from the right arm's")
        if chain.links[2].coupling != ref.links[2].coupling or (
            chain.links[2].min_angle,
            chain.links[2].max_angle,
        ) != (ref.links[2].min_angle, ref.links[2].max_angle):
            raise ValueError(f"{name}: torso_yaw joint differs from the right arm's")
    if model.eyes["left"].links[:6] != model.eyes["right"].links[:6]:
        raise ValueError("eyes: neck links 0–5 differ between the left and right eye chains")
    for name, chain in chains.items():
        if not np.allclose(chain.end[3], (0, 0, 0, 1)):
            raise ValueError(f"{name}: end transform is not rigid")


def _placement(link: DHLink) -> np.ndarray:
    """The child's pose in a link body: Rz(θ₀)·Tz(d)·Tx(a)·Rx(α) (the joint turns the body)."""
    return link.fixed_transform()


def _link_body(
    parent: mujoco.MjsBody, joint: str, pose: np.ndarray, link: DHLink
) -> mujoco.MjsBody:
    """A body at ``pose`` (in ``parent``) holding the hinge of ``link`` about its z axis."""
    body = _body(parent, joint, pose)
    body.add_joint(
        name=joint,
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=[0.0, 0.0, 1.0],
        range=[link.min_angle, link.max_angle],
        limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        armature=_ARMATURE,
        damping=0.05,
    )
    return body


def _body(parent: mujoco.MjsBody, name: str, pose: np.ndarray) -> mujoco.MjsBody:
    """A body at ``pose`` in ``parent``, its weight compensated (as every body of the robot)."""
    body = parent.add_body(name=name, pos=pose[:3, 3].tolist(), quat=_quat(pose[:3, :3]).tolist())
    body.gravcomp = 1.0
    return body


def _add_arm(torso_yaw: mujoco.MjsBody, arm: str, chain: Chain, marker: Sequence[float]) -> None:
    body = torso_yaw
    _capsule(body, _placement(chain.links[2])[:3, 3], _ARM_RADII[2])
    for i in range(3, len(chain.links)):
        link = chain.links[i]
        body = _link_body(body, link.name, _placement(chain.links[i - 1]), link)
        end = _placement(link)[:3, 3]
        if i < len(chain.links) - 1:
            radius = _ARM_RADII[i]
            if i == _FOREARM:
                end = end * (1.0 - radius / np.linalg.norm(end))
            _capsule(body, end, radius)
            _sphere(body, (0.0, 0.0, 0.0), radius * 1.05, JOINT_RGBA)
        else:  # the hand: the wrist_yaw body reaches to the palm origin
            _capsule(body, end, HAND_RADIUS, name=HANDS[arm], contype=_HAND_BIT)
    palm = _body(body, PALMS[arm], _placement(chain.links[-1]) @ chain.end)
    palm.add_geom(
        name=MARKERS[arm],
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[MARKER_RADIUS, 0.0, 0.0],
        pos=list(marker),
        rgba=list(MARKER_COLOURS[arm]),
        contype=_HAND_BIT,
        conaffinity=0,
        mass=0.001,
    )


def _add_head(torso_yaw: mujoco.MjsBody, model: ICubModel, camera: CameraSpec) -> None:
    chain = model.eyes["left"]
    body = torso_yaw
    _capsule(body, _placement(chain.links[2])[:3, 3], _NECK_RADII[2])
    for i in range(3, 7):  # neck_pitch, neck_roll, neck_yaw, eyes_tilt: shared by both eyes
        body = _link_body(body, chain.links[i].name, _placement(chain.links[i - 1]), chain.links[i])
        if i < 6:
            _capsule(body, _placement(chain.links[i])[:3, 3], _NECK_RADII[i])
    tilt = body
    _add_skull(tilt, model)
    for eye in ("left", "right"):
        links = model.eyes[eye].links
        pan = _link_body(tilt, EYE_PANS[eye], _placement(links[6]), links[7])
        pan.explicitinertial = True
        pan.mass, pan.inertia = 0.005, [1e-6, 1e-6, 1e-6]
        end = _body(pan, f"{eye}_eye", _placement(links[7]) @ model.eyes[eye].end)
        cam_pose = model.camera_mount[eye] @ np.diag([1.0, -1.0, -1.0, 1.0])
        end.add_camera(
            name=CAMERAS[eye],
            pos=cam_pose[:3, 3].tolist(),
            quat=_quat(cam_pose[:3, :3]).tolist(),
            fovy=camera.fovy_deg,
            resolution=[camera.width, camera.height],
        )


def _add_skull(tilt: mujoco.MjsBody, model: ICubModel) -> None:
    """A head sphere behind the eyes (placed from the zero pose, where the root −x is forward)."""
    tilt_frame = model.eyes["left"].pose({}).frames[6]
    eyes = [model.eyes[e].pose({}).end[:3, 3] for e in ("left", "right")]
    centre_root = 0.5 * (eyes[0] + eyes[1]) + np.array([_HEAD_RADIUS + 0.02, 0.0, 0.015])
    local = tilt_frame[:3, :3].T @ (centre_root - tilt_frame[:3, 3])
    _sphere(tilt, local, _HEAD_RADIUS, BODY_RGBA)


def _add_object(spec: mujoco.MjSpec) -> None:
    body = spec.worldbody.add_body(name=OBJECT_BODY, mocap=True, pos=[-0.35, 0.1, 0.05])
    body.add_geom(
        name=OBJECT_GEOM,
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[OBJECT_RADIUS, 0.0, 0.0],
        rgba=list(OBJECT_RGBA),
        contype=0,
        conaffinity=_HAND_BIT,
    )


def _add_servos(spec: mujoco.MjSpec) -> None:
    """One position servo per hinge (gains set after compiling by :func:`tune_servos`)."""
    for joint in spec.joints:
        act = spec.add_actuator(name=joint.name, target=joint.name)
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.set_to_position(kp=1.0, kv=0.1)
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE


def _add_scene(spec: mujoco.MjSpec) -> None:
    """Plain grey sky and floor, two lights without shadows."""
    spec.add_texture(
        name="sky",
        type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_FLAT,
        rgb1=list(BACKGROUND_RGB),
        rgb2=list(BACKGROUND_RGB),
        width=8,
        height=8,
    )
    world = spec.worldbody
    world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[3.0, 3.0, 0.1],
        pos=[0.0, 0.0, -0.6],
        rgba=list(FLOOR_RGBA),
        contype=0,
        conaffinity=0,
    )
    for pos, direction in (
        ((-1.0, 0.5, 1.5), (0.6, -0.3, -1.0)),
        ((-0.5, -1.0, 1.0), (0.3, 0.6, -0.7)),
    ):
        world.add_light(
            pos=list(pos),
            dir=list(direction),
            type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
            castshadow=False,
            diffuse=[0.45, 0.45, 0.45],
            specular=[0.05, 0.05, 0.05],
        )


# --- geometry helpers ------------------------------------------------------------------------


def _capsule(
    body: mujoco.MjsBody,
    end: Sequence[float],
    radius: float,
    name: str = "",
    contype: int = 0,
) -> None:
    """A capsule from the body origin to ``end`` (body frame), or a sphere if ``end`` ≈ 0."""
    end = np.asarray(end, dtype=float)
    if np.linalg.norm(end) < 1e-4:
        _sphere(body, (0.0, 0.0, 0.0), radius, BODY_RGBA, name=name, contype=contype)
        return
    body.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[0.0, 0.0, 0.0, *end.tolist()],
        size=[radius, 0.0, 0.0],
        rgba=list(BODY_RGBA),
        contype=contype,
        conaffinity=0,
        group=BODY_GROUP,
    )


def _sphere(
    body: mujoco.MjsBody,
    pos: Sequence[float],
    radius: float,
    rgba: Sequence[float],
    name: str = "",
    contype: int = 0,
) -> None:
    body.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[radius, 0.0, 0.0],
        pos=[float(x) for x in pos],
        rgba=list(rgba),
        contype=contype,
        conaffinity=0,
        group=BODY_GROUP,
    )


def _quat(rotation: np.ndarray) -> np.ndarray:
    """MuJoCo quaternion (w, x, y, z) of a 3×3 rotation matrix."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rotation, dtype=float).ravel())
    return quat


__all__ = [
    "BODY_GROUP",
    "CAMERAS",
    "CAMERA_SIZES",
    "EYE_PANS",
    "FOVY_DEG",
    "HANDS",
    "HIDDEN_GROUP",
    "LEFT_MARKER_RGBA",
    "MARKERS",
    "MARKER_COLOURS",
    "MARKER_RADIUS",
    "MARKER_RGBA",
    "OBJECT_BODY",
    "OBJECT_GEOM",
    "OBJECT_RADIUS",
    "PALMS",
    "TARGET_GROUP",
    "TOUCH_GEOMS",
    "CameraSpec",
    "build_model",
    "build_spec",
    "servo_lead",
    "tune_servos",
]
