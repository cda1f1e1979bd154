"""The plans file (config/plans.yaml): the controller settings per contact case made offline by
``fivebar-plan`` (fivebar_ros.planning.planner), the limits they were made for, and their loading and
validation for the offline simulator, the multi-step runner and the controller node.

The format lives here, beside the control law it parametrises, so that the controller (and its
supervisor) can load a plan without importing the planner and its simulator.
"""

from __future__ import annotations

import copy
import hashlib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from fivebar_ros.control.law import DEFAULT_COND_LIMIT, ControlParams
from fivebar_ros.control.tracking import Tracking
from fivebar_ros.errors import ConfigError
from fivebar_ros.resources import config_dir, safe_load

#: default plan settings: the runs the stored plans were made and checked with
DEFAULT_RATE_HZ = 1000.0
DEFAULT_DURATION = 3.0
DEFAULT_MU = 0.6
#: N m per actuator: the law's default (= config/devices.yaml's effort limit; test/test_parameters.py)
DEFAULT_TORQUE_LIMIT = ControlParams().torque_limit[0]
#: the plans file, relative to the config directory
PLANS_FILE = "plans.yaml"
#: the plan file format version
PLANS_VERSION = 1
#: relative tolerance when a stored plan's limits are compared with the flags
LIMIT_RTOL = 1e-9


@dataclass(frozen=True)
class Limits:
    """The limits a plan is made for (SI): friction coefficient, torque per actuator (N m), cond limit,
    and the simulation it is checked with (rate Hz, duration s)."""

    mu: float = DEFAULT_MU
    torque_limit: float = DEFAULT_TORQUE_LIMIT
    cond_limit: float = DEFAULT_COND_LIMIT
    rate_hz: float = DEFAULT_RATE_HZ
    duration: float = DEFAULT_DURATION
    #: the actuation the candidates are simulated with, as :class:`~fivebar_ros.sim.simulator.SimConfig`
    #: has it: each motor's applied / commanded torque, and (joint, Coulomb N m, viscous N m s/rad) per
    #: loop joint with friction. Default the ideal actuation of Table 1; a robot's identified values
    #: (``fivebar-plan --actuators``) make plans for that robot. Not part of the stored limits or of
    #: their comparison: a plan made for one robot's motors is a warm start for another's.
    torque_gain: tuple[float, float] = field(default=(1.0, 1.0), compare=False)
    joint_friction: tuple[tuple[str, float, float], ...] = field(default=(), compare=False)

    def validate(self) -> Limits:
        """Return self or raise :class:`ConfigError` naming the bad value."""
        for name in ("mu", "torque_limit", "rate_hz", "duration"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"{name}={v!r} must be a finite number > 0")
        if not (isinstance(self.cond_limit, (int, float)) and math.isfinite(self.cond_limit) and self.cond_limit > 1):
            raise ConfigError(f"cond_limit={self.cond_limit!r} must be a finite number > 1")
        if len(self.torque_gain) != 2 or not all(math.isfinite(g) and g > 0 for g in self.torque_gain):
            raise ConfigError(f"torque_gain={self.torque_gain!r} must be two finite numbers > 0")
        for entry in self.joint_friction:
            if len(entry) != 3 or not all(math.isfinite(v) and v >= 0 for v in entry[1:]):
                raise ConfigError(f"joint_friction entry {entry!r} must be (joint, coulomb >= 0, viscous >= 0)")
        return self

    def as_dict(self) -> dict[str, float]:
        """The limits as plain floats (for YAML)."""
        return {k: float(getattr(self, k)) for k in ("mu", "torque_limit", "cond_limit", "rate_hz", "duration")}


def params_to_dict(p: ControlParams) -> dict[str, Any]:
    """The plan's :class:`ControlParams` fields as plain YAML types (SI, rad)."""
    return {"strategy": p.strategy, "kappa": float(p.kappa), "kappa_phi_g": [float(v) for v in p.kappa_phi_g],
            "kappa_values": [float(v) for v in p.kappa_values], "kp": float(p.kp), "kd": float(p.kd),
            "theta_ref": [float(v) for v in p.theta_ref], "switch_phi_g": float(p.switch_phi_g),
            "switch_delay": float(p.switch_delay), "cog_joint": int(p.cog_joint), "cog_kp": float(p.cog_kp),
            "cog_kd": float(p.cog_kd), "cog_ref": float(p.cog_ref), "kappa_ramp": float(p.kappa_ramp),
            # a torque profile only where the plan has one (the law-setting plans stay as they were)
            **({"profile_t": [float(v) for v in p.profile_t],
                "profile_torque": [[float(a), float(b)] for a, b in p.profile_torque]} if p.profile_t else {})}


def default_plans_path() -> Path:
    """``plans.yaml`` of the config directory; the source tree's when an install has none yet."""
    path = config_dir() / PLANS_FILE
    if path.is_file():
        return path
    source = Path(__file__).resolve().parents[2] / "config" / PLANS_FILE
    return source if source.is_file() else path


#: the last parsed plans file, by its content's digest: one load of settings reads the file once per
#: case; the bytes are read every time (a millisecond), so a changed file is always parsed again
_DOCS: dict[bytes, Any] = {}


def load_document(path: str | Path) -> Any:
    """The parsed plans file (a private copy: callers may change it); :class:`ConfigError` when it
    cannot be read or is not YAML."""
    path = Path(path)
    try:
        data = path.read_bytes()
        key = hashlib.blake2b(data, digest_size=20).digest()
        if key not in _DOCS:
            # libyaml's safe loader where present: the stored feedback makes the file large
            doc = safe_load(data.decode("utf-8"))
            _DOCS.clear()
            _DOCS[key] = doc
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read plans file {path}: {exc}") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"plans file {path} is not valid YAML: {exc}") from exc
    return copy.deepcopy(_DOCS[key])


def read_plans(path: str | Path) -> dict[str, Any]:
    """The ``plans`` mapping of a plans file; :class:`ConfigError` on a missing or malformed file."""
    path = Path(path)
    raw = load_document(path)
    if not isinstance(raw, dict) or not isinstance(raw.get("plans"), dict):
        raise ConfigError(f"plans file {path}: expected a mapping with a 'plans' mapping, got {raw!r:.80}")
    if raw.get("version") != PLANS_VERSION:
        raise ConfigError(f"plans file {path}: version={raw.get('version')!r}, expected {PLANS_VERSION}")
    return raw["plans"]


def _float_tuple(name: str, value: Any, n: int | None = None) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or (n is not None and len(value) != n):
        raise ConfigError(f"{name}={value!r} must be a list of {n if n is not None else 'some'} numbers")
    try:
        return tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}={value!r} must be a list of numbers") from None


def params_from_dict(d: Any, where: str = "plan") -> ControlParams:
    """A stored ``params`` mapping -> validated :class:`ControlParams` (unknown keys are errors)."""
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: params={d!r} must be a mapping")
    known = {"strategy", "kappa", "kappa_phi_g", "kappa_values", "kp", "kd", "theta_ref", "switch_phi_g",
             "switch_delay", "cog_joint", "cog_kp", "cog_kd", "cog_ref", "kappa_ramp", "profile_t", "profile_torque"}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ConfigError(f"{where}: unknown params {unknown}")
    kw: dict[str, Any] = {}
    for k, v in d.items():
        if k == "strategy":
            kw[k] = str(v)
        elif k == "cog_joint":
            if isinstance(v, bool) or not isinstance(v, int):
                raise ConfigError(f"{where}: cog_joint={v!r} must be an integer 1..4")
            kw[k] = v
        elif k == "theta_ref":
            kw[k] = _float_tuple(f"{where}: theta_ref", v, 4)
        elif k in ("kappa_phi_g", "kappa_values", "profile_t"):
            kw[k] = _float_tuple(f"{where}: {k}", v)
        elif k == "profile_torque":
            if not isinstance(v, (list, tuple)):
                raise ConfigError(f"{where}: profile_torque={v!r} must be a list of [left, right] torques (N m)")
            kw[k] = tuple(_float_tuple(f"{where}: profile_torque entry", pair, 2) for pair in v)
        else:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ConfigError(f"{where}: {k}={v!r} must be a number")
            kw[k] = float(v)
    try:
        return ControlParams(**kw).validate()
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def check_limits(stored: Any, limits: Limits, where: str) -> None:
    """:class:`ConfigError` unless the plan was made for ``limits`` (mu, torque, cond limit, rate).

    The duration is not compared: a plan is the same for any run long enough to reach its landing.
    """
    if not isinstance(stored, dict):
        raise ConfigError(f"{where}: limits={stored!r} must be a mapping")
    for name in ("mu", "torque_limit", "cond_limit", "rate_hz"):
        want = float(getattr(limits, name))
        have = stored.get(name)
        if isinstance(have, bool) or not isinstance(have, (int, float)):
            raise ConfigError(f"{where}: limits.{name}={have!r} is missing or not a number")
        if not math.isclose(float(have), want, rel_tol=LIMIT_RTOL):
            raise ConfigError(f"{where}: made for {name}={have!r}, asked for {name}={want!r}; "
                              f"run fivebar-plan for these limits")


#: the key of a plan entry's (or a sequence step's) feedback along the plan (control.tracking)
TRACKING_KEY = "tracking"


def tracking_of(entry: dict[str, Any], where: str) -> Tracking | None:
    """The stored feedback of a plan entry (:class:`~fivebar_ros.control.tracking.Tracking`, validated),
    or None when the entry has none."""
    raw = entry.get(TRACKING_KEY)
    return None if raw is None else Tracking.from_dict(raw, where)


def _with_tracking(params: ControlParams, entry: dict[str, Any], where: str, tracking: bool) -> ControlParams:
    """``params`` with the entry's stored feedback when ``tracking`` asks for it (and it has one)."""
    if not tracking:
        return params
    tr = tracking_of(entry, where)
    return params if tr is None else params.with_(tracking_gains=tr)


def load_plan(path: str | Path | None, case: str, limits: Limits | None = None, *,
              allow_infeasible: bool = False, tracking: bool = False) -> ControlParams:
    """The stored plan of ``case`` as validated :class:`ControlParams`.

    ``tracking``: with the feedback along the plan stored in the entry (``tracking``, made by
    ``python -m fivebar_ros.planning.tracking_eval design``), if it has one; off (the default), the
    plan's law alone.

    ``limits``: the limits the run will use; the plan must have been made for them (else
    :class:`ConfigError` naming the mismatch). A plan stored as infeasible (the planner's best
    candidate, kept as evidence) is refused unless ``allow_infeasible``. The torque and cond limits
    of the returned params are the plan's.
    """
    path = Path(path) if path is not None else default_plans_path()
    plans = read_plans(path)
    if case not in plans:
        raise ConfigError(f"plans file {path} has no plan for case {case!r} (it has {sorted(plans)})")
    entry = plans[case]
    where = f"{path}: case {case}"
    if not isinstance(entry, dict):
        raise ConfigError(f"{where}: entry {entry!r:.80} must be a mapping")
    stored = entry.get("limits")
    if limits is not None:
        check_limits(stored, limits, where)
    feasible = entry.get("feasible")
    if not isinstance(feasible, bool):
        raise ConfigError(f"{where}: feasible={feasible!r} must be true or false")
    if not feasible and not allow_infeasible:
        evidence = entry.get("evidence", {})
        raise ConfigError(f"{where}: stored as infeasible (binding constraint "
                          f"{evidence.get('binding', '?')!r}, best violation {evidence.get('best_violation', '?')})")
    params = params_from_dict(entry.get("params"), where)
    if isinstance(stored, dict):
        try:
            t = float(stored["torque_limit"])
            c = float(stored["cond_limit"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"{where}: limits={stored!r} lack torque_limit/cond_limit") from exc
        params = params.with_(torque_limit=(t, t), cond_limit=c)
    return _with_tracking(params, entry, where, tracking)


# -- per-step plans of a multi-step sequence ---------------------------------------------------------
#: rad, rad/s: a step's actual start differs from the start its plan was made for by more than this
#: (largest absolute difference over q and qd): the plan runs off its design point (the runner says so)
START_TOL = 1e-6
#: the key of the sequences mapping in the plans file (optional; files without it are version 1 too)
SEQUENCES_KEY = "sequences"


@dataclass(frozen=True)
class StepStart:
    """The state a step of a multi-step sequence starts from: its contact case, the state in that
    case's model coordinates (q rad, qd rad/s), whether it starts lying on its floor link (after a
    ``rest`` landing: the step begins with the rest phase) or from a ``release`` landing (it may hop,
    fivebar_ros.sim.multistep), and the global time (s) of the sequence."""

    case: str
    q: tuple[float, ...]
    qd: tuple[float, ...]
    resting: bool = False
    t: float = 0.0
    released: bool = False

    def as_dict(self) -> dict[str, Any]:
        """Plain YAML types (SI)."""
        return {"case": self.case, "q": [float(v) for v in self.q], "qd": [float(v) for v in self.qd],
                "resting": bool(self.resting), "released": bool(self.released), "t": float(self.t)}

    @classmethod
    def from_dict(cls, d: Any, where: str = "start") -> StepStart:
        """A stored ``start`` mapping -> :class:`StepStart`; :class:`ConfigError` naming the bad value."""
        if not isinstance(d, dict):
            raise ConfigError(f"{where}: start={d!r:.80} must be a mapping")
        case, resting, t = d.get("case"), d.get("resting", False), d.get("t", 0.0)
        released = d.get("released", False)
        if not isinstance(released, bool) or (released and resting):
            raise ConfigError(f"{where}: start.released={released!r} must be true or false, and not with resting")
        if not isinstance(case, str) or not case:
            raise ConfigError(f"{where}: start.case={case!r} must be a case name")
        if not isinstance(resting, bool):
            raise ConfigError(f"{where}: start.resting={resting!r} must be true or false")
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
            raise ConfigError(f"{where}: start.t={t!r} must be a finite number (s)")
        q = _float_tuple(f"{where}: start.q", d.get("q"), 5)
        qd = _float_tuple(f"{where}: start.qd", d.get("qd"), 5)
        if not all(math.isfinite(v) for v in q + qd):
            raise ConfigError(f"{where}: start q={list(q)!r} qd={list(qd)!r} must be finite")
        return cls(case=case, q=q, qd=qd, resting=resting, t=float(t), released=released)

    def distance(self, case: str, q: Any, qd: Any, resting: bool) -> float:
        """Largest |difference| (rad, rad/s) between this start and an actual one; inf if the case or
        the resting flag differ."""
        if case != self.case or bool(resting) != self.resting:
            return math.inf
        a = [float(v) for v in q] + [float(v) for v in qd]
        b = list(self.q) + list(self.qd)
        if len(a) != len(b):
            return math.inf
        return max(abs(x - y) for x, y in zip(a, b, strict=True))


@dataclass(frozen=True)
class StepPlan:
    """One stored step of a sequence: its number (1-based), case, the start it was made for, whether
    it is feasible, and the law's settings (torque and cond limits the plan's)."""

    step: int
    case: str
    start: StepStart
    feasible: bool
    params: ControlParams


def read_sequences(path: str | Path) -> dict[str, Any]:
    """The ``sequences`` mapping of a plans file (first case -> sequence entry); {} if it has none."""
    path = Path(path)
    raw = load_document(path)
    read_plans(path)  # the version and the per-case plans are checked as always
    seqs = raw.get(SEQUENCES_KEY, {}) if isinstance(raw, dict) else {}
    if seqs is None:
        return {}
    if not isinstance(seqs, dict):
        raise ConfigError(f"plans file {path}: {SEQUENCES_KEY}={seqs!r:.80} must be a mapping")
    return seqs


def load_step_plans(path: str | Path | None, first_case: str, limits: Limits | None = None, *,
                    allow_infeasible: bool = False, tracking: bool = False) -> list[StepPlan]:
    """The stored per-step plans of the sequence that starts in ``first_case`` from the Sec. 4.1 start
    (``fivebar-plan --steps N``), in step order, up to the first infeasible one (included only if
    ``allow_infeasible``). [] if the file has no such sequence. ``limits`` and ``tracking`` as for
    :func:`load_plan`."""
    path = Path(path) if path is not None else default_plans_path()
    seq = read_sequences(path).get(first_case)
    if seq is None:
        return []
    where = f"{path}: sequence {first_case}"
    if not isinstance(seq, dict) or not isinstance(seq.get("steps"), list):
        raise ConfigError(f"{where}: expected a mapping with a 'steps' list, got {seq!r:.80}")
    stored = seq.get("limits")
    if limits is not None:
        check_limits(stored, limits, where)
    if not isinstance(stored, dict):
        raise ConfigError(f"{where}: limits={stored!r} must be a mapping")
    try:
        t, c = float(stored["torque_limit"]), float(stored["cond_limit"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: limits={stored!r} lack torque_limit/cond_limit") from exc
    out: list[StepPlan] = []
    for i, entry in enumerate(seq["steps"], start=1):
        w = f"{where} step {i}"
        if not isinstance(entry, dict):
            raise ConfigError(f"{w}: entry {entry!r:.80} must be a mapping")
        if entry.get("step") != i:
            raise ConfigError(f"{w}: step={entry.get('step')!r}, expected {i} (steps in order from 1)")
        feasible = entry.get("feasible")
        if not isinstance(feasible, bool):
            raise ConfigError(f"{w}: feasible={feasible!r} must be true or false")
        start = StepStart.from_dict(entry.get("start"), w)
        case = entry.get("case")
        if case != start.case:
            raise ConfigError(f"{w}: case={case!r} differs from its start's case {start.case!r}")
        if not feasible and not allow_infeasible:
            break
        params = params_from_dict(entry.get("params"), w).with_(torque_limit=(t, t), cond_limit=c)
        params = _with_tracking(params, entry, w, tracking)
        out.append(StepPlan(step=i, case=str(case), start=start, feasible=feasible, params=params))
        if not feasible:
            break
    return out


#: the key of a sequence entry that makes it a gait: after its last stored step, rolling goes on with
#: stored step ``repeat_from`` (the step whose start the last step was planned to land in), and so on
REPEAT_KEY = "repeat_from"


def gait_index(step: int, stored: int, repeat_from: int | None) -> int:
    """The stored step (1-based) that rolling step ``step`` runs in a sequence of ``stored`` steps: itself
    up to the last stored one; after that, with a gait (``repeat_from`` R), steps R..``stored`` over
    and over (period ``stored`` - R + 1); without one, ``step`` (beyond the sequence: no stored step)."""
    if repeat_from is None or step <= stored:
        return step
    period = stored - repeat_from + 1
    return repeat_from + (step - repeat_from) % period


def check_gait(seq: dict[str, Any], steps: list[StepPlan], where: str) -> int | None:
    """The validated ``repeat_from`` of sequence entry ``seq`` (None: the sequence is not a gait).

    It must be an integer 2..N (N the stored steps, all feasible: a gait runs each of them again), and
    the last step's stored landing must be a landing into the case of step ``repeat_from``, the case the
    gait goes on in. :class:`ConfigError` names the bad value."""
    raw = seq.get(REPEAT_KEY)
    if raw is None:
        return None
    n = len(seq.get("steps") or [])
    if isinstance(raw, bool) or not isinstance(raw, int) or not 2 <= raw <= n:
        raise ConfigError(f"{where}: {REPEAT_KEY}={raw!r} must be an integer step 2..{n} (the stored steps)")
    if len(steps) != n or not all(sp.feasible for sp in steps):
        bad = next((i for i, sp in enumerate(steps, start=1) if not sp.feasible), len(steps) + 1)
        raise ConfigError(f"{where}: {REPEAT_KEY}={raw}: step {bad} of {n} is not a feasible plan; a gait repeats "
                          "every step")
    landing = seq["steps"][-1].get("landing")
    nxt = landing.get("next_case") if isinstance(landing, dict) else None
    if not isinstance(landing, dict) or landing.get("end") != "landed" or nxt != steps[raw - 1].case:
        raise ConfigError(f"{where}: {REPEAT_KEY}={raw}: step {n}'s stored landing {landing!r:.120} must be a landing "
                          f"into case {steps[raw - 1].case!r} (step {raw}'s)")
    return raw


@dataclass(frozen=True)
class Gait:
    """A stored sequence as it rolls: its per-step plans and, if it is a gait, the step it repeats from."""

    steps: tuple[StepPlan, ...]
    repeat_from: int | None = None

    def plan_of(self, step: int) -> StepPlan | None:
        """The stored plan rolling step ``step`` (1-based) runs, or None beyond a sequence that is no gait."""
        k = gait_index(step, len(self.steps), self.repeat_from)
        return self.steps[k - 1] if 1 <= k <= len(self.steps) else None


def load_gait(path: str | Path | None, first_case: str, limits: Limits | None = None, *,
              allow_infeasible: bool = False, tracking: bool = False) -> Gait:
    """:func:`load_step_plans` and the sequence's validated ``repeat_from`` (:func:`check_gait`)."""
    path = Path(path) if path is not None else default_plans_path()
    steps = load_step_plans(path, first_case, limits, allow_infeasible=True, tracking=tracking)
    seq = read_sequences(path).get(first_case)
    repeat = check_gait(seq, steps, f"{path}: sequence {first_case}") if isinstance(seq, dict) and steps else None
    if not allow_infeasible:
        steps = [sp for sp in steps if sp.feasible]
    return Gait(steps=tuple(steps), repeat_from=repeat)


def load_all_step_plans(path: str | Path, limits: Limits | None = None, *, tracking: bool = False
                        ) -> dict[str, list[StepPlan]]:
    """Every stored sequence's feasible per-step plans (:func:`load_step_plans`), by first case."""
    return {first: load_step_plans(path, first, limits, tracking=tracking) for first in read_sequences(path)}


def with_floor_guard(params: ControlParams, guard: Mapping[str, float]) -> ControlParams:
    """``params`` with the controller's floor guard (``guard``: :data:`~fivebar_ros.control.law.FLOOR_GUARD_FIELDS`
    by name, e.g. ``ControlParams.floor_guard_settings()``): the guard belongs to the robot's floor and
    its estimator, not to a plan, so it is laid over whichever law runs."""
    if all(getattr(params, k) == v for k, v in guard.items()):
        return params
    return params.with_(**guard)


def sequence_law(sequence: list[StepPlan], fallback: Callable[[str], ControlParams],
                 say: Callable[[str], None] | None = None, repeat_from: int | None = None,
                 floor: Mapping[str, float] | None = None
                 ) -> Callable[[int, str, Any, Any, bool], ControlParams]:
    """``params_for_step(step, case, q, qd, resting)`` for the multi-step runner: step k's stored plan of
    ``sequence`` (with a gait's ``repeat_from``, the stored step :func:`gait_index` names) when its case
    is the step's (said, with how far the actual start is from the plan's when beyond
    :data:`START_TOL`), else ``fallback(case)``. ``floor``: the floor guard's settings laid over every
    step's law (:func:`with_floor_guard`); None: each law's own."""
    if floor is None:
        return _sequence_law(sequence, fallback, say, repeat_from)
    inner = _sequence_law(sequence, fallback, say, repeat_from)

    def guarded(step: int, case: str, q: Any, qd: Any, resting: bool) -> ControlParams:
        return with_floor_guard(inner(step, case, q, qd, resting), floor)

    return guarded


def _sequence_law(sequence: list[StepPlan], fallback: Callable[[str], ControlParams],
                  say: Callable[[str], None] | None, repeat_from: int | None
                  ) -> Callable[[int, str, Any, Any, bool], ControlParams]:
    def params_for_step(step: int, case: str, q: Any, qd: Any, resting: bool) -> ControlParams:
        k = gait_index(step, len(sequence), repeat_from)
        if k <= len(sequence) and sequence[k - 1].case == case:
            sp = sequence[k - 1]
            off = sp.start.distance(case, q, qd, resting)
            if say is not None:
                say(f"step {step} ({case}): the sequence's plan of step {k}"
                    + (f" (its start differs by {off:.3g} rad or rad/s: off its design point)"
                       if off > START_TOL else ""))
            return sp.params
        return fallback(case)

    return params_for_step


def params_for(case: str, limits: Limits | None = None, path: str | Path | None = None, *,
               allow_infeasible: bool = False, tracking: bool = False) -> ControlParams:
    """The controller settings to run ``case`` with: its stored plan (default file and limits:
    ``Limits()``, i.e. mu 0.6, 6 N m, cond 200, 1000 Hz). For the multi-step runner, per case."""
    return load_plan(path, case, limits if limits is not None else Limits(), allow_infeasible=allow_infeasible,
                     tracking=tracking)
