"""Controller parameters: the packaged ``defaults.toml``, a user file over it, ``--set`` on top.

A parameter file has an ``[arm]`` and a ``[head]`` table (see ``defaults.toml`` for every key,
its unit and why it has its value). Loading is strict: an unknown key, a value of the wrong
type, a non-positive variance or period, a camera of non-positive size or with a vertical
field of view outside (0, 180)°, or a joint without limits raises
:class:`ParamsError` naming the file (or ``--set``) and the key.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Literal, get_type_hints

import numpy as np

from components.active_inference.free_energy import StepLimits, Variances
from kinematics import ICubModel, PinholeCamera
from protocols.codec import ProtocolError, convert
from protocols.joints import PARTS, joint_id
from protocols.services import Parameter

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


class ParamsError(ValueError):
    """A parameter file or override that is not valid."""


@dataclass(frozen=True)
class CommonParams:
    """What the arm and the head share (units in ``defaults.toml``)."""

    period: float
    joints: tuple[str, ...]
    sigma_p: float
    sigma_mu: float
    mu_dot_gain: float
    attractor_gain: float
    exact_attractor_gradient: bool
    pinv_cutoff: float
    use_velocity: bool
    sigma_p_dot: float
    mu_dot_limit_deg: float
    action_limit_deg: float
    max_observation_age: float
    camera_size: tuple[int, int]
    camera_fovy_deg: float
    action_gain: dict[str, float]
    limits_deg: dict[str, tuple[float, float]]
    learn_precisions: bool
    precision_rate: float
    precision_filter_s: float
    sigma_min_ratio: float
    sigma_max_ratio: float
    fault_ratio: float
    fault_hold_s: float
    fault_baseline_s: float
    fault_floor_deg: float

    def _validate(self, where: str) -> None:
        positive = (
            "precision_rate",
            "precision_filter_s",
            "fault_ratio",
            "fault_hold_s",
            "fault_baseline_s",
            "fault_floor_deg",
            "period",
            "sigma_p",
            "sigma_mu",
            "sigma_p_dot",
            "mu_dot_gain",
            "attractor_gain",
            "pinv_cutoff",
            "mu_dot_limit_deg",
            "action_limit_deg",
            "max_observation_age",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ParamsError(f"{where}.{name}: must be positive, got {getattr(self, name)}")
        if not 0 < self.sigma_min_ratio <= 1:
            raise ParamsError(
                f"{where}.sigma_min_ratio: must be in (0, 1], got {self.sigma_min_ratio}"
            )
        if not self.sigma_max_ratio >= 1:
            raise ParamsError(f"{where}.sigma_max_ratio: must be ≥ 1, got {self.sigma_max_ratio}")
        if not 0 < self.camera_fovy_deg < 180:
            raise ParamsError(
                f"{where}.camera_fovy_deg: must be in (0, 180) deg, got {self.camera_fovy_deg}"
            )
        if not all(size > 0 for size in self.camera_size):
            raise ParamsError(
                f"{where}.camera_size: width and height must be positive, got "
                f"{list(self.camera_size)}"
            )
        if not self.joints or len(set(self.joints)) != len(self.joints):
            raise ParamsError(f"{where}.joints: must be a non-empty list without repeats")
        for joint in self.joints:
            if joint not in self.action_gain:
                raise ParamsError(f"{where}.action_gain: no gain for joint {joint!r}")
            if self.action_gain[joint] < 0:
                raise ParamsError(f"{where}.action_gain.{joint}: must not be negative")
        for joint, (lo, hi) in self.limits_deg.items():
            if not lo < hi:
                raise ParamsError(f"{where}.limits_deg.{joint}: min {lo} is not below max {hi}")

    def gains(self) -> np.ndarray:
        """k_a per belief joint."""
        return np.array([self.action_gain[j] for j in self.joints])

    def step_limits(self, default_limits: Mapping[str, tuple[float, float]]) -> StepLimits:
        """Belief limits (rad; ``limits_deg`` or else ``default_limits`` in rad) and saturations."""
        # default_limits may be keyed by joint id ("right_arm/elbow"); a belief joint is a
        # bare name, and both arms' tables carry the same limits for a name.
        by_name = {k.rpartition("/")[2]: v for k, v in reversed(list(default_limits.items()))}
        missing = [j for j in self.joints if j not in self.limits_deg and j not in by_name]
        if missing:
            raise ParamsError(f"limits_deg: no limits known for {missing}")
        bounds = [
            np.radians(self.limits_deg[j]) if j in self.limits_deg else by_name[j]
            for j in self.joints
        ]
        lo, hi = (np.array(b, dtype=float) for b in zip(*bounds, strict=True))
        return StepLimits(
            lo, hi, np.radians(self.mu_dot_limit_deg), np.radians(self.action_limit_deg)
        )

    def camera(self) -> PinholeCamera:
        width, height = self.camera_size
        return PinholeCamera.from_fovy(width, height, self.camera_fovy_deg)


@dataclass(frozen=True)
class ArmParams(CommonParams):
    space: Literal["3d", "2d"]
    use_encoders: bool
    use_vision: bool
    sigma_v_3d: float
    sigma_v_2d: float
    fault_floor_mm: float
    fault_floor_px: float
    learn_visual_offset: bool
    visual_offset_time: float
    visual_offset_limit_3d: float
    visual_offset_limit_2d: float

    def _validate(self, where: str) -> None:
        super()._validate(where)
        positive = (
            "sigma_v_3d",
            "sigma_v_2d",
            "fault_floor_mm",
            "fault_floor_px",
            "visual_offset_time",
            "visual_offset_limit_3d",
            "visual_offset_limit_2d",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ParamsError(f"{where}.{name}: must be positive, got {getattr(self, name)}")

    def joint_ids(self, arm: str) -> tuple[str, ...]:
        """The belief's joint ids for ``arm``: torso joints from the torso, others the arm's."""
        part = f"{arm}_arm"
        ids = []
        for joint in self.joints:
            owner = "torso" if joint in PARTS["torso"] else part
            if joint not in PARTS[owner]:
                raise ParamsError(f"arm.joints: {joint!r} is not a torso or arm joint")
            ids.append(joint_id(owner, joint))
        return tuple(ids)

    def visual_offset_limit(self) -> float:
        """The largest learned visual offset in the model's space (m or px)."""
        return self.visual_offset_limit_3d if self.space == "3d" else self.visual_offset_limit_2d

    def variances(self) -> Variances:
        visual = self.sigma_v_3d if self.space == "3d" else self.sigma_v_2d
        return Variances(self.sigma_p, visual, self.sigma_mu, self.sigma_p_dot)

    def visual_fault_floor(self) -> float:
        """The least baseline mean square of the seen hand's error (m² in 3-D, px² in 2-D)."""
        return (self.fault_floor_mm / 1000.0) ** 2 if self.space == "3d" else self.fault_floor_px**2


@dataclass(frozen=True)
class HeadParams(CommonParams):
    object_depth: float

    def _validate(self, where: str) -> None:
        super()._validate(where)
        if not self.object_depth > 0:
            raise ParamsError(f"{where}.object_depth: must be positive")

    def joint_ids(self) -> tuple[str, ...]:
        """The belief's joint ids (head part)."""
        unknown = [j for j in self.joints if j not in PARTS["head"]]
        if unknown:
            raise ParamsError(f"head.joints: not head joints: {unknown}")
        return tuple(joint_id("head", j) for j in self.joints)

    def variances(self) -> Variances:
        # The head has no visual sensory term; Σ_v is never used.
        return Variances(self.sigma_p, 1.0, self.sigma_mu, self.sigma_p_dot)


def model_joint_limits(body: ICubModel) -> dict[str, tuple[float, float]]:
    """Joint id → (min, max) rad from the body's DH tables (links driven by one joint): the
    ``default_limits`` of :meth:`CommonParams.step_limits`."""
    limits = {}
    for chain in (*body.arms.values(), *body.eyes.values()):
        for link in chain.links:
            if len(link.coupling) == 1:
                limits[link.name] = (link.min_angle, link.max_angle)
    return limits


def model_options(params: CommonParams, limits: StepLimits, body: ICubModel) -> dict[str, Any]:
    """The keywords of the arm's and the head's model that the parameters set: ρ₄, the
    pseudo-inverse cutoff, the belief limits and f's speed limit (``limits``), body and camera."""
    return {
        "attractor_gain": params.attractor_gain,
        "pinv_cutoff": params.pinv_cutoff,
        "limits": (limits.mu_min, limits.mu_max),
        "speed_limit": limits.mu_dot_max,
        "body": body,
        "camera": params.camera(),
    }


SECTIONS: dict[str, type[CommonParams]] = {"arm": ArmParams, "head": HeadParams}


def read_toml(path: str | Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except OSError as exc:
        raise ParamsError(f"{path}: cannot read ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParamsError(f"{path}: not valid TOML ({exc})") from None


def default_table() -> dict[str, Any]:
    """The packaged defaults, all sections."""
    text = resources.files("components.active_inference").joinpath("defaults.toml").read_text()
    return tomllib.loads(text)


def parse_override(item: str) -> tuple[list[str], Any]:
    """``"a.b=VALUE"`` → (["a", "b"], value); VALUE is TOML, or a bare string."""
    key, sep, text = item.partition("=")
    if not sep or not key.strip():
        raise ParamsError(f"--set {item!r}: expected KEY=VALUE")
    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        value = text
    return key.strip().split("."), value


def load(
    section: Literal["arm", "head"],
    path: str | Path | None = None,
    overrides: Sequence[str] = (),
) -> CommonParams:
    """The parameters of ``section``: defaults, then the file at ``path``, then overrides."""
    table = default_table()[section]
    if path is not None:
        user = read_toml(path)
        unknown = set(user) - set(SECTIONS)
        if unknown:
            raise ParamsError(f"{path}: unknown section(s) {sorted(unknown)}")
        table = _merge(table, user.get(section, {}), f"{path}:{section}")
    for item in overrides:
        keys, value = parse_override(item)
        nested: Any = value
        for k in reversed(keys):
            nested = {k: nested}
        table = _merge(table, nested, f"--set {item}")
    return build(section, table)


def add_arguments(
    parser: argparse.ArgumentParser,
    example: str,
    flag: str = "--set",
    dest: str = "overrides",
    whose: str = "",
    with_file: bool = True,
) -> None:
    """The command-line options :func:`load` takes: ``--params FILE`` (``with_file``) and a
    repeatable ``flag KEY=VALUE`` collected into ``dest``; ``example`` is a KEY=VALUE for the
    help, ``whose`` names the controller when a program takes more than one's overrides."""
    if with_file:
        parser.add_argument("--params", metavar="FILE", help="parameter file over the defaults")
    parser.add_argument(
        flag,
        dest=dest,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"{whose}parameter override, TOML value (e.g. {example})",
    )


def build(section: str, table: Mapping[str, Any]) -> CommonParams:
    """Validate a merged table (defaults, file, overrides) into the section's dataclass; errors
    name the key as ``section.key``."""
    cls = SECTIONS[section]
    hints = get_type_hints(cls)
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name not in table:
            raise ParamsError(f"{section}.{f.name}: missing")
        values[f.name] = _convert(table[f.name], hints[f.name], f"{section}.{f.name}")
    unknown = set(table) - set(values)
    if unknown:
        raise ParamsError(f"{section}: unknown key(s) {sorted(unknown)}")
    params = cls(**values)
    params._validate(section)
    return params


def _merge(base: Mapping[str, Any], update: Mapping[str, Any], where: str) -> dict[str, Any]:
    out = dict(base)
    for key, value in update.items():
        if key not in out:
            raise ParamsError(f"{where}: unknown key {key!r}")
        if isinstance(out[key], dict):  # per-joint tables: entries add to or replace defaults
            if not isinstance(value, dict):
                raise ParamsError(f"{where}.{key}: expected a table")
            out[key] = {**out[key], **value}
        else:
            out[key] = value
    return out


def _convert(value: Any, tp: Any, where: str) -> Any:
    """``value`` as the field type ``tp``, by the wire's own validation (protocols.codec)."""
    try:
        return convert(value, tp, where)
    except ProtocolError as exc:
        raise ParamsError(str(exc)) from None


#: The parameters a running controller may change (``aicub param``): name → (unit, what it
#: is). All are positive; each ``action_gain.<joint>`` of the belief (≥ 0) comes beside them.
#: The others (period, joints, limits, camera, switches) shape the model the controller was
#: built with, so they are fixed at start-up.
RUNTIME: dict[str, tuple[str, str]] = {
    "sigma_p": ("rad²", "Σ_p, variance of the encoders"),
    "sigma_v_3d": ("m²", "Σ_v in 3-D, variance of the stereo hand"),
    "sigma_v_2d": ("px²", "Σ_v in 2-D, variance of the left-eye hand"),
    "sigma_mu": ("(rad/s)²", "Σ_μ, variance of the attractor dynamics"),
    "sigma_p_dot": ("(rad/s)²", "Σ_p′, variance of the encoder velocities"),
    "mu_dot_gain": ("1", "k_μ′, rate of μ′'s descent"),
    "attractor_gain": ("1/s", "ρ₄, the attractor's pull"),
    "visual_offset_time": ("s", "τ_b, time to learn the visual offset"),
    "max_observation_age": ("s", "older observations are not used"),
    "object_depth": ("m", "depth along the ray of an object only the left eye sees"),
    "precision_rate": ("1/s", "κ, rate of the learned ln Σ"),
    "precision_filter_s": ("s", "τ, low-pass of the squared errors the learning reads"),
    "sigma_min_ratio": ("1", "learned Σ at least this × the configured Σ"),
    "sigma_max_ratio": ("1", "learned Σ at most this × the configured Σ"),
    "fault_ratio": ("1", "mean square beyond this × its baseline is evidence of a fault"),
    "fault_hold_s": ("s", "evidence this long raises a fault flag"),
    "fault_baseline_s": ("s", "low-pass of a channel's baseline mean square"),
    "fault_floor_deg": ("deg", "least encoder residual baseline (RMS)"),
    "fault_floor_mm": ("mm", "least stereo hand residual baseline in 3-D (RMS)"),
    "fault_floor_px": ("px", "least left-eye hand residual baseline in 2-D (RMS)"),
}
#: Runtime parameters with their own range (the others are > 0): name → (minimum, maximum,
#: minimum excluded).
RANGES: dict[str, tuple[float, float | None, bool]] = {
    "sigma_min_ratio": (0.0, 1.0, True),
    "sigma_max_ratio": (1.0, None, False),
}


def runtime_parameters(params: CommonParams) -> list[Parameter]:
    """The parameters of ``params`` a running controller may change, with their values: the
    ``RUNTIME`` ones its section has (Σ_v of its own space only), then k_a per belief joint."""
    skip = {"sigma_v_2d" if getattr(params, "space", "3d") == "3d" else "sigma_v_3d"}
    declared = []
    for name, (unit, text) in RUNTIME.items():
        if hasattr(params, name) and name not in skip:
            low, high, above = RANGES.get(name, (0.0, None, True))
            value = float(getattr(params, name))
            declared.append(Parameter(name, value, unit, text, low, high, above))
    declared += [
        Parameter(f"action_gain.{joint}", params.action_gain[joint], "1", f"k_a of {joint}", 0.0)
        for joint in params.joints
    ]
    return declared


def retuned(params: CommonParams, name: str, value: float) -> CommonParams:
    """``params`` with the runtime parameter ``name`` (see :func:`runtime_parameters`) set to
    ``value``, validated as a file's would be (raises ParamsError)."""
    table, _, joint = name.partition(".")
    if table == "action_gain" and joint in params.joints:
        new = dataclasses.replace(params, action_gain={**params.action_gain, joint: value})
    elif name in RUNTIME and hasattr(params, name):
        new = dataclasses.replace(params, **{name: value})
    else:
        raise ParamsError(f"{name}: not a runtime parameter")
    new._validate("runtime")
    return new
