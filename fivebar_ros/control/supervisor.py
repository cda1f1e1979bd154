"""The controller's supervisor: input checks, rolling-step bookkeeping, staged settings, the law's cycle.

ROS-free: everything the controller node (fivebar_ros.nodes.controller) decides in one control cycle,
on integer-nanosecond times, so that fault ordering and timeout arithmetic are exact and testable
without DDS (test/test_supervisor.py). The node converts its ``rolling_state`` message into a
:class:`ControllerInput`, calls :meth:`Supervisor.cycle` once per cycle and publishes the
:class:`CycleOutput`; parameters, lifecycle, timers, publishing and logging stay in the node.

One cycle at ``now_ns`` (:meth:`Supervisor.cycle`), in this order:

1. cycle boundary: the staged settings (:meth:`Supervisor.stage`) are swapped in, then a requested
   :meth:`Supervisor.reset` starts a new rolling step;
2. input checks, the first that applies decides the cycle (zero torque, mode ``fault``):
   no input (:attr:`Fault.INPUT_MISSING`); older than ``input_timeout`` by its stamp
   (:attr:`Fault.INPUT_TIMEOUT`); stamped more than ``input_timeout`` in the future; ``valid`` false;
   a NaN/inf in theta, theta_dot, phi or phi_dot; an unknown contact case; an empty contact case
   while neither the ``contact_case`` setting nor the rolling step fixes one (all
   :attr:`Fault.INPUT_INVALID`);
3. landing: once the input's case is the step's ``next`` case (config/cases.yaml) the step has
   ended: mode ``hold``, zero torque, at every later cycle that passes step 2 until :meth:`reset`
   (or :meth:`restart`);
4. an input case that is neither the step's case nor its ``next``: :attr:`Fault.INPUT_INVALID`;
5. the law (:class:`~fivebar_ros.control.law.SwitchingController` of the step's case, built once per
   case and kept across faults, so its COG -> shape switch latch survives them): a raise is
   :attr:`Fault.MODEL`; a singular step keeps its mode and reports :attr:`Fault.SINGULAR`;
6. saturation to ``torque_limit`` (a separate step, reported in :attr:`CycleOutput.saturated`);
7. the final guard: a torque that is still not finite is replaced by zero (:attr:`Fault.MODEL`).

The input's age is ``now_ns - stamp_ns`` in integer ns and the bound is ``input_timeout`` rounded to
the nanosecond (:attr:`ControllerSettings.input_timeout_ns`): an input exactly ``input_timeout`` old
is still fresh, one nanosecond more is stale, whatever the float representation of the setting.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np

from fivebar_ros.control import floor_guard
from fivebar_ros.control.law import PAPER_SHAPE, ControlParams, StepResult, SwitchingController, saturate
from fivebar_ros.model.dynamics import CaseModel, RobotModel
from fivebar_ros.errors import ConfigError, FivebarError, InputError

#: nanoseconds per second
NANO = 1_000_000_000
#: number of actuated joints (torque entries per command)
N_ACTUATORS = 2
#: highest accepted rate_hz (Hz)
MAX_RATE_HZ = 2000.0
#: highest accepted input_timeout (s)
MAX_INPUT_TIMEOUT = 10.0
#: largest accepted |slope| of the floor (rad)
MAX_SLOPE = 1.5
#: most rolling steps one sequence may roll (``steps``)
MAX_STEPS = 1000
#: the floor friction coefficient a plan must have been made for, unless ``plan_mu`` says otherwise
#: (fivebar_ros.control.plans default)
DEFAULT_PLAN_MU = 0.6
#: default torque limit per actuator (N m): the joints' effort limit in config/devices.yaml, so
#: that the saturation the status reports is the one the driver would otherwise apply silently; the
#: law's default, the one definition in the core (test/test_parameters.py checks it against
#: config/devices.yaml and the node schemas)
DEFAULT_TORQUE_LIMIT = ControlParams().torque_limit
#: default input_timeout (s)
DEFAULT_INPUT_TIMEOUT = 0.05
#: s, default landing_hold: the estimator declares a landing with the vertex within its
#: landing_tolerance (1 mm) of the floor, 1-2 ms before the touchdown at rolling speeds; the law's
#: last torque held this long covers that (2 periods at 500 Hz), as the offline runner's zero-order
#: hold across a landing does. It matters where the command path is faster than that early
#: declaration (a drive answering within a millisecond): zero torque reaching the joints in the last
#: millisecond before the touchdown asks the old pivot for more friction than the law's torque does
#: (the slip of a step that had rolled over); a slower path delivers the zero after the touchdown
DEFAULT_LANDING_HOLD = 0.004
#: s, the longest accepted landing_hold
MAX_LANDING_HOLD = 0.1
#: rad/s, default start_rate: the law starts once the robot rolls (|phi_dot| of the rolling state at
#: least this). The estimator's phi_dot at rest is the gyro's noise, 0.004 rad/s rms at 500 Hz, and
#: the starts the suite rolls from are 0.6-1.8 rad/s (the Sec. 4.1 push: 68 deg/s = 1.19 rad/s), so
#: 0.2 rad/s (11 deg/s) tells a push from a robot held still by a wide margin either way
DEFAULT_START_RATE = 0.2
#: rad/s, the largest accepted start_rate
MAX_START_RATE = 10.0
#: default control rate (Hz)
DEFAULT_RATE_HZ = 500.0
#: values of the ``trigger`` setting: a cycle per timer period, or a cycle per new input (lockstep)
TRIGGERS = ("timer", "input")

#: rad and rad/s: phi and its rate of the state :meth:`Supervisor.warm_up` steps each case's law on
#: (with the paper's initial shape): the paper's start, a robot rolling forward
WARM_UP_PHI = math.radians(20.0)
WARM_UP_PHI_DOT = 1.0
#: what a raising law may raise (anything else is a bug and propagates)
LAW_ERRORS: tuple[type[BaseException], ...] = (FivebarError, ArithmeticError, ValueError,
                                               np.linalg.LinAlgError)


class Mode(IntEnum):
    """Mode codes, the values of fivebar_ros/msg/ControllerStatus.msg's ``MODE_*`` constants."""

    IDLE = 0
    COG = 1
    SHAPE = 2
    HOLD = 3
    FAULT = 4
    PROFILE = 5


class Fault(IntEnum):
    """Fault codes, the values of fivebar_ros/msg/ControllerStatus.msg's ``FAULT_*`` constants."""

    NONE = 0
    INPUT_TIMEOUT = 1
    INPUT_MISSING = 2
    INPUT_INVALID = 3
    SINGULAR = 4
    MODEL = 5


#: mode name of a cycle (the law's modes plus ``hold``/``fault``) -> its code
MODE_CODES: dict[str, Mode] = {"idle": Mode.IDLE, "passive": Mode.IDLE, "cog": Mode.COG, "shape": Mode.SHAPE,
                               "hold": Mode.HOLD, "fault": Mode.FAULT,
                               "profile": Mode.PROFILE}


# -- settings --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ControllerSettings:
    """Everything the controller's parameters configure: the law's parameters plus the node's own.

    ``rate_hz`` (Hz) control rate; ``input_timeout`` (s) the oldest (and the furthest in the future)
    an input may be stamped relative to the cycle; ``contact_case`` '' (from the inputs) or a fixed
    case of config/cases.yaml; ``slope`` (rad) the floor slope of the model; ``trigger`` one of
    :data:`TRIGGERS`; ``steps`` the rolling steps to roll (1: HOLD after the first landing, the
    paper's single roll-over; N: after each landing carry on in the new case's law, up to N steps,
    then HOLD); ``tracking`` the feedback along the plans (the gains stored with plan_file's plans,
    fivebar_ros.control.tracking; off: the plans' laws alone); ``landing_hold`` (s) how long HOLD
    keeps the law's last torque after the landing it declares before zero torque
    (:data:`DEFAULT_LANDING_HOLD`); ``start_rate`` (rad/s) the |phi_dot| at which a rolling sequence's
    law starts (before it: IDLE, zero torque; 0: from the first cycle; :data:`DEFAULT_START_RATE`).
    Built and validated by :func:`settings_from_values`.
    """

    control: ControlParams = ControlParams(torque_limit=DEFAULT_TORQUE_LIMIT)
    rate_hz: float = DEFAULT_RATE_HZ
    input_timeout: float = DEFAULT_INPUT_TIMEOUT
    contact_case: str = ""
    slope: float = 0.0
    trigger: str = "timer"
    steps: int = 1
    plan_file: str = ""
    plan_mu: float = DEFAULT_PLAN_MU
    tracking: bool = False
    landing_hold: float = DEFAULT_LANDING_HOLD
    start_rate: float = DEFAULT_START_RATE
    #: case -> the plan's law settings (loaded from plan_file; cases without a feasible plan run ``control``)
    plans: Mapping[str, ControlParams] = field(default_factory=dict, compare=False)
    #: first case -> (case, law settings) of each step of plan_file's multi-step sequence from that case
    #: (``fivebar-plan --steps N``: step k planned from the state step k-1 delivers)
    sequences: Mapping[str, tuple[tuple[str, ControlParams], ...]] = field(default_factory=dict, compare=False)
    #: first case -> the stored step a gait repeats from after its last (``repeat_from``; sequences that
    #: are no gait are not in it)
    gaits: Mapping[str, int] = field(default_factory=dict, compare=False)

    def control_for(self, case: str, step: int = 1, first_case: str | None = None) -> ControlParams:
        """The law's settings in ``case`` at rolling step ``step`` (1-based) of a sequence that started in
        ``first_case``: the sequence's plan of that step (of a gait: the stored step it repeats) if it is
        in this case, else the case's stored plan, else the parameters' ``control``."""
        first = first_case or ""
        return law_for(case, step, self.sequences.get(first, ()), self.plans, self.control, self.gaits.get(first))

    @property
    def period(self) -> float:
        """Control period (s)."""
        return 1.0 / self.rate_hz

    @property
    def input_timeout_ns(self) -> int:
        """``input_timeout`` rounded to the nanosecond (the bound the checks compare ages with)."""
        return int(round(self.input_timeout * NANO))


def _finite_in(name: str, value: Any, lo: float, hi: float, open_lo: bool = False) -> float:
    v = float(value)
    if not math.isfinite(v) or v > hi or v < lo or (open_lo and v == lo):
        bound = "(" if open_lo else "["
        raise ConfigError(f"{name}={value!r} must be a finite number in {bound}{lo}, {hi}]")
    return v


def settings_from_values(values: Mapping[str, Any], cases: Mapping[str, Any] | list[str]) -> ControllerSettings:
    """Parameter values (the controller node's parameter names) -> validated :class:`ControllerSettings`.

    ``cases``: the known contact cases (names). Raises :class:`ConfigError` naming the bad value.
    """
    try:
        control = ControlParams(
            strategy=str(values["strategy"]), kappa=float(values["kappa"]), kp=float(values["kp"]),
            kd=float(values["kd"]), theta_ref=tuple(float(v) for v in values["theta_ref"]),  # type: ignore[arg-type]
            switch_phi_g=float(values["switch_phi_g"]), switch_delay=float(values["switch_delay"]),
            cog_joint=int(values["cog_joint"]), cog_kp=float(values["cog_kp"]), cog_kd=float(values["cog_kd"]),
            cog_ref=float(values["cog_ref"]),
            torque_limit=tuple(float(v) for v in values["torque_limit"]),  # type: ignore[arg-type]
            cond_limit=float(values["cond_limit"]),
            friction_limit=float(values.get("friction_limit", 0.0)),
            normal_force_min=float(values.get("normal_force_min", 0.0)),
            lying_phi_tolerance=float(values.get("lying_phi_tolerance", floor_guard.LYING_PHI)),
            lying_rate_tolerance=float(values.get("lying_rate_tolerance", floor_guard.LYING_RATE)),
            landing_horizon=float(values.get("landing_horizon", 0.0)),
        ).validate()
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"bad controller parameter: {exc}") from exc
    case = str(values["contact_case"])
    if case and case not in cases:
        raise ConfigError(f"contact_case={case!r} is not '' or one of {sorted(cases)}")
    trigger = str(values.get("trigger", "timer"))
    if trigger not in TRIGGERS:
        raise ConfigError(f"trigger={trigger!r} is not one of {list(TRIGGERS)}")
    steps = values.get("steps", 1)
    if isinstance(steps, bool) or not isinstance(steps, int) or not 1 <= steps <= MAX_STEPS:
        raise ConfigError(f"steps={steps!r} must be an integer in [1, {MAX_STEPS}]")
    plan_file = str(values.get("plan_file", ""))
    plan_mu = _finite_in("plan_mu", values.get("plan_mu", DEFAULT_PLAN_MU), 0.0, 10.0, open_lo=True)
    rate_hz = _finite_in("rate_hz", values["rate_hz"], 0.0, MAX_RATE_HZ, open_lo=True)
    tracking = values.get("tracking", False)
    if not isinstance(tracking, bool):
        raise ConfigError(f"tracking={tracking!r} must be true or false")
    if tracking and not plan_file:
        raise ConfigError("tracking=true needs a plan_file (the feedback's gains are stored with the plans)")
    plans = load_plans(plan_file, cases, control, plan_mu, rate_hz, tracking) if plan_file else {}
    sequences = load_sequences(plan_file, cases, control, plan_mu, rate_hz, tracking) if plan_file else {}
    gaits = load_gaits(plan_file, control, plan_mu, rate_hz) if plan_file else {}
    return ControllerSettings(
        sequences=sequences,
        gaits=gaits,
        tracking=tracking,
        trigger=trigger,
        steps=steps,
        plan_file=plan_file,
        plan_mu=plan_mu,
        plans=plans,
        control=control,
        rate_hz=rate_hz,
        input_timeout=_finite_in("input_timeout", values["input_timeout"], 0.0, MAX_INPUT_TIMEOUT, open_lo=True),
        landing_hold=_finite_in("landing_hold", values.get("landing_hold", DEFAULT_LANDING_HOLD), 0.0, MAX_LANDING_HOLD),
        start_rate=_finite_in("start_rate", values.get("start_rate", DEFAULT_START_RATE), 0.0, MAX_START_RATE),
        contact_case=case,
        slope=_finite_in("slope", values["slope"], -MAX_SLOPE, MAX_SLOPE),
    )


def settings_values(settings: ControllerSettings) -> dict[str, Any]:
    """The parameter values that :func:`settings_from_values` turns back into ``settings``."""
    c = settings.control
    return {"strategy": c.strategy, "kappa": c.kappa, "kp": c.kp, "kd": c.kd, "theta_ref": list(c.theta_ref),
            "switch_phi_g": c.switch_phi_g, "switch_delay": c.switch_delay, "cog_joint": c.cog_joint,
            "cog_kp": c.cog_kp, "cog_kd": c.cog_kd, "cog_ref": c.cog_ref, "torque_limit": list(c.torque_limit),
            "cond_limit": c.cond_limit, "friction_limit": c.friction_limit, "normal_force_min": c.normal_force_min,
            "lying_phi_tolerance": c.lying_phi_tolerance, "lying_rate_tolerance": c.lying_rate_tolerance,
            "landing_horizon": c.landing_horizon, "input_timeout": settings.input_timeout,
            "contact_case": settings.contact_case, "slope": settings.slope, "rate_hz": settings.rate_hz,
            "trigger": settings.trigger, "steps": settings.steps, "plan_file": settings.plan_file,
            "plan_mu": settings.plan_mu, "tracking": settings.tracking, "landing_hold": settings.landing_hold,
            "start_rate": settings.start_rate}


def load_plans(path: str, cases: Mapping[str, Any] | list[str], control: ControlParams, mu: float,
               rate_hz: float, tracking: bool = False) -> dict[str, ControlParams]:
    """Every feasible plan of the plans file ``path`` (fivebar-plan's config/plans.yaml) for a known case,
    validated now: each must have been made for this controller's torque limit, cond_limit and rate and
    for a floor of friction ``mu`` (:func:`fivebar_ros.control.plans.load_plan` names the mismatch). Cases
    stored as infeasible are left out (they run ``control``). ``tracking``: with the feedback stored with
    each plan (a plan without one runs its law alone). Raises :class:`ConfigError`."""
    from fivebar_ros.control.plans import Limits, load_plan, read_plans

    lim = control.torque_limit
    if lim[0] != lim[1]:
        raise ConfigError(f"plan_file: plans are made for one torque limit; torque_limit={list(lim)!r} differs")
    limits = Limits(mu=mu, torque_limit=float(lim[0]), cond_limit=float(control.cond_limit), rate_hz=rate_hz)
    stored = read_plans(path)
    out = {}
    for case, entry in stored.items():
        if case in cases and isinstance(entry, dict) and entry.get("feasible") is True:
            out[case] = load_plan(path, case, limits, tracking=tracking)
    if not out:
        raise ConfigError(f"plan_file={path!r} holds no feasible plan for any contact case")
    return out


def law_for(case: str, step: int, sequence: Sequence[tuple[str, ControlParams]],
            plans: Mapping[str, ControlParams], control: ControlParams,
            repeat_from: int | None = None) -> ControlParams:
    """The law of rolling step ``step`` (1-based) in ``case``: ``sequence``'s plan of that step (with a
    gait's ``repeat_from``, of the stored step :func:`fivebar_ros.control.plans.gait_index` names) if it
    is in this case, else the case's stored plan, else ``control``. The controller and the trial
    report's offline reference both choose with it."""
    from fivebar_ros.control.plans import gait_index, with_floor_guard

    k = gait_index(step, len(sequence), repeat_from)
    if 1 <= k <= len(sequence) and sequence[k - 1][0] == case:
        chosen = sequence[k - 1][1]
    else:
        chosen = plans.get(case, control)
    # the floor guard is the robot's floor, not the plan's: ``control``'s, laid over whichever law runs
    return with_floor_guard(chosen, control.floor_guard_settings())


def load_sequences(path: str, cases: Mapping[str, Any] | list[str], control: ControlParams, mu: float,
                   rate_hz: float, tracking: bool = False) -> dict[str, tuple[tuple[str, ControlParams], ...]]:
    """The feasible per-step plans of every multi-step sequence in the plans file ``path`` (by first
    case), validated like :func:`load_plans` (same limits); a sequence made for other limits, or with a
    case this model lacks, raises :class:`ConfigError`. A file without sequences gives {}."""
    from fivebar_ros.control.plans import Limits, load_all_step_plans

    lim = control.torque_limit
    limits = Limits(mu=mu, torque_limit=float(lim[0]), cond_limit=float(control.cond_limit), rate_hz=rate_hz)
    out: dict[str, tuple[tuple[str, ControlParams], ...]] = {}
    for first, steps in load_all_step_plans(path, limits, tracking=tracking).items():
        for sp in steps:
            if sp.case not in cases:
                raise ConfigError(f"plan_file={path!r}: sequence {first} step {sp.step} is in case {sp.case!r}, "
                                  f"not one of {sorted(cases)}")
        out[first] = tuple((sp.case, sp.params) for sp in steps)
    return out


def load_gaits(path: str, control: ControlParams, mu: float, rate_hz: float) -> dict[str, int]:
    """First case -> ``repeat_from`` of every sequence of the plans file ``path`` that is a gait,
    validated (:func:`fivebar_ros.control.plans.check_gait`, the same limits as :func:`load_sequences`);
    :class:`ConfigError` names a bad one."""
    from fivebar_ros.control.plans import Limits, load_gait, read_sequences

    lim = control.torque_limit
    limits = Limits(mu=mu, torque_limit=float(lim[0]), cond_limit=float(control.cond_limit), rate_hz=rate_hz)
    out: dict[str, int] = {}
    for first in read_sequences(path):
        repeat = load_gait(path, first, limits).repeat_from
        if repeat is not None:
            out[first] = repeat
    return out


# -- input and output ------------------------------------------------------------------------------

@dataclass
class ControllerInput:
    """One rolling state as the supervisor sees it (the node converts ``fivebar_ros/RollingState``).

    ``stamp_ns``: its time stamp (ns, the node clock's time base); ``valid``/``reason``: the
    estimator's verdict; ``contact_case``: '' or a case of config/cases.yaml; ``q`` =
    (theta1..theta4, phi) rad and ``qd`` their rates rad/s, model labels of the case; ``phi_g``
    (rad) the estimator's COG angle, reported in cycles that do not evaluate the law.
    """

    stamp_ns: int
    valid: bool
    reason: str
    contact_case: str
    q: np.ndarray
    qd: np.ndarray
    phi_g: float = math.nan

    def __post_init__(self) -> None:
        self.q = np.asarray(self.q, dtype=float)
        self.qd = np.asarray(self.qd, dtype=float)
        if self.q.shape != (5,) or self.qd.shape != (5,):
            raise InputError(f"q and qd must be 5-vectors, got shapes {self.q.shape} and {self.qd.shape}")

    def nonfinite_field(self) -> str | None:
        """Name and value of the first non-finite field the law uses, e.g. ``theta[1]=nan``, or None."""
        for label, arr in (("theta", self.q[:4]), ("theta_dot", self.qd[:4])):
            for i, v in enumerate(arr.tolist()):
                if not math.isfinite(v):
                    return f"{label}[{i}]={v!r}"
        for label, v in (("phi", float(self.q[4])), ("phi_dot", float(self.qd[4]))):
            if not math.isfinite(v):
                return f"{label}={v!r}"
        return None


def _zeros() -> np.ndarray:
    return np.zeros(N_ACTUATORS)


@dataclass
class CycleOutput:
    """What one cycle decided. Torques per actuated joint (N m); ``input_age`` (s, nan: no input);
    ``phi_g`` (rad, nan: not known in this cycle).

    ``torque`` is what is sent (saturated, finite); ``torque_commanded`` the law's output before
    saturation (zeros when the law did not run); ``saturated``: whether any torque was clamped.
    ``result``: the law's step, when it ran. ``waiting``: an IDLE cycle of a sequence whose law waits
    for the roll (``start_rate``).
    """

    mode: str
    torque: np.ndarray
    fault_code: Fault = Fault.NONE
    fault_text: str = ""
    result: StepResult | None = None
    contact_case: str = ""
    input_age: float = math.nan
    phi_g: float = math.nan
    torque_commanded: np.ndarray = field(default_factory=_zeros)
    saturated: bool = False
    waiting: bool = False

    @property
    def mode_code(self) -> Mode:
        """The status message's mode code of :attr:`mode`."""
        return MODE_CODES[self.mode]


# -- the supervisor --------------------------------------------------------------------------------

#: builds one case's law: (its case model, its parameters, the case model it lands in)
LawFactory = Callable[[CaseModel, ControlParams, CaseModel], SwitchingController]


class Supervisor:
    """The controller's decisions, cycle by cycle, on integer-nanosecond times (module docstring).

    ``model``: the robot's model (its cases and their ``next`` cases); ``settings``: validated
    settings; ``epoch_ns``: the law's time origin (the law's time is ``(now_ns - epoch_ns)`` in s);
    ``log``: called with a line on a landing and on an applied reset (None: silent); ``law``: builds
    the law of one case (default :class:`SwitchingController`).

    Not thread-safe: call it from one thread (the node's single-threaded executor).
    """

    def __init__(self, model: RobotModel, settings: ControllerSettings | None = None, epoch_ns: int = 0,
                 log: Callable[[str], None] | None = None, law: LawFactory = SwitchingController) -> None:
        self.model = model
        self._settings = settings if settings is not None else ControllerSettings()
        self._models = self.build_models(self._settings.slope)
        self._log = log
        self._law_factory = law
        self._staged: tuple[ControllerSettings, dict[str, CaseModel]] | None = None
        self._step_case: str | None = None  # the rolling step's contact case (None: from the next input)
        self._law: SwitchingController | None = None  # the law of _law_case
        self._law_case: str | None = None
        self._landed = False
        #: the declared landing's time (ns) and the law's last torque (N m), held for landing_hold
        self._landed_ns = 0
        self._last_torque: np.ndarray | None = None
        self._steps_done = 0  # landings of this rolling sequence (steps > 1 carries on after them)
        self._started = False  # the sequence's law has started (the robot was seen rolling, start_rate)
        self._first_case: str | None = None  # the case the rolling sequence started in (per-step plans)
        self._reset_requested = False
        self._epoch_ns = int(epoch_ns)
        #: cycles whose torque the floor guard changed, and cycles where no torque kept the floor
        #: (``friction_limit``), since construction
        self.floor_limited_cycles = 0
        self.floor_infeasible_cycles = 0

    # -- state (read-only) -------------------------------------------------------------------------
    @property
    def settings(self) -> ControllerSettings:
        """The settings in force (staged ones apply at the next cycle boundary)."""
        return self._settings

    @property
    def models(self) -> dict[str, CaseModel]:
        """The case models in force (for the settings' slope), by case name."""
        return self._models

    @property
    def staged(self) -> ControllerSettings | None:
        """The settings waiting for the next cycle boundary, or None."""
        return self._staged[0] if self._staged is not None else None

    @property
    def step_case(self) -> str | None:
        """The rolling step's case taken from the inputs (None: not yet, or fixed by the settings)."""
        return self._step_case

    @property
    def landed(self) -> bool:
        """True once the rolling step has ended on a landing (HOLD until :meth:`reset`)."""
        return self._landed

    @property
    def law(self) -> SwitchingController | None:
        """The law of the step's case (None until a cycle has run it)."""
        return self._law

    @property
    def epoch_ns(self) -> int:
        """The law's time origin (ns)."""
        return self._epoch_ns

    # -- time rules --------------------------------------------------------------------------------
    def is_stale(self, age_ns: int) -> bool:
        """True when an input ``age_ns`` old (ns, cycle time minus stamp) is older than input_timeout."""
        return age_ns > self._settings.input_timeout_ns

    def is_future(self, age_ns: int) -> bool:
        """True when an input is stamped more than input_timeout after the cycle (``age_ns`` < 0)."""
        return -age_ns > self._settings.input_timeout_ns

    # -- settings ----------------------------------------------------------------------------------
    def build_models(self, slope: float) -> dict[str, CaseModel]:
        """Every case's model on a floor of ``slope`` (rad); raises a :class:`FivebarError` subclass."""
        return {name: self.model.case_model(name, slope) for name in self.model.cases}

    def stage(self, settings: ControllerSettings, models: dict[str, CaseModel] | None = None) -> None:
        """Stage validated ``settings`` (and the case models for their slope; built here if None and
        the slope changed) for the next cycle boundary. Replaces an earlier staged set. A model that
        cannot be built raises and stages nothing."""
        pending = self._staged if self._staged is not None else (self._settings, self._models)
        if models is None:
            models = pending[1] if settings.slope == pending[0].slope else self.build_models(settings.slope)
        self._staged = (settings, models)

    def stage_values(self, values: Mapping[str, Any]) -> ControllerSettings:
        """Validate parameter ``values`` (:func:`settings_from_values`) and stage them; returns the staged
        settings. A rejected set raises (:class:`ConfigError` naming the value) and changes nothing."""
        settings = settings_from_values(values, self.model.cases)
        self.stage(settings)
        return settings

    def swap_staged(self) -> bool:
        """Cycle boundary: put the staged settings in force; returns whether there were any.

        A new slope or contact_case drops the law (rebuilt by the next step); a new contact_case also
        starts a new rolling step; other changes of the law's parameters go to the existing law, whose
        switch latch is kept.
        """
        if self._staged is None:
            return False
        (new, models), self._staged = self._staged, None
        old, self._settings = self._settings, new
        if models is not self._models or new.contact_case != old.contact_case:
            self._models = models
            self._law, self._law_case = None, None
            if new.contact_case != old.contact_case:
                self._step_case, self._landed = None, False
        elif self._law is not None and self._law_case is not None:
            # the law of the running step as the new settings give it (a plan's law with the new floor
            # guard, or the parameters' law): a plan's settings stay the plan's
            params = new.control_for(self._law_case, self._steps_done + 1, self._first_case)
            if params != self._law.params:
                self._law.set_params(params)
        return True

    def warm_up(self) -> None:
        """Build and step a throwaway law of every case once; nothing of the running step changes.

        The first law a process builds imports and initialises what the law's cycle needs (measured
        13.7 ms for the build, 0.8 ms for its first step, against 0.1 ms for every later build), and
        the rolling step's law is built at its first rolling cycle: done there, that cycle misses
        control periods (a 16 ms cycle, 9 periods without a command, in a wall-clock trial). The
        nodes call this when they are built, before any cycle runs; never while another thread runs
        a cycle (the laws share the case models' data)."""
        s = self._settings
        q = np.array([*PAPER_SHAPE, WARM_UP_PHI])
        qd = np.array([0.0, 0.0, 0.0, 0.0, WARM_UP_PHI_DOT])
        for case in self._models:
            law = self._law_factory(self._models[case], s.control_for(case, 1, case),
                                    self._models[self.model.cases[case].next_case])
            try:
                law.step(0.0, q, qd)
            except LAW_ERRORS:
                pass  # a state the case's law refuses still went through its set-up

    # -- rolling step ------------------------------------------------------------------------------
    def reset(self) -> None:
        """Request a new rolling step at the next cycle (landing latch, switch latch and step case
        cleared; the case is taken again from the next input)."""
        self._reset_requested = True

    def restart(self, epoch_ns: int) -> None:
        """A new rolling step now with the law's time origin at ``epoch_ns`` (ns; e.g. activation)."""
        self._new_step()
        self._reset_requested = False
        self._epoch_ns = int(epoch_ns)
        #: cycles whose torque the floor guard changed, and cycles where no torque kept the floor
        #: (``friction_limit``), since construction
        self.floor_limited_cycles = 0
        self.floor_infeasible_cycles = 0

    def _new_step(self) -> None:
        self._step_case, self._law, self._law_case, self._landed = None, None, None, False
        self._last_torque = None
        self._steps_done = 0
        self._started = False
        self._first_case = None

    @property
    def started(self) -> bool:
        """True once the rolling sequence's law has started (:meth:`waits_for_roll`)."""
        return self._started

    def waits_for_roll(self, inp: ControllerInput) -> bool:
        """True while the rolling sequence waits for the robot to roll: no cycle of it has yet had
        |phi_dot| >= ``start_rate``. A robot held still (by a hand, before the push that starts the
        trial) is then not driven against what holds it, and the commands in flight when it is let go
        are zero, not ones made on a standstill the law reads as a large deviation from its plan. The
        first rolling input starts the law for the whole sequence (a landing's rest phase, phi_dot 0,
        does not stop it); :meth:`reset` and :meth:`restart` wait again."""
        if not self._started and abs(float(inp.qd[4])) >= self._settings.start_rate:
            self._started = True
        return not self._started

    @property
    def steps_done(self) -> int:
        """Landings since the rolling sequence started (activation or reset)."""
        return self._steps_done

    # -- the cycle ---------------------------------------------------------------------------------
    def cycle(self, now_ns: int, inp: ControllerInput | None) -> CycleOutput:
        """One control cycle at ``now_ns`` (ns) on the newest input ``inp`` (None: none received)."""
        self.swap_staged()
        if self._reset_requested:
            self._reset_requested = False
            self._new_step()
            self._say("reset: new rolling step")
        return self.decide(now_ns, inp)

    def decide(self, now_ns: int, inp: ControllerInput | None) -> CycleOutput:
        """The decision of one cycle (no boundary work): checks, landing, law, saturation, guard. A
        fault also ends a landing hold's torque (the next HOLD cycle commands zero)."""
        out = self._decide(now_ns, inp)
        if out.mode == "fault":
            self._last_torque = None
        return out

    def _decide(self, now_ns: int, inp: ControllerInput | None) -> CycleOutput:
        s = self._settings
        if inp is None:
            return _fault(Fault.INPUT_MISSING, "no rolling_state received yet", contact_case=s.contact_case)
        age_ns = now_ns - inp.stamp_ns
        age = age_ns * 1e-9
        kw: dict[str, Any] = {"input_age": age, "contact_case": inp.contact_case or s.contact_case,
                              "phi_g": inp.phi_g}
        fault = self._check_input(age_ns, inp)
        if fault is not None:
            return _fault(*fault, **kw)
        case_in = inp.contact_case
        step_case = s.contact_case or self._step_case
        if self._landed:
            return self._hold(now_ns, kw)
        if self.waits_for_roll(inp):
            return CycleOutput(mode="idle", torque=_zeros(), waiting=True, **kw)
        if step_case is not None and case_in == self.model.cases[step_case].next_case:
            self._steps_done += 1
            if self._steps_done < s.steps and not s.contact_case:
                # multi-step rolling: the next step, in the new case's law (a fresh switch latch)
                self._say(f"landed: contact case {step_case} -> {case_in}; step {self._steps_done + 1} of "
                          f"{s.steps} in case {case_in}")
                step_case = self._step_case = case_in
                self._law, self._law_case = None, None
                kw["contact_case"] = step_case
                return self._control(now_ns, step_case, inp, kw)
            self._landed, self._landed_ns = True, now_ns
            self._say(f"landed: contact case {step_case} -> {case_in}; rolling step ended, HOLD (the law's last "
                      f"torque for {s.landing_hold:g} s, then zero) until ~/reset")
            return self._hold(now_ns, kw)
        if step_case is None:
            step_case = self._step_case = case_in
        elif case_in and case_in != step_case:
            nxt = self.model.cases[step_case].next_case
            return _fault(Fault.INPUT_INVALID, f"rolling_state.contact_case={case_in!r} is neither the "
                          f"rolling step's case {step_case!r} nor its landing case {nxt!r}", **kw)
        if self._first_case is None and self._steps_done == 0:
            self._first_case = step_case
        kw["contact_case"] = step_case
        return self._control(now_ns, step_case, inp, kw)

    def _hold(self, now_ns: int, kw: dict[str, Any]) -> CycleOutput:
        """HOLD after the rolling step's landing: the law's last torque (already saturated) until
        ``landing_hold`` after the declared landing, zero torque from then on."""
        last = self._last_torque
        if last is not None and now_ns - self._landed_ns < int(round(self._settings.landing_hold * NANO)):
            return CycleOutput(mode="hold", torque=last.copy(), **kw)
        return CycleOutput(mode="hold", torque=_zeros(), **kw)

    def _check_input(self, age_ns: int, inp: ControllerInput) -> tuple[Fault, str] | None:
        """The input checks in their order; the first that applies as (code, text), or None."""
        s = self._settings
        if self.is_stale(age_ns):
            return Fault.INPUT_TIMEOUT, (f"rolling_state is {age_ns * 1e-9:.4f} s old "
                                         f"(input_timeout {s.input_timeout:g} s)")
        if self.is_future(age_ns):
            return Fault.INPUT_INVALID, (f"rolling_state stamp is {-age_ns * 1e-9:.4f} s in the future "
                                         f"(beyond input_timeout {s.input_timeout:g} s)")
        if not inp.valid:
            return Fault.INPUT_INVALID, f"rolling_state.valid is false: {inp.reason or '(no reason given)'}"
        bad = inp.nonfinite_field()
        if bad is not None:
            return Fault.INPUT_INVALID, f"rolling_state.{bad}"
        case_in = inp.contact_case
        if case_in and case_in not in self.model.cases:
            return Fault.INPUT_INVALID, (f"rolling_state.contact_case={case_in!r} is not one of "
                                         f"{sorted(self.model.cases)}")
        if not (s.contact_case or self._step_case) and not case_in:
            return Fault.INPUT_INVALID, ("rolling_state.contact_case is empty and the contact_case "
                                         "parameter is ''")
        return None

    def _control(self, now_ns: int, step_case: str, inp: ControllerInput, kw: dict[str, Any]) -> CycleOutput:
        """The law of ``step_case``, then saturation and the final guard."""
        s = self._settings
        if self._law is None or self._law_case != step_case:
            self._law = self._law_factory(self._models[step_case],
                                          s.control_for(step_case, self._steps_done + 1, self._first_case),
                                          self._models[self.model.cases[step_case].next_case])
            self._law_case = step_case
        try:
            res = self._law.step((now_ns - self._epoch_ns) * 1e-9, inp.q, inp.qd)
        except LAW_ERRORS as exc:
            return _fault(Fault.MODEL, f"control law failed: {exc}", **kw)
        kw["phi_g"] = res.phi_g
        kw["result"] = res
        self.floor_limited_cycles += res.floor_limited
        self.floor_infeasible_cycles += not res.floor_feasible
        kw["torque_commanded"] = np.asarray(res.torque_commanded, dtype=float)
        torque, clamped = self.saturate(np.asarray(res.torque, dtype=float))
        if not np.isfinite(torque).all():  # the final guard: never a non-finite torque
            return _fault(Fault.MODEL, f"control law returned a non-finite torque {res.torque.tolist()}",
                          saturated=bool(res.saturated), **kw)
        out = CycleOutput(mode=res.mode, torque=torque, saturated=bool(res.saturated) or clamped, **kw)
        self._last_torque = torque
        if res.singular:
            out.fault_code = Fault.SINGULAR
            out.fault_text = (f"condition_number {res.cond:.4g} > cond_limit {s.control.cond_limit:g}: damped "
                              "solve")
        return out

    def saturate(self, torque: np.ndarray) -> tuple[np.ndarray, bool]:
        """Saturation, a separate step: clamp each torque (N m) to +-torque_limit; (clamped, whether any
        value changed). A NaN stays NaN (the final guard catches it)."""
        limit = np.asarray(self._settings.control.torque_limit, dtype=float)
        return saturate(torque, limit)

    def _say(self, line: str) -> None:
        if self._log is not None:
            self._log(line)


def _fault(code: Fault, text: str, **kw: Any) -> CycleOutput:
    """A FAULT cycle: zero torque, ``code`` and ``text``."""
    return CycleOutput(mode="fault", torque=_zeros(), fault_code=code, fault_text=text, **kw)


#: /diagnostics level (0 OK, 1 WARN, 2 ERROR) of a cycle's fault: waiting for the first input and a
#: singular step (the clamped fallback still bounds the torque) warn; the others zero the torque
FAULT_LEVELS: dict[Fault, int] = {Fault.NONE: 0, Fault.INPUT_MISSING: 1, Fault.SINGULAR: 1,
                                  Fault.INPUT_TIMEOUT: 2, Fault.INPUT_INVALID: 2, Fault.MODEL: 2}


def cycle_status(out: CycleOutput | None, active: bool) -> tuple[int, str, dict[str, str]]:
    """The controller's diagnostic summary of its newest cycle ``out``: (level, message, values).

    Inactive: OK (it commands nothing); active: the level of the cycle's fault
    (:data:`FAULT_LEVELS`), the message names the mode and the fault or the hold; torques N m,
    input age s."""
    if not active or out is None:
        message = "inactive: commanding nothing" if not active else "active: no cycle yet"
        return 0, message, {"active": str(active).lower()}
    code = Fault(int(out.fault_code))
    if code != Fault.NONE:
        message = f"{out.mode}: {code.name}: {out.fault_text}"
    elif out.waiting:
        message = "waiting for the roll: zero torque until |phi_dot| reaches start_rate"
    elif out.mode == "hold":
        message = ("hold after landing: the law's last torque (landing_hold), then zero until ~/reset"
                   if np.any(out.torque != 0.0) else "hold after landing: zero torque until ~/reset")
    else:
        message = f"mode {out.mode}" + (" (torque saturated)" if out.saturated else "")
    values = {"active": "true", "mode": out.mode, "fault_code": code.name, "fault_text": out.fault_text,
              "contact_case": out.contact_case, "saturated": str(bool(out.saturated)).lower(),
              "torque_N_m": " ".join(f"{float(v):.6g}" for v in out.torque),
              "torque_commanded_N_m": " ".join(f"{float(v):.6g}" for v in out.torque_commanded),
              "input_age_s": f"{out.input_age:.6f}", "phi_g_rad": f"{out.phi_g:.6f}"}
    return FAULT_LEVELS[code], message, values


__all__ = ["ControllerInput", "ControllerSettings", "CycleOutput", "DEFAULT_INPUT_TIMEOUT", "DEFAULT_RATE_HZ",
           "DEFAULT_START_RATE", "DEFAULT_TORQUE_LIMIT", "Fault", "LAW_ERRORS", "MAX_INPUT_TIMEOUT", "MAX_RATE_HZ",
           "MAX_SLOPE", "MODE_CODES", "Mode", "Supervisor", "TRIGGERS", "settings_from_values", "settings_values",
           "FAULT_LEVELS", "cycle_status"]
