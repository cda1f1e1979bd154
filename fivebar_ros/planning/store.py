"""The planner's side of the plans file (config/plans.yaml): writing plans and sequence steps, reading
back what a new search starts from.

The format and its loading for the controller are :mod:`fivebar_ros.control.plans`'; here the
planner puts a case's plan (:func:`write_plan`) or a step of a sequence (:func:`write_sequence_step`)
into the file, keeping everything else in it, and reads a stored plan back as a warm start
(:func:`warm_start`, :func:`stored_vector`) or for ``fivebar-sim --plan`` (:func:`plan_for_sim`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import yaml

from fivebar_ros.control.law import ControlParams
from fivebar_ros.control.plans import (PLANS_VERSION, SEQUENCES_KEY, Limits, check_limits, default_plans_path,
                                       load_plan, read_plans, read_sequences)
from fivebar_ros.errors import ConfigError
from fivebar_ros.planning.evaluation import COG_JOINTS, CREST_RATE_MIN, NORMAL_FORCE_MARGIN
from fivebar_ros.planning.law_search import PAPER_VECTOR, PARAM_NAMES, PlanResult
from fivebar_ros.resources import load_yaml

def write_plan(path: str | Path, result: PlanResult) -> None:
    """Put ``result``'s entry into the plans file (other cases' entries and the sequences are kept)."""
    path = Path(path)
    plans = read_plans(path) if path.is_file() else {}
    seqs = read_sequences(path) if path.is_file() else {}
    plans[result.case] = result.entry()
    doc: dict[str, Any] = {"version": PLANS_VERSION, "about": _ABOUT, "plans": {k: plans[k] for k in sorted(plans)}}
    if seqs:
        doc[SEQUENCES_KEY] = seqs
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(doc, sort_keys=False, width=110), encoding="utf-8")


def plan_for_sim(args: Any) -> ControlParams:
    """``fivebar-sim --plan``: the stored plan of ``args.case`` for the run's limits (``args.mu``,
    ``args.torque_limit``, ``args.rate``; the plans file ``args.plans_file`` or the default). A plan
    stored as infeasible runs too (it is the planner's best candidate) after a note saying so."""
    path = Path(args.plans_file) if getattr(args, "plans_file", None) else default_plans_path()
    limits = Limits(mu=float(args.mu), torque_limit=float(args.torque_limit), rate_hz=float(args.rate))
    params = load_plan(path, args.case, limits, allow_infeasible=True, tracking=bool(getattr(args, "tracking", False)))
    entry = read_plans(path)[args.case]
    if not entry["feasible"]:
        ev = entry.get("evidence", {})
        print(f"note: {path}: case {args.case} has no feasible plan (binding {ev.get('binding', '?')!r}, best "
              f"violation {ev.get('best_violation', '?')}); running the planner's best candidate")
    print(f"plan of case {args.case} from {path}: kappa schedule {[round(v, 3) for v in params.kappa_values]} at "
          f"phi_G {[round(math.degrees(v), 1) for v in params.kappa_phi_g]} deg, switch at "
          f"{math.degrees(params.switch_phi_g):.1f} deg + {params.switch_delay:.3f} s, COG joint theta{params.cog_joint}")
    return params


def warm_start(path: str | Path, case: str, limits: Limits) -> tuple[tuple[float, ...], int] | None:
    """(vector, COG joint) of the plan stored for ``case`` with the same limits, or None.

    Parameters the stored vector lacks (an older parametrisation) take the paper's value.
    """
    path = Path(path)
    if not path.is_file():
        return None
    entry = read_plans(path).get(case)
    if not isinstance(entry, dict):
        return None
    try:
        check_limits(entry.get("limits"), limits, f"{path}: case {case}")
    except ConfigError:
        return None
    return stored_vector(entry)


def steps_for_limits(seq: Any, limits: Limits, where: str) -> list[Any]:
    """The stored steps of sequence entry ``seq`` if it was made for ``limits``, else [] (a sequence made
    for other limits is replanned and replaced, not continued)."""
    if not isinstance(seq, dict):
        return []
    try:
        check_limits(seq.get("limits"), limits, where)
    except ConfigError:
        return []
    return list(seq.get("steps") or [])


def write_sequence_step(path: str | Path, first_case: str, limits: Limits, result: PlanResult,
                        landing: dict[str, Any] | None = None, evidence: dict[str, Any] | None = None) -> None:
    """Put step ``result.step`` of the sequence starting in ``first_case`` into the plans file; steps after
    it are dropped (they were made from the old step's landing), the per-case plans are kept. A stored
    sequence made for other limits is replaced."""
    if result.start is None or result.step is None:
        raise ConfigError("write_sequence_step: the result is not a step of a sequence (no start/step)")
    path = Path(path)
    raw: dict[str, Any] = {}
    if path.is_file():
        read_plans(path)  # version and format checked
        raw = load_yaml(path, "plans file")
    plans = raw.get("plans", {}) if raw else {}
    seqs = dict(raw.get(SEQUENCES_KEY) or {}) if raw else {}
    steps = steps_for_limits(seqs.get(first_case), limits, f"{path}: sequence {first_case}")
    entry = result.entry()
    if landing is not None:
        entry["landing"] = landing
    if evidence and "evidence" in entry:
        entry["evidence"].update(evidence)
    steps = steps[:result.step - 1]
    if len(steps) != result.step - 1:
        raise ConfigError(f"write_sequence_step: step {result.step} needs steps 1..{result.step - 1} stored in "
                          f"{path} (it has {len(steps)})")
    steps.append(entry)
    seqs[first_case] = {
        "about": f"per-step plans of multi-step rolling from the Sec. 4.1 start in case {first_case}: step k is "
                 "planned from the state step k-1's plan delivers (post-impact, rest phase included)",
        "limits": limits.as_dict(), "normal_force_margin": NORMAL_FORCE_MARGIN, "crest_rate_min": CREST_RATE_MIN,
        "steps": steps}
    doc = {"version": PLANS_VERSION, "about": _ABOUT, "plans": plans, SEQUENCES_KEY: {k: seqs[k] for k in sorted(seqs)}}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(doc, sort_keys=False, width=110), encoding="utf-8")


def write_gait(path: str | Path, first_case: str, limits: Limits, repeat_from: int,
               closure: dict[str, Any] | None = None) -> None:
    """Make the stored sequence starting in ``first_case`` a gait: after its last step rolling goes on
    with step ``repeat_from`` (key ``repeat_from``), with ``closure`` (how close the last step lands to
    that step's start, and the tolerance) stored under ``gait``. Validated as the loaders validate it
    (:func:`fivebar_ros.control.plans.check_gait`) before anything is written; the steps, their feedback
    and the per-case plans are kept byte for byte (:func:`~fivebar_ros.planning.tracking_design.write_sequences`)."""
    from fivebar_ros.control.plans import REPEAT_KEY, check_gait, load_step_plans
    from fivebar_ros.planning.tracking_design import write_sequences

    path = Path(path)
    seq = read_sequences(path).get(first_case)
    where = f"{path}: sequence {first_case}"
    if not isinstance(seq, dict):
        raise ConfigError(f"{where}: no stored sequence to make a gait of")
    check_limits(seq.get("limits"), limits, where)
    steps = load_step_plans(path, first_case, limits, allow_infeasible=True)
    check_gait({**seq, REPEAT_KEY: repeat_from}, steps, where)
    seqs = read_sequences(path)
    seqs[first_case][REPEAT_KEY] = int(repeat_from)
    if closure is not None:
        seqs[first_case]["gait"] = closure
    write_sequences(path, seqs)


_ABOUT = ("fivebar-plan output: per contact case, the controller settings (SI, rad) for one roll-over "
          "from the Sec. 4.1 start, the limits they were made for, the result of re-simulating them, and where "
          "infeasible the evidence; under sequences, per-step plans of multi-step rolling. See docs/planner.md.")


def stored_vector(entry: Any) -> tuple[tuple[float, ...], int] | None:
    """(vector, COG joint) of a stored plan or step entry, or None (parameters it lacks: the paper's)."""
    if not isinstance(entry, dict):
        return None
    stored = entry.get("vector")
    joint = entry.get("params", {}).get("cog_joint") if isinstance(entry.get("params"), dict) else None
    if not isinstance(stored, dict) or joint not in COG_JOINTS:
        return None
    try:
        return tuple(float(stored.get(n, d)) for n, d in zip(PARAM_NAMES, PAPER_VECTOR, strict=True)), int(joint)
    except (TypeError, ValueError):
        return None
