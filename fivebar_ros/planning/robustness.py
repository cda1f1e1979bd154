"""Robustness maps of the switching controller: where does the Sec. 4.1 roll still succeed?

A run is a *success* when the robot's COG passes phi_G = 90 deg and the robot lands (a vertex other than
link 3's reaches the floor) within the limits, counted as follows:

- **torque**: the law's *commanded* torque (before the saturation step) stays within the actuator
  limit, ``max |tau_cmd| <= torque_limit`` on both actuators at every control step. A run whose law
  asked for more is ``saturated`` (a failure), even if the clamped torque still got it over the top:
  the paper's law assumes the torque it solves for is applied.
- **contact**: no slip and no lift-off before landing (the pinned model's Newton-Euler flags, or the
  MuJoCo contact's simulated slip and lift-off, see below);
- **conditioning**: the active mode matrix's condition number stays <= ``cond_limit`` (200, Sec. 4.3);
  a run with a singular step is ``singular`` (a failure).

Each run's :class:`RunResult` carries the outcome (``success`` or the first failure reason of
:data:`FAILURE_ORDER`) and the margins (peak commanded torque over the limit, friction ratio, max
phi_G), so a map can be read beyond pass/fail.

The maps (the paper's operating point is kappa 0.8, phi_dot0 68 deg/s, the nominal model, no noise,
no latency, mu 1.0):

- ``kappa``: (kappa, phi_dot0) on the pinned-pivot plant;
- ``mismatch``: the controller keeps Table 1's model (config/robot.yaml), the plant gets every
  link's mass scaled by ``s_m`` and its lengths (and COG distance) by ``s_l``, the inertia by
  ``s_m s_l^2`` (a link of the same shape and density); plus :func:`mismatch_sample`, a seeded random
  sample with every link's mass, inertia and length perturbed independently inside the +-10 % box,
  which gives the success fraction around the paper's point;
- ``sensing``: latency (the controller sees the plant's state that many seconds old, linearly
  interpolated between integrator steps; before t = 0 it sees the initial state) and Gaussian noise
  on the observed q (sigma_q, all five coordinates) and q_dot (``NOISE_RATE_RATIO * sigma_q``), one
  seeded realisation per cell;
- ``friction``: (mu, kappa) on the MuJoCo plant (:mod:`fivebar_ros.sim.mujoco_plant`). The pinned model
  can only *flag* slip (|F_t| > mu F_n at the pivot): its flag depends on mu only through that
  threshold, the dynamics never change. The MuJoCo plant's floor has the friction mu, so slip, its
  effect on the roll and the landing impact's grip are simulated; the map uses it, and each cell also
  records the pinned-model friction ratio for comparison.

Every run is a pure function :func:`run_one` of a :class:`RunSpec` (plain, picklable values, its own
seed), so a sweep gives the same results on a local process pool and on a Dask cluster
(:func:`open_executor`, :func:`run_specs`).

Units: SI and radians throughout (degrees only in the axis labels of the figures).
"""

from __future__ import annotations

import concurrent.futures as cf
import math
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from fivebar_ros.model import kinematics as kin
from fivebar_ros.model.cases import load_cases
from fivebar_ros.control.law import ControlParams, SwitchingController
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.errors import ConfigError, FivebarError
from fivebar_ros.resources import config_dir
from fivebar_ros.sim.simulator import PAPER_Q0, PAPER_QD0, TERMINAL_EVENTS, RollingSimulator, SimConfig

#: the paper's operating point (Sec. 4.1)
PAPER_KAPPA = 0.8
PAPER_PHI_DOT0 = float(PAPER_QD0[4])  # rad/s (68 deg/s)
PAPER_MU = 1.0
#: the contact case of the maps (Sec. 4.1's)
CASE = "A"
#: half-width of the model-mismatch box around the nominal parameters (+-10 %)
MISMATCH_BOX = 0.10
#: sensing map: sigma of the q_dot noise per unit sigma of the q noise (1/s); 20/s makes 0.5 deg of
#: angle noise come with 10 deg/s of rate noise, the order of a filtered encoder derivative at 500 Hz
NOISE_RATE_RATIO = 20.0
#: failure reasons in the order they are reported (the first that applies names the outcome)
FAILURE_ORDER = ("error", "slip", "lift_off", "fell_back", "no_pass", "no_landing", "saturated", "singular")
OUTCOMES = ("success", *FAILURE_ORDER)
#: contact events of the MuJoCo plant that make a run fail when they come before the landing
MUJOCO_FAILURE_EVENTS = ("slip", "lift_off", "touch_down")
PLANTS = ("pinocchio", "mujoco")

LinkScales = tuple[tuple[float, float, float], ...]


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: controller gain, initial rate, plant perturbation, sensing, floor.

    ``link_scales``: per loop link (``RobotParams.loop_links`` order) the factors on (mass, inertia,
    length) of the *plant*; the COG distance scales with the length; ``()`` is the nominal plant.
    ``latency`` s, ``sigma_q`` rad, ``sigma_qd`` rad/s, ``phi_dot0`` rad/s, ``rate_hz`` Hz,
    ``duration`` s. ``seed`` drives the noise only. ``case``: the contact case of the run (Sec. 4.1's
    start in its model labels); ``plan``: the law is that case's stored plan (fivebar-plan's
    config/plans.yaml, run at its own rate) instead of the paper's law with ``kappa``.
    """

    kappa: float = PAPER_KAPPA
    phi_dot0: float = PAPER_PHI_DOT0
    link_scales: LinkScales = ()
    latency: float = 0.0
    sigma_q: float = 0.0
    sigma_qd: float = 0.0
    mu: float = PAPER_MU
    plant: str = "pinocchio"
    seed: int = 0
    rate_hz: float = 500.0
    duration: float = 1.5
    case: str = CASE
    plan: bool = False

    def validate(self) -> RunSpec:
        """Return self or raise :class:`ConfigError` naming the bad value."""
        if self.plant not in PLANTS:
            raise ConfigError(f"plant={self.plant!r} is not one of {PLANTS}")
        for name in ("latency", "sigma_q", "sigma_qd"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"{name}={v!r} must be a finite number >= 0")
        if self.plant == "mujoco" and (self.latency > 0 or self.sigma_q > 0 or self.sigma_qd > 0):
            raise ConfigError(f"latency={self.latency!r}, sigma_q={self.sigma_q!r}, sigma_qd={self.sigma_qd!r}: "
                              "sensing perturbations are modelled on the pinocchio plant only")
        if self.link_scales and (len(self.link_scales) != 5 or not all(
                len(s) == 3 and all(math.isfinite(f) and f > 0 for f in s) for s in self.link_scales)):
            raise ConfigError(f"link_scales={self.link_scales!r} must be 5 (mass, inertia, length) triples > 0")
        for name in ("kappa", "phi_dot0", "mu", "rate_hz", "duration"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f"{name}={getattr(self, name)!r} must be finite")
        return self


@dataclass(frozen=True)
class RunResult:
    """What a run did. ``outcome`` is ``success`` or the first reason of :data:`FAILURE_ORDER`.

    ``end_event``: the event that ended the run (``duration`` if none); ``t_end`` s; ``max_phi_g``
    rad (true COG angle); ``peak_torque_ratio``: max over steps and actuators of |tau_cmd| / limit;
    ``singular_steps``: control steps with the active cond > cond_limit; ``max_friction_ratio``:
    max |F_t| / F_n at the pivot while F_n > 0 (the friction the roll needs); ``total_mass`` kg of
    the plant.
    """

    outcome: str
    end_event: str
    t_end: float
    max_phi_g: float
    peak_torque_ratio: float
    singular_steps: int
    max_friction_ratio: float
    total_mass: float
    message: str = ""

    @property
    def success(self) -> bool:
        """True when the outcome is ``success``."""
        return self.outcome == "success"


# -- models --------------------------------------------------------------------------------------
def uniform_scales(mass: float = 1.0, length: float = 1.0, inertia: float | None = None) -> LinkScales:
    """The same (mass, inertia, length) factors on every link; inertia defaults to ``mass * length**2``."""
    i = mass * length * length if inertia is None else inertia
    return tuple((float(mass), float(i), float(length)) for _ in range(5))


def perturbed_model(base: RobotModel, link_scales: LinkScales, cases_path: str | None = None) -> RobotModel:
    """A :class:`RobotModel` whose links are ``base``'s with (mass, inertia, length) scaled, in memory.

    ``link_scales`` follows ``base.robot.loop_links``; the COG distance and offset scale with the
    length. The cases are derived from the perturbed parameters (``build_case`` without URDF
    geometry), so no config file is written or read besides ``cases.yaml``.
    """
    robot = base.robot
    if len(link_scales) != len(robot.loop_links):
        raise ConfigError(f"link_scales={link_scales!r} needs one triple per link of {robot.loop_links}")
    links = dict(robot.links)
    for name, (fm, fi, fl) in zip(robot.loop_links, link_scales, strict=True):
        lp = links[name]
        links[name] = replace(lp, mass=lp.mass * fm, inertia=lp.inertia * fi, length=lp.length * fl,
                              com_distance=lp.com_distance * fl, com_offset=lp.com_offset * fl)
    new_robot = replace(robot, links=links)
    path = cases_path if cases_path is not None else str(config_dir() / "cases.yaml")
    return RobotModel(new_robot, load_cases(new_robot, path))


@lru_cache(maxsize=1)
def nominal_model() -> RobotModel:
    """Table 1's model (the package's config), cached per process."""
    return RobotModel.load()


@lru_cache(maxsize=32)
def plant_model(link_scales: LinkScales) -> RobotModel:
    """The plant's model for ``link_scales`` (the nominal one for ``()``), cached per process."""
    if not link_scales:
        return nominal_model()
    return perturbed_model(nominal_model(), link_scales)


# -- one run -------------------------------------------------------------------------------------
def _outcome(end_event: str, max_phi_g: float, peak_ratio: float, singular: int) -> str:
    if end_event in ("slip", "lift_off", "fell_back"):
        return end_event
    if max_phi_g <= math.pi / 2:
        return "no_pass"
    if end_event != "landed":
        return "no_landing"
    if peak_ratio > 1.0:
        return "saturated"
    if singular > 0:
        return "singular"
    return "success"


def _initial_state(spec: RunSpec, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    q0 = PAPER_Q0.copy()
    qd0 = PAPER_QD0.copy()
    qd0[4] = spec.phi_dot0
    # the plant's own lengths may not close the paper's shape: the robot is placed in the closed
    # shape nearest to it (least squares in the joint angles)
    q0[:4] = kin.project_to_closure(q0[:4], lengths, tol=1e-11)
    return q0, qd0


def run_one(spec: RunSpec) -> RunResult:
    """Simulate ``spec`` and classify it; never raises for a run that goes wrong (outcome ``error``)."""
    spec = spec.validate()
    try:
        if spec.plant == "mujoco":
            return _run_mujoco(spec)
        return _run_pinned(spec)
    except FivebarError as exc:
        mass = plant_model(spec.link_scales).robot.total_mass
        return RunResult("error", "error", math.nan, math.nan, math.nan, 0, math.nan, mass,
                         f"{type(exc).__name__}: {exc}")


def law_params(spec: RunSpec) -> ControlParams:
    """The controller settings of a run: the case's stored plan, or the paper's law with ``kappa``."""
    if not spec.plan:
        return ControlParams(kappa=spec.kappa)
    from fivebar_ros.planning.planner import load_plan

    return load_plan(None, spec.case)


def _run_pinned(spec: RunSpec) -> RunResult:
    """The pinned-pivot plant of :class:`RollingSimulator` (its integrator, projection and events)
    under a controller with the nominal model, fed the (delayed, noisy) plant state."""
    ctrl_cm = nominal_model().case_model(spec.case)
    plant_cm = plant_model(spec.link_scales).case_model(spec.case)
    params = law_params(spec)
    ctrl = SwitchingController(ctrl_cm, params)
    sim = RollingSimulator(plant_cm, None, SimConfig(rate_hz=spec.rate_hz, duration=spec.duration, mu=spec.mu))
    cfg = sim.config
    q, qd = sim.project(*_initial_state(spec, plant_cm.lengths))
    period = 1.0 / cfg.rate_hz
    n_sub = max(1, int(math.ceil(period / cfg.physics_dt - 1e-9)))
    dt = period / n_sub
    n_steps = int(math.floor(cfg.duration * cfg.rate_hz + 1e-9))
    limit = np.asarray(params.torque_limit, dtype=float)
    rng = np.random.default_rng(spec.seed)
    # the plant's state at every integrator step (time i * dt), for the delayed observation
    hist_q: list[np.ndarray] = [q.copy()]
    hist_qd: list[np.ndarray] = [qd.copy()]
    mass, g = plant_cm.mass, plant_cm.gravity_vector
    max_phi_g, peak_ratio, singular, max_fr = -math.inf, 0.0, 0, 0.0
    end_event, t = "duration", 0.0
    for k in range(n_steps + 1):
        t = k * period
        q_obs, qd_obs = _observe(hist_q, hist_qd, t - spec.latency, dt)
        if spec.sigma_q > 0 or spec.sigma_qd > 0:
            noise = rng.standard_normal(10)
            q_obs = q_obs + spec.sigma_q * noise[:5]
            qd_obs = qd_obs + spec.sigma_qd * noise[5:]
        step = ctrl.step(t, q_obs, qd_obs, ctrl_cm.terms(q_obs, qd_obs))
        tau_model = plant_cm.torque_columns @ step.torque
        # the floor's reaction from the plant's own accelerations under the torque sent (Newton
        # for the whole robot), not from the controller's prediction: they differ under mismatch
        qdd, _ = sim.accelerations(q, qd, tau_model)
        terms = plant_cm.terms(q, qd)
        reaction = mass * (terms.jcom @ qdd + terms.com_drift - g)
        event = sim.check_events(q, step, reaction)
        max_phi_g = max(max_phi_g, terms.phi_g)
        peak_ratio = max(peak_ratio, float(np.max(np.abs(step.torque_commanded) / limit)))
        singular += int(step.singular)
        if reaction[1] > 0:
            max_fr = max(max_fr, abs(float(reaction[0])) / float(reaction[1]))
        if event in TERMINAL_EVENTS:
            end_event = event
            break
        if k == n_steps:
            break
        for _ in range(n_sub):
            q, qd = sim.rk4(q, qd, tau_model, dt)
            q, qd = sim.project(q, qd, sim._last_M)  # the last RK4 stage's inertia, as run() does
            hist_q.append(q.copy())
            hist_qd.append(qd.copy())
    return RunResult(_outcome(end_event, max_phi_g, peak_ratio, singular), end_event, t, max_phi_g,
                     peak_ratio, singular, max_fr, plant_model(spec.link_scales).robot.total_mass)


def _observe(hist_q: list[np.ndarray], hist_qd: list[np.ndarray], t_obs: float, dt: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """The plant state at ``t_obs`` s, linearly interpolated between integrator steps (the initial
    state before 0)."""
    if t_obs <= 0.0:
        return hist_q[0], hist_qd[0]
    x = t_obs / dt
    i = int(math.floor(x + 1e-9))
    if i >= len(hist_q) - 1:
        return hist_q[-1], hist_qd[-1]
    f = x - i
    if f < 1e-9:
        return hist_q[i], hist_qd[i]
    return (1 - f) * hist_q[i] + f * hist_q[i + 1], (1 - f) * hist_qd[i] + f * hist_qd[i + 1]


def _run_mujoco(spec: RunSpec) -> RunResult:
    """The MuJoCo plant with floor friction ``mu`` (contact slip and lift-off simulated)."""
    from fivebar_ros.sim.mujoco_model import MujocoParams
    from fivebar_ros.sim.mujoco_plant import MujocoPlant, run_plant

    rm = plant_model(spec.link_scales)
    ctrl_cm = nominal_model().case_model(spec.case)
    params = law_params(spec)
    q0, qd0 = _initial_state(spec, rm.case_model(spec.case).lengths)
    plant = MujocoPlant(rm, spec.case, q0=q0, qd0=qd0, params=MujocoParams(mu=spec.mu))
    log = run_plant(plant, SwitchingController(ctrl_cm, params), spec.rate_hz, spec.duration)
    end_event = "duration"
    for _, ev in log.contact_events:
        if ev in MUJOCO_FAILURE_EVENTS:
            end_event = "lift_off" if ev == "touch_down" else ev
            break
        if ev in ("landed", "fell_back"):
            end_event = ev
            break
    limit = np.asarray(params.torque_limit, dtype=float)
    peak = float(np.max(np.abs(np.asarray(log.torque_commanded)) / limit))
    cond = np.asarray(log.cond, dtype=float)
    singular = int(np.sum(np.isfinite(cond) & (cond > params.cond_limit)))
    # the friction the roll needs: rows before the first contact event (the landing row's pivot
    # force carries the impact, which saturates the cone whatever mu is)
    n_roll = next((i for i, e in enumerate(log.event) if e), len(log.event))
    pf = np.asarray(log.pivot_force, dtype=float).reshape(-1, 2)[:n_roll]
    loaded = np.isfinite(pf[:, 0]) & (pf[:, 0] > 0)
    max_fr = float(np.max(np.abs(pf[loaded, 1]) / pf[loaded, 0])) if np.any(loaded) else math.nan
    max_phi_g = float(np.max(log.phi_g))
    return RunResult(_outcome(end_event, max_phi_g, peak, singular), end_event, float(log.t[-1]), max_phi_g,
                     peak, singular, max_fr, rm.robot.total_mass)


# -- sweeps --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MapSpec:
    """A 2-D map: ``specs[i * len(x) + j]`` is the run at (x[j], y[i]); ``paper`` the marked point.

    ``x``/``y`` are in the display units of ``x_label``/``y_label``.
    """

    name: str
    title: str
    x_label: str
    y_label: str
    x: tuple[float, ...]
    y: tuple[float, ...]
    specs: tuple[RunSpec, ...]
    paper: tuple[float, float]
    results: tuple[RunResult, ...] = field(default=())


def _grid(lo: float, hi: float, n: int) -> tuple[float, ...]:
    if n < 1:
        raise ConfigError(f"n={n!r}: a map needs at least one value per axis")
    return tuple(float(v) for v in np.linspace(lo, hi, n)) if n > 1 else (float(lo),)


def kappa_map(n: int = 9, kappa: tuple[float, float] = (0.2, 1.0),
              phi_dot0_deg: tuple[float, float] = (36.0, 100.0)) -> MapSpec:
    """(kappa, phi_dot0) on the nominal pinned plant; phi_dot0 in deg/s on the axis (the default
    ranges put the paper's point on the grid for n = 5 and 9)."""
    xs, ys = _grid(*kappa, n), _grid(*phi_dot0_deg, n)
    specs = tuple(RunSpec(kappa=x, phi_dot0=math.radians(y)) for y in ys for x in xs)
    return MapSpec("kappa", "kappa x initial rate", "kappa", "phi_dot0 (deg/s)", xs, ys, specs,
                   (PAPER_KAPPA, math.degrees(PAPER_PHI_DOT0)))


def mismatch_map(n: int = 9, box: float = MISMATCH_BOX) -> MapSpec:
    """Plant mass scale x length scale (every link alike, inertia ~ m l^2) in [1 - box, 1 + box]."""
    xs, ys = _grid(1 - box, 1 + box, n), _grid(1 - box, 1 + box, n)
    specs = tuple(RunSpec(link_scales=uniform_scales(mass=x, length=y)) for y in ys for x in xs)
    return MapSpec("mismatch", "plant vs controller model (kappa 0.8)", "plant mass scale",
                   "plant length scale", xs, ys, specs, (1.0, 1.0))


def sensing_map(n: int = 9, latency_ms: tuple[float, float] = (0.0, 20.0),
                sigma_q_deg: tuple[float, float] = (0.0, 0.5), seed: int = 0) -> MapSpec:
    """Latency (ms on the axis) x angle noise sigma_q (deg; sigma_qd = NOISE_RATE_RATIO sigma_q)."""
    xs, ys = _grid(*latency_ms, n), _grid(*sigma_q_deg, n)
    seeds = np.random.SeedSequence(seed).generate_state(len(xs) * len(ys))
    specs = tuple(RunSpec(latency=x * 1e-3, sigma_q=math.radians(y), sigma_qd=NOISE_RATE_RATIO * math.radians(y),
                          seed=int(seeds[i * len(xs) + j]))
                  for i, y in enumerate(ys) for j, x in enumerate(xs))
    return MapSpec("sensing", f"latency x noise (sigma_qd = {NOISE_RATE_RATIO:g}/s sigma_q)", "latency (ms)",
                   "sigma_q (deg)", xs, ys, specs, (0.0, 0.0))


def friction_map(n: int = 9, mu: tuple[float, float] = (0.1, 1.0), kappa: tuple[float, float] = (0.2, 1.0),
                 plant: str = "mujoco") -> MapSpec:
    """Floor friction mu x kappa, on the MuJoCo plant by default (``plant='pinocchio'``: the flag)."""
    xs, ys = _grid(*mu, n), _grid(*kappa, n)
    specs = tuple(RunSpec(mu=x, kappa=y, plant=plant) for y in ys for x in xs)
    return MapSpec("friction", f"floor friction x kappa ({plant} plant)", "mu", "kappa", xs, ys, specs,
                   (PAPER_MU, PAPER_KAPPA))


#: the link parameters :func:`mismatch_sample` can perturb, in RunSpec.link_scales order
SAMPLE_PARAMETERS = ("mass", "inertia", "length")


def mismatch_sample(n: int = 64, box: float = MISMATCH_BOX, seed: int = 0,
                    vary: tuple[str, ...] = SAMPLE_PARAMETERS, base: RunSpec | None = None) -> tuple[RunSpec, ...]:
    """``n`` plants with each link's parameters in ``vary`` (of mass, inertia, length) drawn
    uniformly in [1 - box, 1 + box] (independently per link; seeded), the others nominal, at the
    paper's point (or ``base``'s settings, e.g. a stored plan). The draw is the same whatever ``vary``
    is, so samples differ only in what varies."""
    if n < 1:
        raise ConfigError(f"n={n!r} must be >= 1")
    bad = [v for v in vary if v not in SAMPLE_PARAMETERS]
    if bad or not vary:
        raise ConfigError(f"vary={vary!r} must be a non-empty subset of {SAMPLE_PARAMETERS}")
    rng = np.random.default_rng(seed)
    f = rng.uniform(1 - box, 1 + box, size=(n, 5, 3))
    for k, name in enumerate(SAMPLE_PARAMETERS):
        if name not in vary:
            f[:, :, k] = 1.0
    base = base if base is not None else RunSpec()
    return tuple(replace(base, link_scales=tuple((float(a), float(b), float(c)) for a, b, c in run)) for run in f)


@contextmanager
def open_executor(cluster: str | None = None, workers: int | None = None) -> Iterator[cf.Executor]:
    """The futures interface of every sweep: a local process pool (``cluster=None``, ``workers``
    processes, default: one per CPU), or the Dask ``distributed`` scheduler at ``cluster``
    (``tcp://host:port``) through its ``concurrent.futures`` executor. Dask is imported only here."""
    if cluster is None:
        with cf.ProcessPoolExecutor(max_workers=workers) as pool:
            yield pool
        return
    try:
        from distributed import Client  # type: ignore[import-untyped,unused-ignore]
    except ImportError as exc:
        raise ConfigError(f"--cluster {cluster!r} needs the 'distributed' package: {exc}") from exc
    try:
        client = Client(cluster)
    except (OSError, TimeoutError, ValueError) as exc:  # unreachable or malformed address
        raise ConfigError(f"cannot connect to the Dask scheduler {cluster!r}: {exc}") from exc
    try:
        # pure=False: every submit runs (two equal specs are two runs, as in the process pool)
        yield client.get_executor(pure=False)
    finally:
        client.close()


def run_specs(specs: Sequence[RunSpec], executor: cf.Executor, progress: bool = True,
              desc: str = "runs") -> list[RunResult]:
    """Run ``specs`` on ``executor``; results in the order of ``specs`` (tqdm bar on stderr)."""
    return progress_map(run_one, specs, executor, progress, desc)


def progress_map(fn: Callable[[Any], Any], specs: Sequence[Any], executor: cf.Executor, progress: bool = True,
                 desc: str = "runs") -> list[Any]:
    """``fn`` over ``specs`` on ``executor`` (a picklable module-level ``fn``); results in the order of
    ``specs`` (tqdm bar on stderr)."""
    futures: dict[Any, int] = {executor.submit(fn, s): i for i, s in enumerate(specs)}
    out: list[Any | None] = [None] * len(specs)
    bar = None
    if progress:
        try:
            from tqdm import tqdm  # type: ignore[import-untyped,unused-ignore]
        except ImportError:  # a core-only install (pip install . without tqdm): no bar, same results
            tqdm = None
        if tqdm is not None:
            bar = tqdm(total=len(specs), desc=desc, unit="run")
    try:
        for fut in cf.as_completed(futures):
            out[futures[fut]] = fut.result()
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return [r for r in out if r is not None]


def run_map(spec: MapSpec, executor: cf.Executor, progress: bool = True) -> MapSpec:
    """``spec`` with its results filled in."""
    return replace(spec, results=tuple(run_specs(spec.specs, executor, progress, desc=spec.name)))


def success_fraction(results: Sequence[RunResult]) -> float:
    """Fraction of successful runs (nan for none)."""
    return float(np.mean([r.success for r in results])) if results else math.nan


#: outcomes that passed 90 deg and landed without slip or lift-off, whatever the torque and cond
LANDED_OUTCOMES = ("success", "saturated", "singular")


def landed_fraction(results: Sequence[RunResult]) -> float:
    """Fraction of runs that passed 90 deg and landed, counting saturated or singular ones too (nan for none)."""
    return float(np.mean([r.outcome in LANDED_OUTCOMES for r in results])) if results else math.nan


# -- output --------------------------------------------------------------------------------------
OUTCOME_COLORS = {"success": "#2ca02c", "error": "#000000", "slip": "#9467bd", "lift_off": "#8c564b",
                  "fell_back": "#d62728", "no_pass": "#ff7f0e", "no_landing": "#bcbd22",
                  "saturated": "#1f77b4", "singular": "#7f7f7f"}


def plot_map(m: MapSpec, path: str) -> None:
    """A categorical heatmap of the outcomes with the paper's point marked (PNG, matplotlib Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    if len(m.results) != len(m.specs):
        raise ConfigError(f"map {m.name!r} has {len(m.results)} results for {len(m.specs)} runs")
    codes = np.array([OUTCOMES.index(r.outcome) for r in m.results]).reshape(len(m.y), len(m.x))
    cmap = ListedColormap([OUTCOME_COLORS[o] for o in OUTCOMES])
    fig, ax = plt.subplots(figsize=(6.4, 5.0))
    ax.imshow(codes, origin="lower", cmap=cmap, vmin=-0.5, vmax=len(OUTCOMES) - 0.5, aspect="auto",
              extent=_extent(m.x, m.y), interpolation="nearest")
    ax.plot(*m.paper, marker="*", color="white", markeredgecolor="black", markersize=16, linestyle="none",
            label="paper's point")
    present = [o for o in OUTCOMES if np.any(codes == OUTCOMES.index(o))]
    handles: list[Any] = [Patch(color=OUTCOME_COLORS[o], label=o) for o in present]
    handles.append(ax.lines[0])
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ax.set_xlabel(m.x_label)
    ax.set_ylabel(m.y_label)
    ax.set_title(f"{m.title}\nsuccess {100 * success_fraction(m.results):.0f} % of {len(m.results)} runs",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _extent(x: tuple[float, ...], y: tuple[float, ...]) -> tuple[float, float, float, float]:
    def edges(v: tuple[float, ...]) -> tuple[float, float]:
        h = (v[1] - v[0]) / 2 if len(v) > 1 else 0.5
        return v[0] - h, v[-1] + h

    return (*edges(x), *edges(y))


def plot_sample(specs: Sequence[RunSpec], results: Sequence[RunResult], path: str,
                vary: tuple[str, ...] = SAMPLE_PARAMETERS) -> None:
    """The random mismatch sample: total-mass factor x mean length (or inertia, if the lengths are
    nominal) factor, coloured by outcome."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    base = nominal_model().robot
    m0 = base.total_mass
    fig, ax = plt.subplots(figsize=(6.4, 5.0))
    k = 2 if "length" in vary else 1
    for o in OUTCOMES:
        pts = [(r.total_mass / m0, float(np.mean([s[k] for s in sp.link_scales])))
               for sp, r in zip(specs, results, strict=True) if r.outcome == o]
        if pts:
            xs, ys = zip(*pts, strict=True)
            ax.scatter(xs, ys, color=OUTCOME_COLORS[o], label=f"{o} ({len(pts)})", s=25, edgecolors="k",
                       linewidths=0.3)
    ax.plot(1.0, 1.0, marker="*", color="white", markeredgecolor="black", markersize=16, linestyle="none",
            label="paper's point")
    ax.set_xlabel("plant total mass / nominal")
    ax.set_ylabel(f"plant mean {SAMPLE_PARAMETERS[k]} factor")
    ax.set_title(f"random +-{100 * MISMATCH_BOX:.0f} % mismatch ({', '.join(vary)} per link)\n"
                 f"success {100 * success_fraction(results):.0f} % of {len(results)} plants", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_map_csv(m: MapSpec, path: str) -> None:
    """The map's cells as CSV: x, y (display units), outcome and the margins (SI)."""
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("x,y,outcome,end_event,t_end,max_phi_g,peak_torque_ratio,singular_steps,max_friction_ratio,"
                 "total_mass\n")
        for idx, r in enumerate(m.results):
            i, j = divmod(idx, len(m.x))
            fh.write(f"{m.x[j]:.6g},{m.y[i]:.6g},{r.outcome},{r.end_event},{r.t_end:.6g},{r.max_phi_g:.6g},"
                     f"{r.peak_torque_ratio:.6g},{r.singular_steps},{r.max_friction_ratio:.6g},{r.total_mass:.6g}\n")


# -- success over an uncertainty set --------------------------------------------------------------
#: the laws measured over a set: the paper's law (kappa 0.8 at 500 Hz, 1.5 s per step, every case),
#: the stored plans (config/plans.yaml: the case's plan for a single step, the stored sequence for the
#: full turn, at the plans' 1 kHz), and the plans with the control layer's feedback when it has one
SET_LAWS = ("paper", "plans", "plans_feedback")
#: the single-step cases and the full turn (5 landings from case A)
SET_CASES = ("A", "B", "C", "D", "turn")
TURN_STEPS = 5
#: N m, the motors' torque bound of the success definition (the applied torque, gain included)
SET_TORQUE_LIMIT = 6.0
#: z of a two-sided 95 % interval
Z95 = 1.959963984540054


@dataclass(frozen=True)
class SampleRun:
    """One run over an uncertainty set: sample ``k`` of ``seed`` of set ``set_name`` of the file
    ``uncertainty`` (the plant), the law (:data:`SET_LAWS`), the case (:data:`SET_CASES`: one step of a
    case from the Sec. 4.1 start in its labels, or ``turn``) and the plant kind (:data:`PLANTS`)."""

    uncertainty: str
    set_name: str
    seed: int
    k: int
    law: str
    case: str
    plant: str = "pinocchio"
    #: the plans file of the plan laws ("": the package's config/plans.yaml); a given file's plans run
    #: with the limits each was made for (a plan made for a torque margin keeps its own clamp)
    plans_file: str = ""
    #: whether the pinned plant applies the sample's sensor and command latencies (jitter seeded by k)
    latency: bool = False
    #: the controller's floor guard (``ControlParams.friction_limit``; 0: off) laid over every law
    friction_limit: float = 0.0
    #: None: the driver knows no motor gain (each motor applies its sample's gain times the torque
    #: sent). A fraction: each motor's gain identified to within it (the bring-up's fivebar-identify,
    #: written to the driver's ``torque_gain``): the driver divides each command by its identified
    #: gain, and every law's clamp is :data:`SET_TORQUE_LIMIT` (1 - it) (:func:`calibrated_plant`)
    identified_gain_error: float | None = None
    #: s, with the floor guard: the landing guard's horizon (``ControlParams.landing_horizon``; 0: off)
    landing_horizon: float = 0.0


@dataclass(frozen=True)
class SampleResult:
    """What one :class:`SampleRun` did: ``outcome`` ``success`` or the reason it failed (the first
    failing step's end, else ``torque`` (applied motor torque > the bound) or ``singular``); the
    landings, the peak applied and sent motor torques (N m), the singular steps, and whether it
    would have succeeded with the bound on the torque sent instead of the torque applied."""

    run: SampleRun
    outcome: str
    landings: int
    peak_applied: float
    peak_sent: float
    singular_steps: int
    success_sent_limit: bool
    message: str = ""

    @property
    def success(self) -> bool:
        """True when the outcome is ``success``."""
        return self.outcome == "success"


@lru_cache(maxsize=4)
def _uncertainty_set(path: str, name: str) -> Any:
    from fivebar_ros.model.plant_description import UncertaintySet

    return UncertaintySet.from_yaml(path, name, nominal_model().robot)


def sample_runs(uncertainty: str, set_name: str, samples: int, seed: int, laws: Sequence[str] = SET_LAWS[:2],
                cases: Sequence[str] = SET_CASES, plant: str = "pinocchio", plans_file: str = "",
                latency: bool = False, friction_limit: float = 0.0,
                identified_gain_error: float | None = None, landing_horizon: float = 0.0) -> list[SampleRun]:
    """Every (sample, law, case) run, samples outermost; the set is read once here so that a bad file
    fails before any run starts (:class:`ConfigError`). ``friction_limit``: the floor guard of every
    run's controller (0: off); ``identified_gain_error``: see :class:`SampleRun`."""
    ControlParams(friction_limit=friction_limit, landing_horizon=landing_horizon).validate()  # a bad one fails here
    if identified_gain_error is not None and not (0.0 <= identified_gain_error < MAX_GAIN_ERROR):
        raise ConfigError(f"identified_gain_error={identified_gain_error!r} must be a fraction in "
                          f"[0, {MAX_GAIN_ERROR}) (e.g. 0.005: gains identified within 0.5 %)")
    _uncertainty_set(uncertainty, set_name)
    bad = [x for x in laws if x not in SET_LAWS] + [c for c in cases if c not in SET_CASES]
    if bad or plant not in PLANTS:
        raise ConfigError(f"unknown law/case/plant {bad or plant!r}; laws {SET_LAWS}, cases {SET_CASES}, plants {PLANTS}")
    if plans_file and not Path(plans_file).is_file():
        raise ConfigError(f"plans file {plans_file!r} does not exist")
    if latency and plant != "pinocchio":
        raise ConfigError(f"latency: only the pinned plant ('pinocchio') applies the latencies offline, not {plant!r}")
    return [SampleRun(uncertainty, set_name, seed, k, law, case, plant, plans_file, latency, friction_limit,
                      identified_gain_error, landing_horizon)
            for k in range(samples) for law in laws for case in cases]


#: an identified gain's error bound must be below this fraction (beyond it nothing was identified)
MAX_GAIN_ERROR = 0.5
#: the stream of the identified gains' errors (one generator per (seed, sample), apart from the set's)
GAIN_ERROR_STREAM = 0x6761696E


def calibrated_plant(plant: Any, run: SampleRun) -> Any:  # noqa: ANN401 - a PlantDescription
    """The plant as the controller meets it through a driver that divides each command by the
    motor's identified gain ``g (1 + e)``, ``e`` uniform within ``run.identified_gain_error`` (seeded
    by the run's seed and sample): each motor's effective gain ``1 / (1 + e)``. None: ``plant``."""
    if run.identified_gain_error is None:
        return plant
    rng = np.random.default_rng([run.seed, run.k, GAIN_ERROR_STREAM])
    e = run.identified_gain_error
    joints = plant.robot.actuated_joints
    return replace(plant, torque_gain={j: 1.0 / (1.0 + float(rng.uniform(-e, e))) for j in joints})


def _calibrated_clamp(run: SampleRun) -> float | None:
    """N m, every law's clamp with identified gains, or None: :data:`SET_TORQUE_LIMIT` (1 - e), so that a
    motor whose gain is identified ``e`` low (effective gain at most 1 / (1 - e)) applies at most the
    bound."""
    e = run.identified_gain_error
    return None if e is None else SET_TORQUE_LIMIT * (1.0 - e)


def _set_law(run: SampleRun) -> tuple[Any, SimConfig, int]:
    """(params_for_step, the simulation settings, steps) of a run's law."""
    from fivebar_ros.control import plans as store

    steps = TURN_STEPS if run.case == "turn" else 1
    cap = _calibrated_clamp(run)
    if run.law == "paper":
        paper = ControlParams(kappa=PAPER_KAPPA, friction_limit=run.friction_limit,
                              landing_horizon=run.landing_horizon if run.friction_limit > 0.0 else 0.0)
        if cap is not None:
            paper = paper.with_(torque_limit=(cap, cap))
        return (lambda _k, _c, _q, _qd, _l: paper), SimConfig(rate_hz=500.0, duration=1.5 * steps), steps
    limits = store.Limits()
    config = SimConfig(rate_hz=limits.rate_hz, duration=limits.duration * steps, mu=limits.mu)
    first = "A" if run.case == "turn" else run.case
    sequence = list(_stored_sequence(run.law, first, run.plans_file)) if steps > 1 else []
    floor = ({"friction_limit": run.friction_limit, "landing_horizon": run.landing_horizon}
             if run.friction_limit > 0.0 else None)
    law = store.sequence_law(sequence, lambda case: _stored_plan(run.law, case, run.plans_file), floor=floor)
    if cap is None:
        return law, config, steps

    def clamped(k: int, case: str, q: Any, qd: Any, lying: bool) -> ControlParams:
        params = law(k, case, q, qd, lying)  # a plan made for a margin keeps its own, smaller clamp
        return params.with_(torque_limit=tuple(min(float(t), cap) for t in params.torque_limit))

    return clamped, config, steps


def _plans_options(law: str) -> dict[str, Any]:
    """The plans store's options of a law: the stored feedback along the plan for ``plans_feedback``."""
    if law != "plans_feedback":
        return {}
    if not tracking_available():
        raise ConfigError("the control layer has no tracking option: no 'plans_feedback' law")
    return {"tracking": True}


@lru_cache(maxsize=16)
def _stored_plan(law: str, case: str, plans_file: str = "") -> ControlParams:
    """The stored plan of ``case`` for ``law``, read once per process (the plans file is large)."""
    from fivebar_ros.control import plans as store

    path, limits = (Path(plans_file), None) if plans_file else (store.default_plans_path(), store.Limits())
    return store.load_plan(path, case, limits, allow_infeasible=True, **_plans_options(law))


@lru_cache(maxsize=8)
def _stored_sequence(law: str, first: str, plans_file: str = "") -> tuple[Any, ...]:
    """The stored per-step plans from ``first`` for ``law``, read once per process."""
    from fivebar_ros.control import plans as store

    path, limits = (Path(plans_file), None) if plans_file else (store.default_plans_path(), store.Limits())
    return tuple(store.load_step_plans(path, first, limits, allow_infeasible=True, **_plans_options(law)))


def tracking_available() -> bool:
    """Whether the control layer offers the feedback along the plans (``ControlParams.tracking`` and
    the plans store's ``tracking`` option)."""
    import inspect

    from fivebar_ros.control import plans as store

    return ("tracking_gains" in getattr(ControlParams, "__dataclass_fields__", {})
            and "tracking" in inspect.signature(store.load_plan).parameters)


def run_sample(run: SampleRun) -> SampleResult:
    """Run one :class:`SampleRun`: the controller on the nominal model, the plant the set's sample k
    (its links, torque gains, joint friction and floor mu; with ``run.latency`` its sensor and command
    latencies, the jitter drawn from seed k; no estimator offline, so no encoder or gyro errors; with
    ``run.identified_gain_error`` its gains as the driver's calibration leaves them). Never
    raises for a run that goes wrong (outcome ``error`` with the message)."""
    from fivebar_ros.sim.multistep import roll
    from fivebar_ros.sim.simulator import plant_config

    try:
        plant = calibrated_plant(_uncertainty_set(run.uncertainty, run.set_name).sample(run.k, run.seed), run)
        law, config, steps = _set_law(run)
        config = replace(plant_config(config, plant, latency=run.latency), latency_seed=run.k)
        prm = _plant_robot_model(run)
        case = "A" if run.case == "turn" else run.case
        q0, qd0 = _initial_state(RunSpec(case=case), prm.case_model(case).lengths)
        if run.plant == "mujoco":
            from fivebar_ros.sim.mujoco_plant import MujocoPlant, roll_mujoco

            mp = MujocoPlant.from_description(plant, case, q0=q0, qd0=qd0, params=_mujoco_params(config.mu))
            result = roll_mujoco(mp, nominal_model(), steps, config.rate_hz, config.duration, law)
        else:
            result = roll(nominal_model(), case, q0, qd0, steps, config, params_for_step=law, plant_model=prm)
        return classify_roll(run, result, steps, config.torque_gain)
    except FivebarError as exc:
        return SampleResult(run, "error", 0, math.nan, math.nan, 0, False, f"{type(exc).__name__}: {exc}")


def _mujoco_params(mu: float) -> Any:
    """MuJoCo settings with floor friction ``mu`` (imported lazily: MuJoCo is optional)."""
    from fivebar_ros.sim.mujoco_model import MujocoParams

    return MujocoParams(mu=float(mu))


@lru_cache(maxsize=8)
def _plant_robot_model(run: SampleRun) -> RobotModel:
    """The sample's rigid-body model, cached per process by (file, set, seed, k) (the law and case vary)."""
    return _uncertainty_set(run.uncertainty, run.set_name).sample(run.k, run.seed).robot_model()


def classify_roll(run: SampleRun, result: Any, steps: int, torque_gain: tuple[float, float]) -> SampleResult:
    """Success as the set measurement defines it: ``steps`` landings, every step ``landed`` (no slip,
    lift-off, fall-back, other vertex or impact slip), no singular step, and the applied motor torque
    (sent x gain) within :data:`SET_TORQUE_LIMIT` at every tick (clamping allowed: the outcome counts)."""
    gain = np.asarray(torque_gain, dtype=float)
    sent = [np.abs(np.asarray(s.log.torque, dtype=float)) for s in result.segments]
    peak_sent = float(max((float(np.max(a)) for a in sent if a.size), default=0.0))
    peak_applied = float(max((float(np.max(a * gain)) for a in sent if a.size), default=0.0))
    singular = int(sum(s.singular_steps for s in result.steps))
    failing = next((s.end for s in result.steps if s.end not in ("landed", "steps")), None)
    if result.landings < steps:
        outcome = failing or str(result.end)
    elif singular > 0:
        outcome = "singular"
    elif peak_applied > SET_TORQUE_LIMIT + 1e-9:
        outcome = "torque"
    else:
        outcome = "success"
    ok_sent = result.landings >= steps and singular == 0 and peak_sent <= SET_TORQUE_LIMIT + 1e-9
    return SampleResult(run, outcome, int(result.landings), peak_applied, peak_sent, singular, ok_sent)


def wilson_lower(successes: int, runs: int, z: float = Z95) -> float:
    """The Wilson score interval's lower bound of a success fraction (95 % two-sided by default)."""
    if runs <= 0:
        return 0.0
    p = successes / runs
    den = 1.0 + z * z / runs
    centre = p + z * z / (2 * runs)
    half = z * math.sqrt(p * (1.0 - p) / runs + z * z / (4 * runs * runs))
    return max(0.0, (centre - half) / den)


#: outcomes decided over the whole run, not by a step's end (:func:`classify_roll`)
RUN_OUTCOMES = ("torque", "singular", "error")


def step_cases(first: str, steps: int) -> list[str]:
    """The contact cases of steps 1..``steps`` from ``first`` (each landing's ``next_case``)."""
    model, out = nominal_model(), [first]
    while len(out) < steps:
        out.append(model.case(out[-1]).next_case)
    return out


def first_failures(results: Sequence[SampleResult]) -> dict[str, int]:
    """The failed runs by where they first failed, most first: ``step K (CASE): outcome`` for a run
    that ended in a step (after K - 1 landings), the outcome alone for one judged over the whole run
    (:data:`RUN_OUTCOMES`)."""
    counts: dict[str, int] = {}
    for r in results:
        if r.success:
            continue
        key = r.outcome
        if r.outcome not in RUN_OUTCOMES:
            turn = r.run.case == "turn"
            step = min(r.landings, (TURN_STEPS if turn else 1) - 1) + 1
            case = step_cases("A" if turn else r.run.case, step)[-1]
            key = f"step {step} ({case}): {r.outcome}"
        counts[key] = counts.get(key, 0) + 1
    return dict(sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])))


def summarize_set(results: Sequence[SampleResult]) -> dict[str, Any]:
    """Per law and case: runs, successes, fraction, Wilson 95 % lower bound, outcomes by reason and by
    the step where each run first failed (:func:`first_failures`), the successes with the bound on
    the sent torque instead, and the failing sample indices (to re-run)."""
    out: dict[str, Any] = {}
    for law in SET_LAWS:
        for case in SET_CASES:
            rs = [r for r in results if r.run.law == law and r.run.case == case]
            if not rs:
                continue
            n, s = len(rs), sum(r.success for r in rs)
            reasons: dict[str, int] = {}
            for r in rs:
                reasons[r.outcome] = reasons.get(r.outcome, 0) + 1
            out.setdefault(law, {})[case] = {
                "runs": n, "successes": s, "fraction": s / n, "wilson_lower_95": wilson_lower(s, n),
                "outcomes": dict(sorted(reasons.items(), key=lambda kv: -kv[1])),
                "first_failures": first_failures(rs),
                "successes_with_sent_torque_bound": sum(r.success_sent_limit for r in rs),
                "failed_samples": sorted(r.run.k for r in rs if not r.success),
                "errors": sorted({r.message for r in rs if r.outcome == "error"})[:3],
            }
    return out


def dimension_effects(results: Sequence[SampleResult], law: str, case: str) -> list[tuple[str, float]]:
    """Per uncertainty dimension the correlation of its drawn value with success (point-biserial,
    over the runs of ``law`` and ``case``), largest magnitude first: which parameter breaks it."""
    rs = [r for r in results if r.run.law == law and r.run.case == case and r.outcome != "error"]
    if len(rs) < 3:
        return []
    u = _uncertainty_set(rs[0].run.uncertainty, rs[0].run.set_name)
    y = np.array([float(r.success) for r in rs])
    vals = [u.sample_values(r.run.k, r.run.seed) for r in rs]
    out = []
    for d in u.dimensions:
        x = np.array([v[d.name] for v in vals])
        if np.std(x) == 0.0 or np.std(y) == 0.0:  # nothing varies: no effect to read
            out.append((d.name, 0.0))
            continue
        out.append((d.name, round(float(np.corrcoef(x, y)[0, 1]), 3)))
    return sorted(out, key=lambda kv: -abs(kv[1]))


def plot_set_dimensions(results: Sequence[SampleResult], law: str, path: str) -> None:
    """PNG of success against each uncertainty dimension for ``law``: one panel per dimension, x its
    drawn value (the set's units), one row of points per case (filled: success, open: failure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rs = [r for r in results if r.run.law == law and r.outcome != "error"]
    if not rs:
        return
    u = _uncertainty_set(rs[0].run.uncertainty, rs[0].run.set_name)
    dims = u.dimensions
    ncol = 8
    nrow = math.ceil(len(dims) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(2.3 * ncol, 1.45 * nrow), squeeze=False)
    cases = [c for c in SET_CASES if any(r.run.case == c for r in rs)]
    values = {k: u.sample_values(k, rs[0].run.seed) for k in sorted({r.run.k for r in rs})}
    for ax, d in zip(axes.flat, dims, strict=False):
        for row, case in enumerate(cases):
            cr = [r for r in rs if r.run.case == case]
            x = np.array([values[r.run.k][d.name] for r in cr])
            ok = np.array([r.success for r in cr])
            ax.scatter(x[ok], np.full(ok.sum(), row), s=6, c="tab:green")
            ax.scatter(x[~ok], np.full((~ok).sum(), row), s=6, facecolors="none", edgecolors="tab:red",
                       linewidths=0.6)
        ax.set_yticks(range(len(cases)), cases, fontsize=6)
        ax.set_ylim(-0.7, len(cases) - 0.3)
        ax.set_title(d.name.replace("links.", "").replace("joints.", "j.").replace("_joint", ""), fontsize=7)
        ax.tick_params(axis="x", labelsize=6)
    for ax in list(axes.flat)[len(dims):]:
        ax.axis("off")
    fig.suptitle(f"success (filled) against each uncertainty dimension: law {law!r}, set {u.name!r}, "
                 f"{len(values)} samples", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=60)
    plt.close(fig)
    try:  # 16 colours are all the figure has: a fifth of the file (Pillow comes with matplotlib)
        from PIL import Image

        Image.open(path).convert("RGB").quantize(colors=16).save(path, optimize=True)
    except ImportError:  # pragma: no cover
        pass


#: the columns of :func:`write_set_results` (one row per run; peak torques N m)
SET_RESULT_COLUMNS = ("k", "seed", "law", "case", "plant", "outcome", "landings", "peak_applied", "peak_sent",
                      "singular_steps", "success_sent_limit")


def write_set_results(results: Sequence[SampleResult], path: str) -> None:
    """Every run of a set measurement as CSV (:data:`SET_RESULT_COLUMNS`), so that its figures can be
    recomputed and any failure re-run (``fivebar-sim --uncertainty FILE --sample K --seed S``)."""
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(",".join(SET_RESULT_COLUMNS) + "\n")
        for r in results:
            fh.write(f"{r.run.k},{r.run.seed},{r.run.law},{r.run.case},{r.run.plant},{r.outcome},{r.landings},"
                     f"{r.peak_applied:.6g},{r.peak_sent:.6g},{r.singular_steps},{int(r.success_sent_limit)}\n")
