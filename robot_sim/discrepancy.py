"""A seeded perturbation of the nominal body: the simulated robot is not the model it is told.

Every parameter gets an independent Gaussian error of the configured standard deviation:

- **link lengths**: each non-zero DH ``a`` and ``d`` (zeros stay zero: they are structure,
  not a measurement), σ ``link_length`` (m);
- **joint offsets**: each motor joint's encoder zero, σ ``joint_offset`` (rad), entering every
  link it drives by its coupling (θ₀ += Σ cⱼ·δⱼ: the eye pans get δ_version ± δ_vergence/2);
- **marker offset**: each hand marker, per palm-frame axis, σ ``marker_offset`` (m);
- **camera mount**: the eyes' cameras, a translation per axis σ ``camera_position`` (m) and a
  rotation exp([ω]ₓ) with ω per axis σ ``camera_rotation`` (rad), *common to both eyes*: a
  real iCub's stereo pair is calibrated, so its model error is mostly where the pair looks, not
  how the two eyes sit relative to each other. Each eye adds its own small rotation, σ
  ``stereo_rotation`` (rad), and the vergence encoder's zero is taken as calibrated (no offset
  error on ``head/eyes_vergence``). Independent per-eye errors of the size of the common ones
  would put the triangulated hand 2–10 cm off, which no calibrated robot shows.

Links that several chains share get one error: torso links 0–1 (all chains), the neck links
2–6 (both eyes; link 6 holds half the baseline, so the pair moves but keeps its baseline),
and the torso_yaw joint's offset everywhere. The same seed gives the same
body. Presets (:data:`PRESETS`; figures are the hand-marker error over random arm poses,
seed 0, median / p95, printed by ``python -m robot_sim.discrepancy``):

| preset | lengths | offsets | marker | camera | hand error |
|---|---|---|---|---|---|
| ``none`` | 0 | 0 | 0 | 0 | 0 |
| ``small`` | 1 mm | 0.3° | 1 mm | 1 mm, 0.2° (pair 0.02°) | 3.8 / 6.6 mm |
| ``real-robot`` | 3 mm | 1.5° | 3 mm | 2 mm, 0.5° (pair 0.05°) | 11.1 / 22.6 mm |

``real-robot`` matches the iCub's known model error of about 1–2 cm at the hand; the draw
varies with the seed (seeds 0–5: median 10–35 mm; ``small`` 2.6–8 mm).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from kinematics import Chain, DHLink, ICubModel, nominal_model

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


@dataclass(frozen=True)
class Discrepancy:
    """Standard deviations (SI units) of the body's errors and the seed that draws them."""

    link_length: float = 0.0
    joint_offset: float = 0.0
    marker_offset: float = 0.0
    camera_position: float = 0.0
    camera_rotation: float = 0.0
    stereo_rotation: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if name != "seed" and not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"discrepancy.{name}: expected a finite σ ≥ 0, got {value}")

    @property
    def is_zero(self) -> bool:
        return not any(v for k, v in asdict(self).items() if k != "seed")

    # --- human forms -----------------------------------------------------------------------

    def describe(self) -> dict[str, float]:
        """The σ in human units (mm, deg) and the seed, as in the TOML form."""
        return {
            "link_length_mm": self.link_length * 1e3,
            "joint_offset_deg": math.degrees(self.joint_offset),
            "marker_offset_mm": self.marker_offset * 1e3,
            "camera_position_mm": self.camera_position * 1e3,
            "camera_rotation_deg": math.degrees(self.camera_rotation),
            "stereo_rotation_deg": math.degrees(self.stereo_rotation),
            "seed": self.seed,
        }

    @classmethod
    def from_human(cls, values: Mapping[str, Any], where: str = "discrepancy") -> Discrepancy:
        """From the human form: optional ``preset``, then ``*_mm``/``*_deg`` σ and ``seed``."""
        values = dict(values)
        base = preset(values.pop("preset", "none"))
        fields: dict[str, Any] = {}
        for key, value in values.items():
            if key not in _HUMAN_UNITS:
                known = ", ".join(["preset", *_HUMAN_UNITS])
                raise ValueError(f"{where}: unknown key {key!r} (known: {known})")
            name, scale = _HUMAN_UNITS[key]
            if key == "seed":
                if isinstance(value, bool) or not isinstance(value, int):
                    raise ValueError(f"{where}.seed: expected an integer")
                fields[name] = value
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{where}.{key}: expected a number")
            fields[name] = float(value) * scale
        return replace(base, **fields)

    # --- the perturbed body ----------------------------------------------------------------

    def apply(self, model: ICubModel) -> ICubModel:
        """The perturbed body (the nominal one when every σ is 0)."""
        if self.is_zero:
            return model
        rng = np.random.default_rng(self.seed)
        # Draw in a fixed order of named quantities so that a seed always gives the same body.
        joints = sorted({j for c in _chains(model).values() for j in c.joints})
        offset_error = {j: rng.normal(0.0, self.joint_offset) for j in joints}
        offset_error[CALIBRATED_VERGENCE] = 0.0
        length_error = {k: rng.normal(0.0, self.link_length, 2) for k in _length_keys(model)}
        marker_error = {arm: rng.normal(0.0, self.marker_offset, 3) for arm in sorted(model.arms)}
        common_mount = _rigid(
            rng.normal(0.0, self.camera_position, 3), rng.normal(0.0, self.camera_rotation, 3)
        )
        mount_error = {
            eye: common_mount @ _rigid(np.zeros(3), rng.normal(0.0, self.stereo_rotation, 3))
            for eye in sorted(model.eyes)
        }

        def perturb(chain: Chain, prefix: str, shared: Mapping[int, str]) -> Chain:
            links = []
            for i, link in enumerate(chain.links):
                da, dd = length_error[shared.get(i, f"{prefix}/link{i}")]
                d_offset = sum(c * offset_error[j] for j, c in link.coupling.items())
                links.append(_perturbed_link(link, da, dd, d_offset))
            return replace(chain, links=tuple(links))

        torso = {0: "torso/link0", 1: "torso/link1"}
        # Eye link 6 carries half the baseline (d = ±0.034): one error for both eyes shifts
        # the calibrated pair without changing its baseline.
        neck = {**torso, **{i: f"head/link{i}" for i in range(2, 7)}}
        arms = {arm: perturb(c, f"{arm}_arm", torso) for arm, c in model.arms.items()}
        eyes = {eye: perturb(c, f"{eye}_eye", neck) for eye, c in model.eyes.items()}
        markers = {
            arm: tuple(float(x) for x in np.add(offset, marker_error[arm]))
            for arm, offset in model.marker_offset.items()
        }
        mounts = {eye: model.camera_mount[eye] @ mount_error[eye] for eye in model.camera_mount}
        return ICubModel(arms=arms, eyes=eyes, marker_offset=markers, camera_mount=mounts)


#: The stereo pair's vergence zero is part of its calibration: no offset error.
CALIBRATED_VERGENCE = "head/eyes_vergence"

#: Named discrepancies (see the module docstring for what they do to the hand).
PRESETS: dict[str, Discrepancy] = {
    "none": Discrepancy(),
    "small": Discrepancy(
        link_length=0.001,
        joint_offset=math.radians(0.3),
        marker_offset=0.001,
        camera_position=0.001,
        camera_rotation=math.radians(0.2),
        stereo_rotation=math.radians(0.02),
    ),
    "real-robot": Discrepancy(
        link_length=0.003,
        joint_offset=math.radians(1.5),
        marker_offset=0.003,
        camera_position=0.002,
        camera_rotation=math.radians(0.5),
        stereo_rotation=math.radians(0.05),
    ),
}

_HUMAN_UNITS: dict[str, tuple[str, float]] = {
    "link_length_mm": ("link_length", 1e-3),
    "joint_offset_deg": ("joint_offset", math.pi / 180.0),
    "marker_offset_mm": ("marker_offset", 1e-3),
    "camera_position_mm": ("camera_position", 1e-3),
    "camera_rotation_deg": ("camera_rotation", math.pi / 180.0),
    "stereo_rotation_deg": ("stereo_rotation", math.pi / 180.0),
    "seed": ("seed", 1.0),
}


def preset(name: str) -> Discrepancy:
    if name not in PRESETS:
        raise ValueError(f"discrepancy preset {name!r}: expected one of {', '.join(PRESETS)}")
    return PRESETS[name]


def load(spec: str, seed: int | None = None) -> Discrepancy:
    """A preset name or a TOML file (keys of :meth:`Discrepancy.from_human`); ``seed`` wins."""
    if spec in PRESETS:
        found = PRESETS[spec]
    elif spec.endswith(".toml"):
        path = Path(spec)
        try:
            with path.open("rb") as f:
                data = tomllib.load(f)
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ValueError(f"discrepancy file {spec}: {exc}") from None
        found = Discrepancy.from_human(data.get("discrepancy", data), str(path))
    else:
        raise ValueError(
            f"--discrepancy {spec!r}: expected a preset ({', '.join(PRESETS)}) or a .toml file"
        )
    return found if seed is None else replace(found, seed=seed)


def _chains(model: ICubModel) -> dict[str, Chain]:
    return {
        **{f"{a}_arm": c for a, c in model.arms.items()},
        **{f"{e}_eye": c for e, c in model.eyes.items()},
    }


def _length_keys(model: ICubModel) -> list[str]:
    keys = {"torso/link0", "torso/link1", *(f"head/link{i}" for i in range(2, 7))}
    for name, chain in _chains(model).items():
        first = 2 if name.endswith("_arm") else 7
        keys.update(f"{name}/link{i}" for i in range(first, len(chain.links)))
    return sorted(keys)


def _perturbed_link(link: DHLink, da: float, dd: float, d_offset: float) -> DHLink:
    return replace(
        link,
        a=link.a + da if link.a != 0.0 else 0.0,
        d=link.d + dd if link.d != 0.0 else 0.0,
        offset=link.offset + d_offset,
    )


def _rigid(translation: np.ndarray, rotation_vector: np.ndarray) -> np.ndarray:
    """4×4 transform of a translation and a rotation exp([ω]ₓ) (Rodrigues' formula)."""
    out = np.eye(4)
    angle = float(np.linalg.norm(rotation_vector))
    if angle > 0.0:
        k = rotation_vector / angle
        kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        out[:3, :3] = np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * kx @ kx
    out[:3, 3] = translation
    return out


def hand_error(discrepancy: Discrepancy, samples: int = 500, seed: int = 1) -> tuple[float, float]:
    """Median and 95th percentile (m) of |marker_true − marker_nominal| for the right hand
    over uniformly random torso and right-arm poses within the joint limits."""
    nominal = nominal_model()
    true = discrepancy.apply(nominal)
    chain = nominal.arms["right"]
    rng = np.random.default_rng(seed)
    errors = []
    for _ in range(samples):
        q = {link.name: rng.uniform(link.min_angle, link.max_angle) for link in chain.links}
        errors.append(
            np.linalg.norm(true.marker_position("right", q) - nominal.marker_position("right", q))
        )
    return float(np.median(errors)), float(np.percentile(errors, 95))


def main(argv: list[str] | None = None) -> int:
    """Print the hand error of each preset (the figures of the module docstring)."""
    parser = argparse.ArgumentParser(prog="python -m robot_sim.discrepancy")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    for name, d in PRESETS.items():
        median, p95 = hand_error(replace(d, seed=args.seed))
        print(f"{name:>10}: hand error median {median * 1e3:5.1f} mm, p95 {p95 * 1e3:5.1f} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
