"""A complete description of one physical robot (a *plant*) that may differ from the controller's model,
and the uncertainty set such plants are drawn from.

What a :class:`PlantDescription` holds (SI units, radians; physical joint names of config/robot.yaml):

- ``robot``: the plant's rigid-body parameters, a :class:`~fivebar_ros.model.robot.RobotParams` in
  config/robot.yaml's format (masses, inertias, COM along and across each link, link lengths);
- ``torque_gain``: per actuated joint, the ratio applied / commanded torque (the motor's torque
  constant error); 1 = exact;
- ``friction``: per loop joint, passive ones included, a :class:`JointFriction` (Coulomb N m,
  viscous N m s/rad) opposing the joint's relative rate;
- ``encoder_offset``: per encoder joint, the zero offset (rad): reading = true angle + offset;
- ``gyro_bias`` (rad/s) and ``gyro_scale`` (1): gyro reading = scale * true rate + bias;
- ``gyro_noise_density`` (rad/s/sqrt(Hz)) and ``encoder_counts`` (per turn): the sensor noise;
  ``None`` = the runner's own setting;
- ``mu``: the floor's Coulomb friction coefficient at the pivot; ``None`` = the runner's own setting;
- ``sensor_latency`` and ``command_latency`` (s): the age of a measurement when the controller reads
  it, and the delay from a command to the torque on the joint; ``latency_jitter`` (s): each delay is
  lengthened by a uniform draw in [0, jitter] per sample (0 = constant delays);
- ``source``: where it came from (the uncertainty file, set, seed and sample index), for re-runs.

An :class:`UncertaintySet` (config/uncertainty.yaml, :meth:`UncertaintySet.from_yaml`) is a box of
such errors about the nominal robot; :meth:`UncertaintySet.sample` draws sample k of seed s from its
own generator (``numpy.random.default_rng([seed, k])``), so any one sample is reproducible on its own,
whatever else was drawn. A sample is written to and read from a directory
(:func:`write_plant_dir`, :meth:`PlantDescription.from_dir`): ``robot.yaml`` (robot.yaml format) and
``plant.yaml`` (the actuator, joint, sensor, floor and latency errors); whatever either file leaves
out is nominal (an absent robot.yaml is the nominal robot).

Stable API (other modules and the mock driver's ``plant_config`` parameter use it):
:class:`PlantDescription` (its fields, :meth:`~PlantDescription.nominal`, :meth:`~PlantDescription.from_dir`,
:meth:`~PlantDescription.is_nominal`, :meth:`~PlantDescription.robot_model`, :meth:`~PlantDescription.gains`,
:meth:`~PlantDescription.offsets`), :class:`JointFriction`, :class:`UncertaintySet`
(:meth:`~UncertaintySet.from_yaml`, :meth:`~UncertaintySet.sample`, :meth:`~UncertaintySet.sample_values`,
:attr:`~UncertaintySet.dimensions`), :func:`write_plant_dir`, :func:`robot_to_dict`.

This module imports only the base and the model layer (Pinocchio only in
:meth:`PlantDescription.robot_model`; no ROS).
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from fivebar_ros.errors import ConfigError
from fivebar_ros.model.robot import LinkParams, RobotParams, finite_number
from fivebar_ros.resources import config_dir

if TYPE_CHECKING:
    from fivebar_ros.model.dynamics import RobotModel

#: rad/s, the rate scale of the smoothed Coulomb friction ``coulomb * tanh(w / COULOMB_SMOOTHING)``:
#: a sign function is infinitely stiff at w = 0 and makes a fixed-step integrator chatter; with
#: 0.05 rad/s (3 deg/s) the friction of the set (<= 0.15 N m) has a slope <= 3 N m s/rad at rest,
#: stable at the plants' 1 ms and 0.25 ms steps, and is fully developed at the rates of a roll (> 1 rad/s)
COULOMB_SMOOTHING = 0.05

#: the file names inside a plant directory
ROBOT_FILE = "robot.yaml"
PLANT_FILE = "plant.yaml"


@dataclass(frozen=True)
class JointFriction:
    """Friction torque of one joint on its relative rate w (rad/s): ``-(coulomb sign(w) + viscous w)``.

    ``coulomb`` N m, ``viscous`` N m s/rad, both >= 0.
    """

    coulomb: float = 0.0
    viscous: float = 0.0

    def torque(self, rate: float, eps: float | None = None) -> float:
        """The friction torque (N m) at relative rate ``rate`` (rad/s); the Coulomb part is smoothed
        as ``coulomb * tanh(rate / eps)`` (``eps`` rad/s, default :data:`COULOMB_SMOOTHING`) so that
        an integrator sees a continuous force and a joint at rest feels none."""
        e = COULOMB_SMOOTHING if eps is None else eps
        return -(self.coulomb * math.tanh(rate / e) + self.viscous * rate)

    @property
    def is_zero(self) -> bool:
        """True when the joint has no friction."""
        return self.coulomb == 0.0 and self.viscous == 0.0


@dataclass(frozen=True)
class PlantDescription:
    """One complete plant: the robot's parameters and its actuator, joint, sensor, floor and latency
    errors (see the module docstring for every field's meaning and unit). Build with :meth:`nominal`,
    :meth:`from_dir` or :meth:`UncertaintySet.sample`; :meth:`validate` checks every value."""

    robot: RobotParams
    torque_gain: Mapping[str, float] = field(default_factory=dict)
    friction: Mapping[str, JointFriction] = field(default_factory=dict)
    encoder_offset: Mapping[str, float] = field(default_factory=dict)
    gyro_bias: float = 0.0
    gyro_scale: float = 1.0
    gyro_noise_density: float | None = None
    encoder_counts: int | None = None
    mu: float | None = None
    sensor_latency: float = 0.0
    command_latency: float = 0.0
    latency_jitter: float = 0.0
    source: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def nominal(cls, robot: RobotParams | None = None) -> PlantDescription:
        """The exact robot (default: config/robot.yaml) with no actuator, joint, sensor or latency error."""
        return cls(robot if robot is not None else RobotParams.from_yaml()).validate()

    # -- per-joint views (missing entries are nominal) --------------------------------------
    def gain(self, joint: str) -> float:
        """Torque gain of actuated ``joint`` (1 when not given)."""
        return float(self.torque_gain.get(joint, 1.0))

    def gains(self) -> np.ndarray:
        """Torque gains in ``robot.actuated_joints`` order (2,)."""
        return np.array([self.gain(j) for j in self.robot.actuated_joints])

    def joint_friction(self, joint: str) -> JointFriction:
        """Friction of loop ``joint`` (none when not given)."""
        return self.friction.get(joint, JointFriction())

    def offset(self, joint: str) -> float:
        """Encoder zero offset of ``joint`` (rad, 0 when not given)."""
        return float(self.encoder_offset.get(joint, 0.0))

    def offsets(self) -> np.ndarray:
        """Encoder zero offsets in ``robot.encoder_joints`` order (4,), rad."""
        return np.array([self.offset(j) for j in self.robot.encoder_joints])

    @property
    def has_friction(self) -> bool:
        """True when some joint has friction."""
        return any(not f.is_zero for f in self.friction.values())

    def is_nominal(self, robot: RobotParams | None = None) -> bool:
        """True when this plant equals ``robot`` (default: config/robot.yaml) with no other error
        (``mu``, the noise settings and ``source`` are not errors and are not compared)."""
        ref = robot if robot is not None else RobotParams.from_yaml()
        return bool(self.robot == ref and np.all(self.gains() == 1.0) and not self.has_friction
                    and np.all(self.offsets() == 0.0) and self.gyro_bias == 0.0 and self.gyro_scale == 1.0
                    and self.sensor_latency == 0.0 and self.command_latency == 0.0
                    and self.latency_jitter == 0.0)

    def robot_model(self, cases_path: str | Path | None = None) -> RobotModel:
        """The plant's rigid-body model: a :class:`~fivebar_ros.model.dynamics.RobotModel` of
        :attr:`robot` with the contact cases of ``cases_path`` (default config/cases.yaml), the link
        geometry taken from :attr:`robot` (not from the URDF, which describes the nominal robot).
        Imports Pinocchio (lazily: the rest of this module does not need it)."""
        from fivebar_ros.model.cases import load_cases
        from fivebar_ros.model.dynamics import RobotModel

        return RobotModel(self.robot, load_cases(self.robot, cases_path))

    # -- checks ------------------------------------------------------------------------------
    def validate(self, where: str = "plant") -> PlantDescription:
        """Return self, or raise :class:`ConfigError` naming the wrong value."""
        r = self.robot
        _known(self.torque_gain, r.actuated_joints, f"{where}: motors")
        _known(self.friction, r.loop_joints, f"{where}: joints")
        _known(self.encoder_offset, r.encoder_joints, f"{where}: encoders")
        for j, g in self.torque_gain.items():
            _check(g, f"{where}: motors.{j}.torque_gain", lo=0.0, lo_open=True)
        for j, f in self.friction.items():
            _check(f.coulomb, f"{where}: joints.{j}.coulomb", lo=0.0)
            _check(f.viscous, f"{where}: joints.{j}.viscous", lo=0.0)
        for j, o in self.encoder_offset.items():
            _check(o, f"{where}: encoders.{j}.zero_offset", lo=-math.pi, hi=math.pi)
        _check(self.gyro_bias, f"{where}: gyro.bias")
        _check(self.gyro_scale, f"{where}: gyro.scale", lo=0.0, lo_open=True)
        if self.gyro_noise_density is not None:
            _check(self.gyro_noise_density, f"{where}: gyro.noise_density", lo=0.0)
        if self.encoder_counts is not None and (not isinstance(self.encoder_counts, int)
                                                or isinstance(self.encoder_counts, bool) or self.encoder_counts < 0):
            raise ConfigError(f"{where}: encoder_counts={self.encoder_counts!r} must be an integer >= 0")
        if self.mu is not None:
            _check(self.mu, f"{where}: floor.mu", lo=0.0, lo_open=True)
        for name in ("sensor_latency", "command_latency", "latency_jitter"):
            _check(getattr(self, name), f"{where}: latency.{name.split('_')[0]}", lo=0.0, hi=1.0)
        return self

    # -- files -------------------------------------------------------------------------------
    @classmethod
    def from_dir(cls, path: str | Path, nominal_robot: RobotParams | None = None) -> PlantDescription:
        """Read a plant directory (``robot.yaml`` and ``plant.yaml``, either may be absent: nominal).

        ``nominal_robot`` (default config/robot.yaml) stands in for an absent robot.yaml.
        :class:`ConfigError` names the file and the wrong value.
        """
        d = Path(path)
        if not d.is_dir():
            raise ConfigError(f"plant directory {str(d)!r} does not exist or is not a directory")
        robot_path = d / ROBOT_FILE
        if robot_path.exists():
            robot = RobotParams.from_yaml(robot_path)
        else:
            robot = nominal_robot if nominal_robot is not None else RobotParams.from_yaml()
        plant_path = d / PLANT_FILE
        raw: Any = {}
        if plant_path.exists():
            raw = _read_yaml(plant_path)
        return plant_from_dict(robot, raw, str(plant_path))

    def to_dict(self) -> dict[str, Any]:
        """The plant.yaml mapping (everything but the robot; nominal entries left out)."""
        out: dict[str, Any] = {}
        if self.source:
            out["source"] = dict(self.source)
        motors = {j: {"torque_gain": float(g)} for j, g in self.torque_gain.items() if g != 1.0}
        joints = {j: {"coulomb": float(f.coulomb), "viscous": float(f.viscous)}
                  for j, f in self.friction.items() if not f.is_zero}
        encoders = {j: {"zero_offset": float(o)} for j, o in self.encoder_offset.items() if o != 0.0}
        gyro: dict[str, float] = {}
        if self.gyro_bias != 0.0:
            gyro["bias"] = float(self.gyro_bias)
        if self.gyro_scale != 1.0:
            gyro["scale"] = float(self.gyro_scale)
        if self.gyro_noise_density is not None:
            gyro["noise_density"] = float(self.gyro_noise_density)
        latency = {k: float(v) for k, v in (("sensor", self.sensor_latency), ("command", self.command_latency),
                                            ("jitter", self.latency_jitter)) if v != 0.0}
        for key, value in (("motors", motors), ("joints", joints), ("encoders", encoders), ("gyro", gyro),
                           ("latency", latency)):
            if value:
                out[key] = value
        if self.encoder_counts is not None:
            out["encoder_counts"] = int(self.encoder_counts)
        if self.mu is not None:
            out["floor"] = {"mu": float(self.mu)}
        return out


def plant_from_dict(robot: RobotParams, raw: Any, source: str = "<plant>") -> PlantDescription:
    """A :class:`PlantDescription` of ``robot`` with the errors of a parsed plant.yaml mapping ``raw``
    (``None`` or ``{}``: none); :class:`ConfigError` names an unknown key or a wrong value."""
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: expected a mapping, got {type(raw).__name__}")
    _keys(raw, {"source", "motors", "joints", "encoders", "gyro", "encoder_counts", "floor", "latency"}, source)
    motors = _section(raw, "motors", source)
    joints = _section(raw, "joints", source)
    encoders = _section(raw, "encoders", source)
    gyro = _entry(raw.get("gyro"), {"bias", "scale", "noise_density"}, f"{source}: gyro")
    floor = _entry(raw.get("floor"), {"mu"}, f"{source}: floor")
    latency = _entry(raw.get("latency"), {"sensor", "command", "jitter"}, f"{source}: latency")
    gains = {j: finite_number(_entry(e, {"torque_gain"}, f"{source}: motors.{j}").get("torque_gain", 1.0),
                     f"{source}: motors.{j}.torque_gain") for j, e in motors.items()}
    friction = {}
    for j, e in joints.items():
        e = _entry(e, {"coulomb", "viscous"}, f"{source}: joints.{j}")
        friction[j] = JointFriction(finite_number(e.get("coulomb", 0.0), f"{source}: joints.{j}.coulomb"),
                                    finite_number(e.get("viscous", 0.0), f"{source}: joints.{j}.viscous"))
    offsets = {j: finite_number(_entry(e, {"zero_offset"}, f"{source}: encoders.{j}").get("zero_offset", 0.0),
                       f"{source}: encoders.{j}.zero_offset") for j, e in encoders.items()}
    counts = raw.get("encoder_counts")
    src = raw.get("source", {})
    if not isinstance(src, dict):
        raise ConfigError(f"{source}: source={src!r} must be a mapping")
    noise = gyro.get("noise_density")
    mu = floor.get("mu")
    return PlantDescription(
        robot=robot, torque_gain=gains, friction=friction, encoder_offset=offsets,
        gyro_bias=finite_number(gyro.get("bias", 0.0), f"{source}: gyro.bias"),
        gyro_scale=finite_number(gyro.get("scale", 1.0), f"{source}: gyro.scale"),
        gyro_noise_density=None if noise is None else finite_number(noise, f"{source}: gyro.noise_density"),
        encoder_counts=counts, mu=None if mu is None else finite_number(mu, f"{source}: floor.mu"),
        sensor_latency=finite_number(latency.get("sensor", 0.0), f"{source}: latency.sensor"),
        command_latency=finite_number(latency.get("command", 0.0), f"{source}: latency.command"),
        latency_jitter=finite_number(latency.get("jitter", 0.0), f"{source}: latency.jitter"),
        source=src,
    ).validate(source)


def robot_to_dict(robot: RobotParams) -> dict[str, Any]:
    """``robot`` as a config/robot.yaml mapping (floats at full precision; ``com_offset`` only if != 0)."""
    links: dict[str, Any] = {}
    for name in robot.loop_links:
        lp = robot.links[name]
        entry: dict[str, Any] = {"paper_label": lp.paper_label, "length": float(lp.length), "mass": float(lp.mass),
                                 "com_from": lp.com_from, "com_distance": float(lp.com_distance),
                                 "inertia": float(lp.inertia)}
        if lp.com_offset != 0.0:
            entry["com_offset"] = float(lp.com_offset)
        links[name] = entry
    return {"gravity": float(robot.gravity), "links": links,
            "loop": {"joints": list(robot.loop_joints), "links": list(robot.loop_links)},
            "actuated_joints": list(robot.actuated_joints), "encoder_joints": list(robot.encoder_joints),
            "gyro_link": robot.gyro_link}


def write_plant_dir(plant: PlantDescription, path: str | Path) -> Path:
    """Write ``plant`` as ``path``/robot.yaml and ``path``/plant.yaml (creating ``path``); returns ``path``.

    The plant is validated and both files are rendered before anything is written, and each file is
    replaced atomically (a temporary file renamed), so a bad plant writes nothing and a reader never
    sees half a file. Reading the directory back gives an equal plant (floats are written with
    Python's shortest round-trip repr).
    """
    plant.validate()
    d = Path(path)
    if d.exists() and not d.is_dir():
        raise ConfigError(f"plant directory {str(d)!r} exists and is not a directory")
    robot_text = ("# The plant's rigid-body parameters (config/robot.yaml format, SI units).\n"
                  + yaml.safe_dump(robot_to_dict(plant.robot), sort_keys=False))
    plant_text = ("# The plant's actuator, joint, sensor, floor and latency errors (SI, rad); entries left\n"
                  "# out are nominal. Read by fivebar_ros.model.plant_description.PlantDescription.from_dir.\n"
                  + yaml.safe_dump(plant.to_dict(), sort_keys=False))
    RobotParams.from_dict(yaml.safe_load(robot_text), source="<rendered robot.yaml>")  # round-trips
    d.mkdir(parents=True, exist_ok=True)
    for name, text in ((ROBOT_FILE, robot_text), (PLANT_FILE, plant_text)):
        fd, tmp = tempfile.mkstemp(dir=d, prefix=f".{name}.")
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, d / name)
    return d


# -- the uncertainty set ----------------------------------------------------------------------

#: the kinds of a dimension: ``relative`` h (value = nominal * (1 + U(-h, h))), ``offset`` h
#: (value = nominal + U(-h, h)), ``range`` [lo, hi] (value = U(lo, hi), absolute)
KINDS = ("relative", "offset", "range")

#: per group of the set's file, the quantities it may hold and the kinds each accepts
_GROUPS: dict[str, dict[str, tuple[str, ...]]] = {
    "links": {"mass": ("relative",), "inertia": ("relative",), "com_along": ("offset",),
              "com_across": ("offset",), "length": ("offset", "relative")},
    "motors": {"torque_gain": ("range",)},
    "joints": {"coulomb": ("range",), "viscous": ("range",)},
    "encoders": {"zero_offset": ("range",)},
    "gyro": {"bias": ("range",), "scale": ("range",)},
    "floor": {"mu": ("range",)},
    "latency": {"sensor": ("range",), "command": ("range",)},
}
#: physical lower bounds of the drawn values (a doubled set clips here)
_LOWER = {"coulomb": 0.0, "viscous": 0.0, "sensor": 0.0, "command": 0.0}


@dataclass(frozen=True)
class Dimension:
    """One scalar of the set: ``name`` (``group.member.quantity`` or ``group.quantity``), its ``kind``
    (:data:`KINDS`) and ``bounds`` ((-h, h) for relative and offset, (lo, hi) for range)."""

    name: str
    kind: str
    bounds: tuple[float, float]

    def draw(self, rng: np.random.Generator) -> float:
        """One uniform draw in :attr:`bounds`."""
        lo, hi = self.bounds
        return float(rng.uniform(lo, hi)) if hi > lo else float(lo)


@dataclass(frozen=True)
class UncertaintySet:
    """A box of plant errors about a nominal robot (config/uncertainty.yaml, one named set of it).

    ``dimensions`` are drawn independently and uniformly, in their listed order, from the generator
    ``numpy.random.default_rng([seed, k])`` of sample k. ``fixed`` holds what is not drawn
    (``latency_jitter`` s, ``gyro_noise_density`` rad/s/sqrt(Hz), ``encoder_counts``).
    """

    name: str
    robot: RobotParams
    dimensions: tuple[Dimension, ...]
    fixed: Mapping[str, Any] = field(default_factory=dict)
    path: str = ""

    @classmethod
    def from_yaml(cls, path: str | Path | None = None, name: str = "realistic",
                  robot: RobotParams | None = None) -> UncertaintySet:
        """Set ``name`` of the uncertainty file ``path`` (default config/uncertainty.yaml) about
        ``robot`` (default config/robot.yaml); :class:`ConfigError` names the wrong entry."""
        p = Path(path) if path is not None else config_dir() / "uncertainty.yaml"
        raw = _read_yaml(p)
        if not isinstance(raw, dict) or not isinstance(raw.get("sets"), dict) or not raw["sets"]:
            raise ConfigError(f"{p}: expected a mapping with a non-empty 'sets' mapping")
        if name not in raw["sets"]:
            raise ConfigError(f"{p}: no set {name!r}; the file has {sorted(raw['sets'])}")
        base = robot if robot is not None else RobotParams.from_yaml()
        return cls.from_dict(raw["sets"][name], name=name, robot=base, source=f"{p}: sets.{name}", path=str(p))

    @classmethod
    def from_dict(cls, raw: Any, name: str, robot: RobotParams, source: str = "<set>", path: str = ""
                  ) -> UncertaintySet:
        """Build from one parsed set mapping (groups of :data:`_GROUPS`, plus ``fixed``)."""
        if not isinstance(raw, dict):
            raise ConfigError(f"{source}: expected a mapping, got {type(raw).__name__}")
        _keys(raw, set(_GROUPS) | {"fixed"}, source)
        members = {"links": robot.loop_links, "motors": robot.actuated_joints, "joints": robot.loop_joints,
                   "encoders": robot.encoder_joints}
        dims: list[Dimension] = []
        for group, quantities in _GROUPS.items():
            entries = _entry(raw.get(group), set(quantities), f"{source}: {group}")
            for quantity, kinds in quantities.items():
                if quantity not in entries:
                    continue
                kind, bounds = _bounds(entries[quantity], kinds, f"{source}: {group}.{quantity}")
                names = [f"{group}.{m}.{quantity}" for m in members[group]] if group in members \
                    else [f"{group}.{quantity}"]
                dims += [Dimension(n, kind, bounds) for n in names]
        fixed = _entry(raw.get("fixed"), {"latency_jitter", "gyro_noise_density", "encoder_counts"},
                       f"{source}: fixed")
        for key in ("latency_jitter", "gyro_noise_density"):
            if key in fixed:
                _check(finite_number(fixed[key], f"{source}: fixed.{key}"), f"{source}: fixed.{key}", lo=0.0)
        counts = fixed.get("encoder_counts")
        if counts is not None and (not isinstance(counts, int) or isinstance(counts, bool) or counts < 0):
            raise ConfigError(f"{source}: fixed.encoder_counts={counts!r} must be an integer >= 0")
        out = cls(name, robot, tuple(dims), dict(fixed), path)
        out.sample(0, 0)  # every bound applied to the nominal robot gives a valid plant
        for d in out.dimensions:  # the set's extreme corners too (a length or mass that reaches 0)
            for v in d.bounds:
                out._plant({d.name: v}, {})
        return out

    def sample_values(self, k: int, seed: int = 0) -> dict[str, float]:
        """The drawn value of every dimension in sample ``k`` of ``seed`` (the set's own units:
        relative fractions, metres, radians, ...), in :attr:`dimensions` order."""
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
            raise ConfigError(f"sample index k={k!r} must be an integer >= 0")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ConfigError(f"seed={seed!r} must be an integer >= 0")
        rng = np.random.default_rng([int(seed), int(k)])
        return {d.name: d.draw(rng) for d in self.dimensions}

    def sample(self, k: int, seed: int = 0) -> PlantDescription:
        """Plant ``k`` of ``seed`` (reproducible on its own: the generator is seeded by (seed, k))."""
        values = self.sample_values(k, seed)
        src = {"set": self.name, "seed": int(seed), "sample": int(k)}
        if self.path:
            src["file"] = self.path
        return self._plant(values, src)

    def _plant(self, values: Mapping[str, float], source: Mapping[str, Any]) -> PlantDescription:
        """The nominal robot with the drawn ``values`` applied (a dimension absent from ``values``
        keeps its nominal value)."""
        kinds = {d.name: d.kind for d in self.dimensions}
        links = {n: _perturb_link(lp, values, kinds) for n, lp in self.robot.links.items()}
        robot = replace(self.robot, links=links)
        where = f"{self.path or '<set>'}: sets.{self.name}"
        for lp in links.values():
            for attr in ("length", "mass", "inertia"):
                if not getattr(lp, attr) > 0.0:
                    raise ConfigError(f"{where}: links.{lp.name}.{attr} reaches {getattr(lp, attr)!r} "
                                      f"(must stay > 0): the set is too wide")
        r = self.robot

        def get(name: str, default: float) -> float:
            v = values.get(name)
            return default if v is None else max(v, _LOWER.get(name.rsplit(".", 1)[-1], -math.inf))

        friction = {j: JointFriction(get(f"joints.{j}.coulomb", 0.0), get(f"joints.{j}.viscous", 0.0))
                    for j in r.loop_joints}
        jitter, noise, counts = (self.fixed.get("latency_jitter", 0.0), self.fixed.get("gyro_noise_density"),
                                 self.fixed.get("encoder_counts"))
        return PlantDescription(
            robot=robot,
            torque_gain={j: get(f"motors.{j}.torque_gain", 1.0) for j in r.actuated_joints},
            friction={j: f for j, f in friction.items() if not f.is_zero},
            encoder_offset={j: get(f"encoders.{j}.zero_offset", 0.0) for j in r.encoder_joints},
            gyro_bias=get("gyro.bias", 0.0), gyro_scale=get("gyro.scale", 1.0),
            gyro_noise_density=None if noise is None else float(noise), encoder_counts=counts,
            mu=values.get("floor.mu"), sensor_latency=get("latency.sensor", 0.0),
            command_latency=get("latency.command", 0.0), latency_jitter=float(jitter), source=dict(source),
        ).validate(where)


def _perturb_link(lp: LinkParams, values: Mapping[str, float], kinds: Mapping[str, str]) -> LinkParams:
    """``lp`` with the link dimensions of ``values`` applied (``kinds``: relative scales, offset adds;
    a relative length scales the link, its COM distance and offset with it, as a link of the same shape)."""
    p = f"links.{lp.name}."
    dl = values.get(p + "length", 0.0)
    if kinds.get(p + "length") == "relative":
        s = 1.0 + dl
        lp = replace(lp, length=lp.length * s, com_distance=lp.com_distance * s, com_offset=lp.com_offset * s)
        dl = 0.0
    length = lp.length + dl
    return replace(lp, mass=lp.mass * (1.0 + values.get(p + "mass", 0.0)),
                   inertia=lp.inertia * (1.0 + values.get(p + "inertia", 0.0)),
                   com_distance=lp.com_distance + values.get(p + "com_along", 0.0),
                   com_offset=lp.com_offset + values.get(p + "com_across", 0.0), length=length)


# -- parsing helpers ----------------------------------------------------------------------------

def _read_yaml(path: Path) -> Any:
    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"cannot read {path}: {exc}") from exc


def _keys(raw: Mapping[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")


def _entry(raw: Any, allowed: set[str], where: str) -> dict[str, Any]:
    """A mapping with keys from ``allowed`` (``None``: empty)."""
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: expected a mapping, got {raw!r}")
    _keys(raw, allowed, where)
    return raw


def _section(raw: Mapping[str, Any], key: str, where: str) -> dict[str, Any]:
    value = raw.get(key)
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: {key} must be a mapping of joint names, got {value!r}")
    return value


def _check(value: Any, what: str, lo: float = -math.inf, hi: float = math.inf, lo_open: bool = False) -> None:
    v = finite_number(value, what)
    if v < lo or (lo_open and v == lo) or v > hi:
        raise ConfigError(f"{what}={value!r} must be {'>' if lo_open else '>='} {lo} and <= {hi}")


def _known(entries: Mapping[str, Any], names: tuple[str, ...], where: str) -> None:
    unknown = sorted(set(entries) - set(names))
    if unknown:
        raise ConfigError(f"{where}: unknown joint(s) {unknown}; the robot's are {list(names)}")


def _bounds(raw: Any, kinds: tuple[str, ...], where: str) -> tuple[str, tuple[float, float]]:
    """(kind, bounds) of one ``{kind: value}`` entry."""
    if not isinstance(raw, dict) or len(raw) != 1:
        raise ConfigError(f"{where}: expected one of {{{', '.join(f'{k}: ...' for k in kinds)}}}, got {raw!r}")
    ((kind, value),) = raw.items()
    if kind not in kinds:
        raise ConfigError(f"{where}: kind {kind!r} not allowed here; use {list(kinds)}")
    if kind == "range":
        if not isinstance(value, (list, tuple)) or len(value) != 2:
            raise ConfigError(f"{where}: range={value!r} must be [lo, hi]")
        lo, hi = finite_number(value[0], f"{where}.range[0]"), finite_number(value[1], f"{where}.range[1]")
        if lo > hi:
            raise ConfigError(f"{where}: range={value!r} has lo > hi")
        return kind, (lo, hi)
    h = finite_number(value, f"{where}.{kind}")
    if h < 0.0:
        raise ConfigError(f"{where}: {kind}={value!r} half-width must be >= 0")
    if kind == "relative" and h >= 1.0:
        raise ConfigError(f"{where}: relative={value!r} must be < 1 (the value would reach 0)")
    return kind, (-h, h)


def read_actuators(path: str | Path, actuated: tuple[str, ...], loop: tuple[str, ...]
                   ) -> tuple[tuple[float, float], tuple[tuple[str, float, float], ...]]:
    """The motor torque gains (``actuated`` order) and the joints' (joint, Coulomb N m, viscous N m s/rad)
    of an actuators file as fivebar-identify writes it; :class:`ConfigError` names a missing or bad entry."""
    where = str(path)
    try:
        doc = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"{where}: cannot read the actuators file: {exc}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("torque_gain"), dict):
        raise ConfigError(f"{where}: expected fivebar-identify's actuators.yaml (torque_gain and friction mappings)")

    def number(entry: Any, key: str, name: str) -> float:
        v = entry.get(key) if isinstance(entry, dict) else None
        if not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(f"{where}: {name}.{key}={v!r} must be a finite number")
        return float(v)

    gains = tuple(number(doc["torque_gain"].get(j), "gain", f"torque_gain.{j}") for j in actuated)
    friction_doc = doc.get("friction") or {}
    if not isinstance(friction_doc, dict):
        raise ConfigError(f"{where}: friction must be a mapping of joints, got {friction_doc!r:.60}")
    unknown = sorted(set(friction_doc) - set(loop))
    if unknown:
        raise ConfigError(f"{where}: friction of unknown joints {unknown}; the loop's are {list(loop)}")
    friction = tuple((j, number(friction_doc[j], "coulomb", f"friction.{j}"),
                      number(friction_doc[j], "viscous", f"friction.{j}")) for j in loop if j in friction_doc)
    return (gains[0], gains[1]), friction
