"""A stored sequence as a gait (``repeat_from``): which stored step each rolling step runs, its
validation on load (clear errors for bad gait data), its selection in the supervisor and the
multi-step runner's law, the gait's landing target, and ``fivebar-sim --tracking``."""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import pytest
import yaml

from fivebar_ros.control.law import ControlParams
from fivebar_ros.control.plans import (PLANS_VERSION, REPEAT_KEY, Limits, StepStart, gait_index, load_gait,
                                       params_to_dict, sequence_law)
from fivebar_ros.control.supervisor import ControllerSettings, settings_from_values, settings_values
from fivebar_ros.errors import ConfigError
from fivebar_ros.planning.evaluation import GAIT_RATE_SCALE, LandingTarget, gait_distance
from fivebar_ros.planning.sequences import sec41_start

LIMITS = Limits(rate_hz=1000.0)
CASES = ["A", "B", "C", "D", "E"]


def _entry(kappa: float) -> dict[str, Any]:
    return {"feasible": True, "limits": LIMITS.as_dict(), "params": params_to_dict(ControlParams(kappa=kappa))}


def _doc(repeat_from: Any = 2, last_lands_in: str = "B") -> dict[str, Any]:
    """A plans file whose sequence A is steps A, B, C (kappa 0.7, 0.3, 0.2), C landing into B: a gait
    of period 2 (B, C, B, C, ...) with ``repeat_from`` 2. The settings are stand-ins: what is checked
    is which stored step runs, not how it rolls."""
    start = sec41_start("A").as_dict()
    steps = []
    for k, (case, kappa, nxt) in enumerate((("A", 0.7, "B"), ("B", 0.3, "C"), ("C", 0.2, last_lands_in)), start=1):
        steps.append({"step": k, "case": case, "start": {**start, "case": case, "resting": k > 1},
                      **_entry(kappa), "landing": {"end": "landed", "impact_mode": "rest", "next_case": nxt}})
    seq: dict[str, Any] = {"limits": LIMITS.as_dict(), "steps": steps}
    if repeat_from is not None:
        seq[REPEAT_KEY] = repeat_from
    return {"version": PLANS_VERSION, "plans": {"A": _entry(0.8), "B": _entry(0.6)}, "sequences": {"A": seq}}


def _write(tmp_path: Path, doc: dict[str, Any], name: str = "plans.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


def test_gait_index_repeats_from_the_given_step() -> None:
    """Six stored steps repeating from 2: steps 1-6 run themselves, then 2..6 with period 5; a
    sequence that is no gait maps a step to itself (beyond it: no stored step)."""
    assert [gait_index(k, 6, 2) for k in range(1, 17)] == [1, 2, 3, 4, 5, 6, 2, 3, 4, 5, 6, 2, 3, 4, 5, 6]
    assert [gait_index(k, 3, 3) for k in (3, 4, 5)] == [3, 3, 3]
    assert gait_index(9, 5, None) == 9


def test_gait_loads_and_selects_in_the_runner_and_the_supervisor(tmp_path: Path) -> None:
    """The gait reloads with its ``repeat_from``; the runner's per-step law and the controller's
    supervisor both run stored step 2 at rolling steps 4 and 6, step 3 at 5 and 7, and the case's
    plan where the step's case is not the stored step's."""
    path = _write(tmp_path, _doc())
    gait = load_gait(path, "A", LIMITS)
    assert gait.repeat_from == 2 and [sp.case for sp in gait.steps] == ["A", "B", "C"]
    assert [gait.plan_of(k).case for k in range(1, 8)] == ["A", "B", "C", "B", "C", "B", "C"]  # type: ignore[union-attr]
    law = sequence_law(list(gait.steps), lambda case: ControlParams(kappa=0.5), repeat_from=gait.repeat_from)
    assert [law(k, c, (0.0,) * 5, (0.0,) * 5, True).kappa for k, c in ((4, "B"), (5, "C"), (7, "C"), (6, "C"))] \
        == [0.3, 0.2, 0.2, 0.5]
    values = {**settings_values(ControllerSettings()), "plan_file": str(path), "rate_hz": 1000.0, "steps": 20}
    settings = settings_from_values(values, CASES)
    assert settings.gaits == {"A": 2}
    assert [settings.control_for(c, k, "A").kappa for k, c in ((2, "B"), (4, "B"), (5, "C"), (19, "C"), (20, "B"))] \
        == [0.3, 0.3, 0.2, 0.2, 0.3]
    assert settings.control_for("C", 4, "A").kappa == ControllerSettings().control.kappa  # no plan for C: the law
    # without repeat_from the same file is a plain sequence: step 4 runs the case's plan
    plain = settings_from_values({**values, "plan_file": str(_write(tmp_path, _doc(None), "plain.yaml"))}, CASES)
    assert plain.gaits == {} and plain.control_for("B", 4, "A").kappa == 0.6


@pytest.mark.parametrize(("change", "message"), [
    (lambda d: d["sequences"]["A"].update(repeat_from=True), r"repeat_from=True must be an integer step 2\.\.3"),
    (lambda d: d["sequences"]["A"].update(repeat_from=1), r"repeat_from=1 must be an integer step 2\.\.3"),
    (lambda d: d["sequences"]["A"].update(repeat_from=4), r"repeat_from=4 must be an integer step 2\.\.3"),
    (lambda d: d["sequences"]["A"].update(repeat_from="2"), r"repeat_from='2' must be an integer"),
    (lambda d: d["sequences"]["A"]["steps"][2]["landing"].update(next_case="C"),
     r"step 3's stored landing .* must be a landing into case 'B' \(step 2's\)"),
    (lambda d: d["sequences"]["A"]["steps"][2].pop("landing"), r"step 3's stored landing None"),
    (lambda d: d["sequences"]["A"]["steps"][1].update(feasible=False), r"step 2 of 3 is not a feasible plan"),
])
def test_bad_gait_data_is_refused_naming_the_value(tmp_path: Path, change: Any, message: str) -> None:
    """A gait that cannot roll as stored is refused on load, by the runner's loader and by the
    controller's settings, with the bad value named; the file is not changed."""
    doc = copy.deepcopy(_doc())
    change(doc)
    path = _write(tmp_path, doc)
    before = path.read_bytes()
    with pytest.raises(ConfigError, match=message):
        load_gait(path, "A", LIMITS)
    values = {**settings_values(ControllerSettings()), "plan_file": str(path), "rate_hz": 1000.0, "steps": 5}
    with pytest.raises(ConfigError, match="repeat_from"):
        settings_from_values(values, CASES)
    assert path.read_bytes() == before


def test_stored_plans_file_loads_as_a_gait_or_a_sequence() -> None:
    """The stored plans file's sequence A loads through the gait loader (validated if it is a gait):
    every stored step feasible, the first from the Sec. 4.1 start."""
    gait = load_gait(None, "A", Limits())
    assert gait.steps and gait.steps[0].case == "A" and all(sp.feasible for sp in gait.steps)
    assert gait.repeat_from is None or 2 <= gait.repeat_from <= len(gait.steps)


def test_gait_distance_and_landing_target() -> None:
    """The gait's distance is the largest angle or scaled rate difference, plus 1 for another kind of
    start; the landing target's margin is >= 0 exactly within its tolerance."""
    a = StepStart(case="B", q=(1.0, 2.0, 3.0, 4.0, 0.0), qd=(0.5, 0.0, 0.0, 0.0, 0.0), resting=True)
    b = StepStart(case="B", q=(1.0, 2.02, 3.0, 4.0, 0.0), qd=(0.5, 0.0, 0.3, 0.0, 0.0), resting=True)
    assert gait_distance(a, b) == pytest.approx(max(0.02, 0.3 / GAIT_RATE_SCALE))
    wrapped = StepStart(case="B", q=(1.0 + 2 * math.pi, 2.0, 3.0, 4.0, 0.0), qd=a.qd, resting=True)
    assert gait_distance(a, wrapped) == pytest.approx(0.0, abs=1e-12)
    released = StepStart(case="B", q=a.q, qd=a.qd, released=True)
    assert gait_distance(a, released) == pytest.approx(1.0)
    target = LandingTarget(target=a, tol=0.05)
    assert target.margin(b) == pytest.approx((0.05 - 0.03) / 0.05)
    assert target.margin(released) < 0.0 and target.margin(None) < 0.0


def test_sim_tracking_needs_plan(capsys: pytest.CaptureFixture[str]) -> None:
    """``fivebar-sim --tracking`` without ``--plan`` is a usage error naming the flag; nothing runs."""
    from fivebar_ros.cli.sim import main

    assert main(["--tracking", "--steps", "2"]) == 2
    assert "--tracking" in capsys.readouterr().err


def test_write_gait_stores_a_valid_gait_and_keeps_the_rest(tmp_path: Path) -> None:
    """The planner's store function makes a stored sequence a gait: it reloads with its
    ``repeat_from`` and closure note, the text before the sequences (the per-case plans) is kept byte
    for byte, and a gait that would not validate is refused with the file unchanged."""
    from fivebar_ros.planning.store import write_gait

    path = _write(tmp_path, _doc(None))
    head = path.read_text(encoding="utf-8").partition("\nsequences:\n")[0]
    with pytest.raises(ConfigError, match=r"repeat_from=1 must be an integer step 2\.\.3"):
        write_gait(path, "A", LIMITS, 1)
    with pytest.raises(ConfigError, match="made for mu"):
        write_gait(path, "A", Limits(mu=0.9, rate_hz=1000.0), 2)
    before = path.read_bytes()
    assert load_gait(path, "A", LIMITS).repeat_from is None and path.read_bytes() == before
    write_gait(path, "A", LIMITS, 2, {"distance": 0.004, "tol": 0.01})
    gait = load_gait(path, "A", LIMITS)
    assert gait.repeat_from == 2 and [sp.case for sp in gait.steps] == ["A", "B", "C"]
    text = path.read_text(encoding="utf-8")
    assert text.partition("\nsequences:\n")[0] == head
    assert yaml.safe_load(text)["sequences"]["A"]["gait"] == {"distance": 0.004, "tol": 0.01}


def test_stored_full_turn_ends_where_no_step_can_begin() -> None:
    """What stops the gait today, on the stored turn: steps 1-4 land with every free vertex of the next
    start well clear of the floor (> 0.1 m), step 5's crawl over E lands on three collinear vertices,
    its old floor link's far vertex on the floor and falling (clearance below the limit), and from that
    start every law slips or lifts off at its first control period."""
    from fivebar_ros.cli.common import load_model
    from fivebar_ros.planning.evaluation import CLEARANCE_MIN, evaluate_step, next_clearance, next_start

    model, limits = load_model(None), Limits()
    gait = load_gait(None, "A", limits)
    start: StepStart | None = sec41_start("A")
    clearances = []
    for sp in gait.steps[:5]:
        assert start is not None
        _ev, res = evaluate_step(model, start, sp.params, limits, strict=True)
        assert res is not None
        start = next_start(start, res)
        assert start is not None
        clearances.append(next_clearance(model, start))
    assert min(clearances[:4]) > 0.1
    assert clearances[4] < CLEARANCE_MIN
    assert start is not None and start.case == "A"
    for law in (ControlParams(strategy="passive"), ControlParams(strategy="shape"), gait.steps[0].params):
        ev, _res = evaluate_step(model, start, law, limits, strict=True)
        assert ev.end in ("slip", "lift_off", "landed_other_vertex") and ev.t_end <= 2.0 / limits.rate_hz


def test_sim_tracking_loads_the_stored_feedback_per_step() -> None:
    """``fivebar-sim --plan --steps N --tracking``: every stored step runs with its stored feedback,
    and the fall-back (a step the sequence has no plan for) with its case plan's; without the flag,
    the plans' laws alone."""
    from fivebar_ros.cli.sim import build_parser
    from fivebar_ros.cli.steps import _stored_plans

    zeros = (0.0,) * 5
    for tracking in (False, True):
        argv = ["--plan", "--steps", "7", "--mu", "0.6", "--rate", "1000"] + (["--tracking"] if tracking else [])
        args = build_parser().parse_args(argv)
        args.quiet = True
        law = _stored_plans(args, ControlParams())
        gains = [law(k, c, zeros, zeros, k > 1).tracking_gains for k, c in enumerate("ABCDEA", start=1)]
        assert all((g is not None) == tracking for g in gains)


def test_sim_samples_runs_each_sample_and_counts_the_ends(capsys: pytest.CaptureFixture[str]) -> None:
    """``fivebar-sim --steps N --uncertainty FILE --samples M``: one line per sample and the fraction
    that made N landings, in one process; the flag needs --uncertainty and --steps and excludes
    --sample (a usage error, nothing run)."""
    from fivebar_ros.cli.sim import main

    base = ["--plan", "--mu", "0.6", "--rate", "1000", "--duration", "3", "--uncertainty",
            str(Path(__file__).resolve().parents[1] / "config" / "uncertainty.yaml")]
    assert main([*base, "--steps", "1", "--samples", "2"]) == 0
    out = capsys.readouterr().out
    lines = [line for line in out.splitlines() if line.startswith("sample ")]
    assert [line.split(":")[0] for line in lines] == ["sample 0", "sample 1"]
    made = sum(", all" in line for line in lines)
    assert f"{made} / 2 samples made 1 landings" in out
    assert main([*base, "--steps", "1", "--samples", "2", "--sample", "0"]) == 2
    assert main(["--plan", "--steps", "1", "--samples", "2"]) == 2
    assert "--samples" in capsys.readouterr().err
