"""Plans judged over an ensemble of sampled plants: the planner's objective for robots that are not Table 1.

A plan made for the nominal model alone sits at the edge of its limits (case D's uses 0.582 of mu
0.6), and a robot that differs a little from the model slips or falls back. Here a candidate is run
on the nominal plant and on ``samples`` plants drawn from an uncertainty set
(:class:`~fivebar_ros.model.plant_description.UncertaintySet`: links, motor torque gains, joint
friction, floor mu), with the controller on the nominal model as on the robot. Each run is
measured by :func:`~fivebar_ros.planning.evaluation.evaluate_log` against the plan's limits with the
plant's own floor mu, and :func:`combine` makes one :class:`Evaluation` of them: every margin the
worst over the plants (the plan is feasible only when it is feasible on each), the energy their
mean, and the violation the mean of the plants' violations (so that the search follows the whole
ensemble down, not only its worst member).

The torque limit of such a plan applies to the torque the law sends. A motor whose torque constant
is a factor g above nominal applies g times it; a plan made for ``torque_limit = 6 / g_max`` keeps
the applied torque within 6 N m on every motor of the set (:func:`command_limit`).

The ensemble is open loop: the candidates run without the feedback along the plan (designing it
for every candidate costs a linearisation along each trajectory). The feedback designed afterwards
for the stored plan only adds corrections, so these margins are what it starts from.

The plants run through the futures interface of the maps
(:func:`~fivebar_ros.planning.robustness.open_executor`: a process pool or a Dask cluster): each
worker builds a plant once from its (file, set, seed, index) and keeps it.
"""

from __future__ import annotations

import concurrent.futures as cf
import math
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from fivebar_ros.control.law import ControlParams, SwitchingController
from fivebar_ros.control.plans import Limits
from fivebar_ros.errors import ConfigError, FivebarError
from fivebar_ros.model import kinematics as kin
from fivebar_ros.model.dynamics import CaseModel, RobotModel
from fivebar_ros.planning.evaluation import Evaluation, _failed, _PlanningSimulator, evaluate_log
from fivebar_ros.sim.simulator import PAPER_Q0, PAPER_QD0, RollingSimulator, SimConfig, plant_config

#: seed of the ensembles plans are made for: the set measurements (fivebar-robustness) draw with seed
#: 0, so a plan is never measured on the plants it was made for
ENSEMBLE_SEED = 1000
#: N m, the motors' rated torque: the bound on the torque a motor applies
MOTOR_TORQUE_LIMIT = 6.0


@dataclass(frozen=True)
class EnsembleSpec:
    """Which plants a plan is judged on: the nominal one (``include_nominal``) and samples
    ``0 .. samples-1`` of set ``set_name`` of the file ``uncertainty`` drawn with ``seed``
    (:meth:`UncertaintySet.sample`), for the robot of ``config`` (None: the package's); with
    ``latency`` each sampled plant runs with its sensor and command latencies and their jitter (the
    law reads a delayed state, :class:`~fivebar_ros.sim.simulator.Delays`)."""

    uncertainty: str
    set_name: str = "realistic"
    seed: int = 0
    samples: int = 16
    include_nominal: bool = True
    config: str | None = None
    latency: bool = False

    def validate(self) -> EnsembleSpec:
        """Return self, or raise :class:`ConfigError` naming the bad value (the set file is read)."""
        if not isinstance(self.samples, int) or self.samples < 1:
            raise ConfigError(f"ensemble samples={self.samples!r} must be an integer >= 1")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"ensemble seed={self.seed!r} must be an integer >= 0")
        if not Path(self.uncertainty).is_file():
            raise ConfigError(f"ensemble uncertainty file {self.uncertainty!r} does not exist")
        _set(self.uncertainty, self.set_name, self.config)
        return self

    @property
    def members(self) -> list[int]:
        """The plants' indices: -1 for the nominal plant, then the samples."""
        return ([-1] if self.include_nominal else []) + list(range(self.samples))

    def as_dict(self) -> dict[str, Any]:
        """The entry stored with a plan made for this ensemble (the set's file by name)."""
        out: dict[str, Any] = {"uncertainty": Path(self.uncertainty).name, "set": self.set_name, "seed": self.seed,
                               "samples": self.samples, "nominal_included": self.include_nominal}
        if self.latency:
            out["latency"] = True
        return out


@dataclass(frozen=True)
class EnsemblePlant:
    """One plant of the ensemble: its case model, the simulation settings that carry its actuator,
    joint and floor errors, and the Sec. 4.1 start placed in its own closed shape."""

    label: str
    model: CaseModel
    config: SimConfig
    q0: np.ndarray
    qd0: np.ndarray


@lru_cache(maxsize=4)
def _robot(config: str | None) -> RobotModel:
    return RobotModel.load(config) if config else RobotModel.load()


@lru_cache(maxsize=4)
def _set(path: str, name: str, config: str | None) -> Any:
    from fivebar_ros.model.plant_description import UncertaintySet

    return UncertaintySet.from_yaml(path, name, _robot(config).robot)


@lru_cache(maxsize=256)
def ensemble_plant(spec: EnsembleSpec, index: int, case: str, limits: Limits) -> EnsemblePlant:
    """Plant ``index`` of ``spec`` (-1: nominal) in ``case``, simulated at ``limits``' rate and
    duration with its own mu (the nominal plant: ``limits.mu``); cached per process."""
    base = SimConfig(rate_hz=limits.rate_hz, physics_dt=min(1e-3, 1.0 / limits.rate_hz),
                     duration=limits.duration, mu=limits.mu)
    if index < 0:
        model = _robot(spec.config).case_model(case)
        return EnsemblePlant("nominal", model, base, PAPER_Q0.copy(), PAPER_QD0.copy())
    plant = _set(spec.uncertainty, spec.set_name, spec.config).sample(index, spec.seed)
    model = plant.robot_model().case_model(case)
    q0 = PAPER_Q0.copy()
    # the plant's own lengths do not close the paper's shape exactly: the nearest closed shape
    q0[:4] = kin.project_to_closure(q0[:4], model.lengths, tol=1e-11)
    config = replace(plant_config(base, plant, latency=spec.latency), latency_seed=index)
    return EnsemblePlant(f"sample {index}", model, config, q0, PAPER_QD0.copy())


def run_on_plant(law_model: CaseModel, params: ControlParams, limits: Limits, plant: EnsemblePlant,
                 strict: bool) -> Evaluation:
    """``params`` (the controller on ``law_model``) on ``plant``, measured against ``limits`` with the
    plant's mu; a run that breaks the numerics scores as an infeasible failure."""
    params = params.with_(torque_limit=(limits.torque_limit, limits.torque_limit), cond_limit=limits.cond_limit)
    plant_limits = replace(limits, mu=plant.config.mu)
    ctrl = SwitchingController(law_model, params)
    sim = (RollingSimulator(plant.model, ctrl, plant.config) if strict
           else _PlanningSimulator(plant.model, ctrl, plant.config, plant_limits))
    try:
        log = sim.run(plant.q0, plant.qd0)
    except (FivebarError, np.linalg.LinAlgError, FloatingPointError) as exc:
        return _failed(exc)
    return evaluate_log(plant.model, log, plant_limits)


def _judge_member(task: tuple[EnsembleSpec, int, str, ControlParams, Limits, bool]) -> Evaluation:
    """Worker: one plant's evaluation (the plant and the law's model built once per process)."""
    spec, index, case, params, limits, strict = task
    law_model = _robot(spec.config).case_model(case)
    return run_on_plant(law_model, params, limits, ensemble_plant(spec, index, case, limits), strict)


@dataclass
class EnsembleEvaluation(Evaluation):
    """A candidate over the ensemble (:func:`combine`): the margins are the worst over the plants,
    the violation the mean of the plants' violations (0 only when every plant is feasible)."""

    mean_violation: float = 0.0
    plants: int = 1
    feasible_plants: int = 1

    @property
    def violation(self) -> float:
        """The mean of the plants' violations (the search's score; 0: feasible on every plant)."""
        return self.mean_violation

    def as_dict(self) -> dict[str, Any]:
        """The worst plant's figures with the ensemble's counts."""
        out = super().as_dict()
        out.update(ensemble_plants=self.plants, ensemble_feasible=self.feasible_plants,
                   mean_violation=round(self.mean_violation, 5))
        return out


def combine(evaluations: list[Evaluation]) -> EnsembleEvaluation:
    """One evaluation of a candidate over the ensemble (module docstring): each margin the worst over
    the plants, the run's figures those of the worst plant (largest violation), the energy the
    plants' mean, the violation the mean of theirs."""
    if not evaluations:
        raise ConfigError("combine() needs at least one evaluation")
    worst = max(evaluations, key=lambda e: e.violation)
    margins = {k: min(e.margins.get(k, -math.inf) for e in evaluations) for k in worst.margins}
    fields = {f: getattr(worst, f) for f in ("end", "t_end", "passed", "landed", "max_phi_g", "peak_torque",
                                            "min_normal", "friction_used", "max_cond", "saturated_steps",
                                            "singular_steps")}
    return EnsembleEvaluation(**fields, energy=float(np.mean([e.energy for e in evaluations])), margins=margins,
                              mean_violation=float(np.mean([e.violation for e in evaluations])),
                              plants=len(evaluations), feasible_plants=sum(e.feasible for e in evaluations))


class EnsembleJudge:
    """A candidate's evaluation over ``spec``'s plants in ``case`` (the controller on the nominal
    model of ``spec.config``), through ``executor`` (None: in this process, one plant after the other)."""

    def __init__(self, spec: EnsembleSpec, case: str, executor: cf.Executor | None = None) -> None:
        self.spec = spec.validate()
        self.case = case
        self.executor = executor

    def per_plant(self, params: ControlParams, limits: Limits, strict: bool) -> list[Evaluation]:
        """Every plant's evaluation, in :attr:`EnsembleSpec.members` order."""
        tasks = [(self.spec, i, self.case, params, limits, strict) for i in self.spec.members]
        if self.executor is None:
            return [_judge_member(t) for t in tasks]
        return list(self.executor.map(_judge_member, tasks))

    def __call__(self, params: ControlParams, limits: Limits, strict: bool) -> Evaluation:
        return combine(self.per_plant(params, limits, strict))


def command_limit(uncertainty: str, set_name: str = "realistic", motor_limit: float = MOTOR_TORQUE_LIMIT,
                  config: str | None = None) -> float:
    """N m: the largest torque the law may send so that every motor of the set applies at most
    ``motor_limit`` (its torque gain's upper bound g: ``motor_limit / g``)."""
    uset = _set(uncertainty, set_name, config)
    highs = [d.bounds[1] + (1.0 if d.kind != "range" else 0.0)
             for d in uset.dimensions if d.name.endswith(".torque_gain")]
    return motor_limit / max([1.0, *highs])
