"""The controller's supervisor (fivebar_ros.control.supervisor) on a synthetic clock: exact, without ROS or DDS.

Times are integer nanoseconds chosen here (:data:`T0`, :data:`PERIOD_NS`); every assertion on a time
rule is exact (the first faulting cycle, both sides of each boundary). The law is the real
:class:`~fivebar_ros.control.law.SwitchingController` on the package's model (``RobotModel.load()``), at
the paper's initial state of Sec. 4.1 (theta = (288, 108, 72, 72) deg, phi = 20 deg, phi_G 75.5 deg,
COG mode) or with phi = 40 deg (phi_G 95.5 deg: past switch_phi_g = 90 deg, shape mode).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from fivebar_ros.control.law import PAPER_SHAPE, SwitchingController
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.errors import ConfigError, InputError
from fivebar_ros.control.supervisor import (
    ControllerInput,
    ControllerSettings,
    DEFAULT_START_RATE,
    CycleOutput,
    Fault,
    Mode,
    Supervisor,
    cycle_status,
    settings_from_values,
    settings_values,
)

NANO = 1_000_000_000
T0 = 1_000_000_000  # ns, the first synthetic time (and the law's time origin)
PERIOD_NS = 2_000_000  # ns, 500 Hz
PHI_COG_DEG = 20.0  # deg, floor-link angle of the paper's initial state: phi_G 75.5 deg, COG mode
PHI_SHAPE_DEG = 40.0  # deg: phi_G 95.5 deg > switch_phi_g (90 deg), shape mode at once
PHI_DOT = math.radians(68.0)  # rad/s


def inp(stamp_ns: int, case: str = "A", valid: bool = True, phi_deg: float = PHI_COG_DEG,
        qd_scale: float = 1.0, nan_theta: bool = False) -> ControllerInput:
    """A rolling state stamped ``stamp_ns`` (ns) at the paper's shape with floor-link angle ``phi_deg``."""
    q = np.array([*PAPER_SHAPE, math.radians(phi_deg)])
    if nan_theta:
        q[1] = math.nan
    qd = np.array([0.0, 0.0, 0.0, 0.0, PHI_DOT]) * qd_scale
    return ControllerInput(stamp_ns=stamp_ns, valid=valid, reason="" if valid else "synthetic: gyro lost",
                           contact_case=case, q=q, qd=qd, phi_g=1.318)


def make(model: RobotModel, log: list[str] | None = None, **overrides: Any) -> Supervisor:
    """A supervisor with the default settings plus ``overrides`` (parameter names), epoch T0."""
    values = {**settings_values(ControllerSettings()), **overrides}
    return Supervisor(model, settings_from_values(values, model.cases), epoch_ns=T0,
                      log=None if log is None else log.append)


def assert_zero_fault(out: CycleOutput, code: Fault, text: str) -> None:
    assert out.mode == "fault" and out.mode_code == Mode.FAULT, out
    assert out.fault_code == code, (out.fault_code, out.fault_text)
    assert text in out.fault_text, out.fault_text
    assert out.torque.tolist() == [0.0, 0.0]


def assert_controls(out: CycleOutput, mode: str = "cog") -> None:
    assert out.fault_code == Fault.NONE and out.mode == mode, (out.mode, out.fault_text)
    assert out.result is not None and np.isfinite(out.torque).all() and np.abs(out.torque).max() > 0.1


# -- time rules ------------------------------------------------------------------------------------

def test_missing_input_from_the_first_cycle(model: RobotModel) -> None:
    sup = make(model)
    out = sup.cycle(T0, None)
    assert_zero_fault(out, Fault.INPUT_MISSING, "no rolling_state")
    assert math.isnan(out.input_age) and math.isnan(out.phi_g) and out.result is None


@pytest.mark.parametrize(("timeout", "timeout_ns"), [(0.05, 50_000_000), (0.03, 30_000_000), (0.001, 1_000_000)])
def test_timeout_at_the_first_cycle_older_than_input_timeout(model: RobotModel, timeout: float,
                                                             timeout_ns: int) -> None:
    """Both sides of the boundary, in ns. 0.03 s: 30_000_000 * 1e-9 > 0.03 in floats, yet an input exactly
    30 ms old is not older than input_timeout (the bound is input_timeout rounded to the ns)."""
    sup = make(model, input_timeout=timeout)
    assert sup.settings.input_timeout_ns == timeout_ns
    stamp = T0
    assert_controls(sup.cycle(stamp + timeout_ns, inp(stamp)))  # exactly input_timeout old: fresh
    out = sup.cycle(stamp + timeout_ns + 1, inp(stamp))  # one ns older: stale
    assert_zero_fault(out, Fault.INPUT_TIMEOUT, "input_timeout")
    assert out.input_age == (timeout_ns + 1) * 1e-9

    # a run of cycles one period apart on one input: the first faulting one is the first whose age
    # exceeds input_timeout, and every later one faults
    sup = make(model, input_timeout=timeout)
    outs = [sup.cycle(stamp + k * PERIOD_NS, inp(stamp)) for k in range(40)]
    first = next(k for k, o in enumerate(outs) if o.fault_code != Fault.NONE)
    assert first == timeout_ns // PERIOD_NS + 1  # the periods divide these timeouts exactly
    assert all(o.fault_code == Fault.INPUT_TIMEOUT for o in outs[first:])
    assert all(o.mode == "cog" for o in outs[:first])


def test_stamp_in_the_future_beyond_input_timeout(model: RobotModel) -> None:
    sup = make(model)
    timeout_ns = sup.settings.input_timeout_ns
    now = T0 + 10 * PERIOD_NS
    out = sup.cycle(now, inp(now + timeout_ns))  # exactly input_timeout ahead: accepted
    assert_controls(out)
    assert out.input_age == -timeout_ns * 1e-9
    out = sup.cycle(now, inp(now + timeout_ns + 1))
    assert_zero_fault(out, Fault.INPUT_INVALID, "in the future")
    assert sup.is_future(-timeout_ns - 1) and not sup.is_future(-timeout_ns)
    assert sup.is_stale(timeout_ns + 1) and not sup.is_stale(timeout_ns)


# -- fault order -----------------------------------------------------------------------------------

def _landed(model: RobotModel) -> Supervisor:
    sup = make(model)
    assert_controls(sup.cycle(T0, inp(T0)))
    assert sup.cycle(T0 + PERIOD_NS, inp(T0 + PERIOD_NS, "B")).mode == "hold"
    return sup


STALE = -(NANO // 10)  # ns, stamp offset of an input 0.1 s old (input_timeout 0.05 s)
FUTURE = NANO // 10  # ns, 0.1 s in the future

#: (what, supervisor, stamp offset, input fields, expected mode, expected code, text): each row's input
#: also breaks every rule after its own (where the rules can hold at once)
ORDER: list[tuple[str, Callable[[RobotModel], Supervisor], int, dict[str, Any], str, Fault, str]] = [
    ("stale + invalid + NaN + unknown case", make, STALE, dict(valid=False, nan_theta=True, case="Z"),
     "fault", Fault.INPUT_TIMEOUT, "old"),
    ("future + invalid + NaN + unknown case", make, FUTURE, dict(valid=False, nan_theta=True, case="Z"),
     "fault", Fault.INPUT_INVALID, "in the future"),
    ("invalid + NaN + unknown case", make, 0, dict(valid=False, nan_theta=True, case="Z"),
     "fault", Fault.INPUT_INVALID, "valid is false: synthetic: gyro lost"),
    ("NaN + unknown case", make, 0, dict(nan_theta=True, case="Z"), "fault", Fault.INPUT_INVALID, "theta[1]=nan"),
    ("NaN + empty case, no step case", make, 0, dict(nan_theta=True, case=""), "fault", Fault.INPUT_INVALID,
     "theta[1]=nan"),
    ("empty case, no step case", make, 0, dict(case=""), "fault", Fault.INPUT_INVALID, "is empty"),
    ("landed + stale", _landed, STALE, dict(case="C"), "fault", Fault.INPUT_TIMEOUT, "old"),
    ("landed + unknown case", _landed, 0, dict(case="Z"), "fault", Fault.INPUT_INVALID, "'Z'"),
    ("landed + neither case", _landed, 0, dict(case="C"), "hold", Fault.NONE, ""),
]


@pytest.mark.parametrize("row", ORDER, ids=[r[0] for r in ORDER])
def test_fault_order(model: RobotModel, row: tuple[str, Callable[[RobotModel], Supervisor], int, dict[str, Any],
                                                   str, Fault, str]) -> None:
    _what, build, offset, fields, mode, code, text = row
    sup = build(model)
    now = T0 + 10 * PERIOD_NS
    out = sup.cycle(now, inp(now + offset, **fields))
    assert out.mode == mode and out.fault_code == code and text in out.fault_text, (out.mode, out.fault_text)
    assert out.torque.tolist() == [0.0, 0.0]


def test_case_mismatch_is_the_last_input_rule(model: RobotModel) -> None:
    sup = make(model)
    assert_controls(sup.cycle(T0, inp(T0, "A")))
    out = sup.cycle(T0 + PERIOD_NS, inp(T0 + PERIOD_NS, "C"))
    assert_zero_fault(out, Fault.INPUT_INVALID, "neither the rolling step's case 'A' nor its landing case 'B'")


# -- recovery, landing, reset ----------------------------------------------------------------------

def test_recovery_keeps_the_switch_latch_and_the_step_case(model: RobotModel) -> None:
    sup = make(model)
    t = T0
    assert_controls(sup.cycle(t, inp(t, "A", phi_deg=PHI_SHAPE_DEG)), "shape")  # past 90 deg: latched
    law = sup.law
    t += PERIOD_NS
    assert_zero_fault(sup.cycle(t, inp(t, "A", valid=False)), Fault.INPUT_INVALID, "valid is false")
    t += PERIOD_NS
    assert_zero_fault(sup.cycle(t, inp(t, "A", nan_theta=True)), Fault.INPUT_INVALID, "theta[1]")
    stale_at = t + sup.settings.input_timeout_ns + 1
    assert_zero_fault(sup.cycle(stale_at, inp(t, "A")), Fault.INPUT_TIMEOUT, "old")
    # the first fresh valid input controls again: back below 90 deg and with no case of its own, it is
    # still shape mode (the latch) in case A (the step's case), by the same law object
    out = sup.cycle(stale_at + PERIOD_NS, inp(stale_at + PERIOD_NS, "", phi_deg=PHI_COG_DEG))
    assert_controls(out, "shape")
    assert out.contact_case == "A" and sup.step_case == "A" and sup.law is law
    # cross-check: the same input on a fresh supervisor is COG mode (case A) or a fault (no case)
    assert_controls(make(model).cycle(T0, inp(T0, "A")), "cog")
    assert_zero_fault(make(model).cycle(T0, inp(T0, "")), Fault.INPUT_INVALID, "is empty")


def test_landing_holds_whatever_comes_next_until_reset(model: RobotModel) -> None:
    log: list[str] = []
    sup = make(model, log=log, landing_hold=0.0)  # zero torque at once (the hold's torque: below)
    t = T0
    assert_controls(sup.cycle(t, inp(t, "A", phi_deg=PHI_SHAPE_DEG)), "shape")
    t += PERIOD_NS
    out = sup.cycle(t, inp(t, "B"))  # A's next case: landed
    assert out.mode == "hold" and out.mode_code == Mode.HOLD and out.fault_code == Fault.NONE
    assert out.torque.tolist() == [0.0, 0.0] and out.contact_case == "B" and sup.landed
    assert len(log) == 1 and "landed: contact case A -> B" in log[0]
    nexts: list[dict[str, Any]] = [dict(case="A"), dict(case="A", phi_deg=PHI_SHAPE_DEG), dict(case="C"), dict(case=""),
             dict(case="B"), dict(case="A", valid=False), dict(case="A", nan_theta=True)]
    for fields in nexts:
        t += PERIOD_NS
        out = sup.cycle(t, inp(t, **fields))
        assert out.mode in ("hold", "fault") and out.torque.tolist() == [0.0, 0.0], (fields, out.mode)
        assert out.mode == ("fault" if not fields.get("valid", True) or "nan_theta" in fields else "hold")
    t += 100 * PERIOD_NS
    assert sup.cycle(t, inp(t - NANO)).fault_code == Fault.INPUT_TIMEOUT  # the input checks come first
    assert sup.cycle(t, inp(t)).mode == "hold"  # and then the step is still over
    sup.reset()
    assert sup.landed  # applied at the next cycle boundary, not before
    t += PERIOD_NS
    out = sup.cycle(t, inp(t, "A"))  # a new rolling step: COG mode again (the switch latch is gone too)
    assert_controls(out, "cog")
    assert not sup.landed and sup.step_case == "A" and log[-1] == "reset: new rolling step"
    assert len(log) == 2  # one line per landing and per applied reset, never per cycle

    # restart (activation): a new step at once, and a pending reset is dropped
    t += PERIOD_NS
    assert sup.cycle(t, inp(t, "B")).mode == "hold"
    sup.reset()
    sup.restart(t)
    assert not sup.landed and sup.step_case is None and sup.epoch_ns == t and sup.law is None
    t += PERIOD_NS
    assert_controls(sup.cycle(t, inp(t, "A")))
    assert len(log) == 3  # the landing; no reset line (the restart dropped the request)


def test_landing_hold_keeps_the_laws_last_torque_then_zero(model: RobotModel) -> None:
    """landing_hold 5 ms at 500 Hz: the declared landing's cycle and the two after it (0, 2, 4 ms)
    send the law's last (saturated) torque, the cycle at 6 ms and every later one zero; a fault in
    the hold ends it (zero after the fault too)."""
    sup = make(model, landing_hold=0.005)
    t = T0
    last = sup.cycle(t, inp(t, "A", phi_deg=PHI_SHAPE_DEG))
    assert_controls(last, "shape")
    assert np.any(last.torque != 0.0)
    held = []
    for _ in range(5):
        t += PERIOD_NS
        out = sup.cycle(t, inp(t, "B"))
        assert out.mode == "hold" and out.fault_code == Fault.NONE
        held.append(out.torque.tolist())
    assert held == [last.torque.tolist()] * 3 + [[0.0, 0.0]] * 2
    # a fault within the hold: zero, and zero after it although the hold's time has not run out
    sup = make(model, landing_hold=0.05)
    t = T0
    last = sup.cycle(t, inp(t, "A", phi_deg=PHI_SHAPE_DEG))
    t += PERIOD_NS
    assert sup.cycle(t, inp(t, "B")).torque.tolist() == last.torque.tolist()
    t += PERIOD_NS
    assert_zero_fault(sup.cycle(t, inp(t, "B", valid=False)), Fault.INPUT_INVALID, "valid is false")
    t += PERIOD_NS
    out = sup.cycle(t, inp(t, "B"))
    assert out.mode == "hold" and out.torque.tolist() == [0.0, 0.0]
    with pytest.raises(ConfigError, match="landing_hold"):
        make(model, landing_hold=0.5)


def test_the_law_waits_for_the_roll_then_runs_through_the_sequence(model: RobotModel) -> None:
    """start_rate (default 0.2 rad/s): a robot held still (phi_dot 0, or the gyro's noise below the
    rate) gets zero torque in IDLE while the law's own torque there is not zero; the first rolling
    input starts the law, and a later input at rest (a landing's rest phase) does not stop it; a
    reset waits again. start_rate 0: the law from the first cycle; a bad value is refused by name."""
    sup = make(model)
    assert sup.settings.start_rate == DEFAULT_START_RATE
    t = T0
    for scale in (0.0, 0.9 * DEFAULT_START_RATE / PHI_DOT):
        out = sup.cycle(t, inp(t, "A", qd_scale=scale))
        assert out.mode == "idle" and out.mode_code == Mode.IDLE and out.fault_code == Fault.NONE
        assert out.torque.tolist() == [0.0, 0.0] and not sup.started and sup.law is None
        assert out.waiting and cycle_status(out, True)[:2] == (0, "waiting for the roll: zero torque until "
                                                                   "|phi_dot| reaches start_rate")
        t += PERIOD_NS
    eager = make(model, start_rate=0.0).cycle(T0, inp(T0, "A", qd_scale=0.0))
    assert_controls(eager, "cog")
    assert np.any(eager.torque != 0.0)  # what the held robot would have been sent
    started = sup.cycle(t, inp(t, "A", qd_scale=1.1 * DEFAULT_START_RATE / PHI_DOT))
    assert_controls(started, "cog")
    assert sup.started and not started.waiting
    t += PERIOD_NS
    assert_controls(sup.cycle(t, inp(t, "A", qd_scale=0.0)), "cog")  # started: at rest too
    sup.reset()
    t += PERIOD_NS
    assert sup.cycle(t, inp(t, "A", qd_scale=0.0)).mode == "idle" and not sup.started
    with pytest.raises(ConfigError, match="start_rate"):
        make(model, start_rate=-0.1)
    with pytest.raises(ConfigError, match="start_rate"):
        make(model, start_rate=math.nan)


def test_warm_up_sets_every_case_up_and_changes_nothing(model: RobotModel) -> None:
    """warm_up builds and steps a law of each case (counted through the law factory), and the
    cycles after it are bit for bit those of a supervisor without it: waiting, starting, the COG law's
    torques and the switch to shape mode."""
    built: list[str] = []

    def counting(case_model: Any, params: Any, next_model: Any = None) -> SwitchingController:
        built.append(case_model.case.name)
        return SwitchingController(case_model, params, next_model)

    values = settings_values(ControllerSettings())
    warm = Supervisor(model, settings_from_values(values, model.cases), epoch_ns=T0, law=counting)
    warm.warm_up()
    assert sorted(built) == sorted(model.cases)
    assert warm.law is None and not warm.started and warm.steps_done == 0
    cold = make(model)
    t = T0
    for scale, phi in [(0.0, PHI_COG_DEG)] * 2 + [(1.0, PHI_COG_DEG)] * 3 + [(1.0, PHI_SHAPE_DEG)] * 2:
        a, b = warm.cycle(t, inp(t, "A", phi_deg=phi, qd_scale=scale)), cold.cycle(t, inp(t, "A", phi_deg=phi,
                                                                                     qd_scale=scale))
        assert (a.mode, a.torque.tolist(), a.fault_code) == (b.mode, b.torque.tolist(), b.fault_code)
        t += PERIOD_NS
    assert a.mode == "shape"


def test_fixed_contact_case_against_the_inputs(model: RobotModel) -> None:
    sup = make(model, contact_case="A", strategy="shape")
    t = T0
    assert_zero_fault(sup.cycle(t, inp(t, "C")), Fault.INPUT_INVALID, "'C' is neither the rolling step's case 'A'")
    t += PERIOD_NS
    out = sup.cycle(t, inp(t, ""))  # an empty case is accepted: the parameter fixes it
    assert_controls(out, "shape")
    assert out.contact_case == "A" and math.isnan(out.result.phi_g_ddot_desired)  # type: ignore[union-attr]
    t += PERIOD_NS
    assert_controls(sup.cycle(t, inp(t, "A")), "shape")
    assert sup.step_case is None  # the parameter, not the inputs, fixes the case
    t += PERIOD_NS
    assert sup.cycle(t, inp(t, "B")).mode == "hold" and sup.landed

    sup = make(model, contact_case="C")
    assert_zero_fault(sup.cycle(T0, inp(T0, "A")), Fault.INPUT_INVALID, "'A' is neither the rolling step's case 'C'")

    # a staged contact_case change starts a new step (the landing is forgotten)
    sup = make(model, contact_case="A")
    assert sup.cycle(T0, inp(T0, "B")).mode == "hold"
    sup.stage_values({**settings_values(sup.settings), "contact_case": ""})
    assert sup.landed
    out = sup.cycle(T0 + PERIOD_NS, inp(T0 + PERIOD_NS, "A"))
    assert_controls(out)
    assert not sup.landed and sup.step_case == "A"


# -- staged settings -------------------------------------------------------------------------------

def test_staged_settings_apply_at_the_next_cycle_boundary(model: RobotModel) -> None:
    sup = make(model)
    t = T0
    out = sup.cycle(t, inp(t))
    assert out.result is not None and out.result.phi_g_ddot_desired == 0.8 * out.result.phi_grav
    law, settings = sup.law, sup.settings
    values = settings_values(settings)
    sup.stage_values({**values, "kappa": 0.5})
    sup.stage_values({**values, "kappa": 0.4})  # replaces the earlier staged set
    assert sup.settings is settings and sup.staged is not None and sup.staged.control.kappa == 0.4
    assert sup.decide(t, inp(t)).result.phi_g_ddot_desired == 0.8 * out.result.phi_grav  # type: ignore[union-attr]

    # a rejected set raises, naming the value, and changes nothing: neither what is in force nor what is staged
    for name, bad in (("kappa", math.nan), ("kp", -1.0), ("rate_hz", 0.0), ("contact_case", "Z"),
                      ("torque_limit", [1.0]), ("input_timeout", 0.0), ("trigger", "sometimes")):
        with pytest.raises(ConfigError, match=name):
            sup.stage_values({**values, name: bad})
    assert sup.settings is settings and sup.staged is not None and sup.staged.control.kappa == 0.4

    t += PERIOD_NS
    out = sup.cycle(t, inp(t))  # the boundary: swapped in before the decision
    assert sup.staged is None and sup.settings.control.kappa == 0.4
    assert out.result is not None and out.result.phi_g_ddot_desired == 0.4 * out.result.phi_grav
    assert sup.law is law and law is not None and law.params.kappa == 0.4  # the same law (its latch kept)
    assert not sup.swap_staged()  # nothing left to swap

    # a new slope: new case models and a new law for them, at the boundary
    sup.stage_values({**settings_values(sup.settings), "slope": 0.1})
    assert sup.law is law and sup.models["A"].slope == 0.0
    t += PERIOD_NS
    assert_controls(sup.cycle(t, inp(t)))
    assert sup.law is not law and sup.law is not None and sup.law.model.slope == 0.1
    assert sup.models["A"].slope == 0.1


def test_settings_round_trip(model: RobotModel) -> None:
    settings = make(model, kappa=0.3, torque_limit=[2.0, 3.0], contact_case="C", slope=-0.2, trigger="input").settings
    assert settings_from_values(settings_values(settings), model.cases) == settings
    assert settings.control.torque_limit == (2.0, 3.0) and settings.trigger == "input"


# -- the law's output: saturation and the guard ----------------------------------------------------

def test_saturation_is_reported_and_applied(model: RobotModel) -> None:
    free = make(model, torque_limit=[100.0, 100.0]).cycle(T0, inp(T0))
    assert_controls(free)
    assert not free.saturated and free.torque.tolist() == free.torque_commanded.tolist()
    limit = np.array([1.0, 1.5])  # N m, below the (4.9, 2.5) N m the law asks for here
    out = make(model, torque_limit=limit.tolist()).cycle(T0, inp(T0))
    assert out.mode == "cog" and out.fault_code == Fault.NONE and out.saturated
    assert out.torque.tolist() == limit.tolist()
    # the commanded torque is the law's, before saturation: the unsaturated run's (same state, same law)
    np.testing.assert_allclose(out.torque_commanded, free.torque_commanded, rtol=1e-12, atol=0.0)
    assert (np.abs(out.torque_commanded) > limit).all()

    sup = make(model)  # the step on its own: per actuator, symmetric, NaN left for the guard
    torque, clamped = sup.saturate(np.array([7.0, -9.0]))
    assert torque.tolist() == [6.0, -6.0] and clamped
    torque, clamped = sup.saturate(np.array([5.0, -6.0]))
    assert torque.tolist() == [5.0, -6.0] and not clamped
    assert math.isnan(sup.saturate(np.array([math.nan, 0.0]))[0][0])


def test_singular_step_keeps_its_mode_with_a_bounded_torque(model: RobotModel) -> None:
    out = make(model, cond_limit=20.0).cycle(T0, inp(T0))  # cond(M_G) is 54 at this state
    assert out.mode == "cog" and out.fault_code == Fault.SINGULAR and "cond_limit 20" in out.fault_text
    assert out.result is not None and out.result.cond > 20.0
    assert np.isfinite(out.torque).all() and 0.1 < np.abs(out.torque).max() <= 6.0


def test_a_law_returning_nan_never_yields_a_non_finite_torque(model: RobotModel) -> None:
    """Rates of 1e200 rad/s are finite (they pass the input checks) but overflow the law's terms: the
    real law returns a NaN torque, which the supervisor never passes on."""
    big = inp(T0, qd_scale=1e200)
    with np.errstate(all="ignore"):
        direct = SwitchingController(model.case_model("A", 0.0)).step(0.0, big.q, big.qd)
        assert not np.isfinite(direct.torque).all()  # the law itself: non-finite
        sup = make(model)
        out = sup.cycle(T0, big)
    assert_zero_fault(out, Fault.MODEL, "non-finite torque")
    assert np.isfinite(out.torque).all() and out.result is not None
    t = T0 + PERIOD_NS
    assert_controls(sup.cycle(t, inp(t)))  # the next sane input controls again


def test_input_shapes_are_checked_at_construction() -> None:
    with pytest.raises(InputError, match="5-vectors"):
        ControllerInput(stamp_ns=T0, valid=True, reason="", contact_case="A", q=np.zeros(4), qd=np.zeros(5))


def test_multi_step_rolls_on_through_the_next_cases_then_holds(model: RobotModel) -> None:
    """``steps`` 3: after each landing the law of the new case carries on (a fresh switch latch, the
    step's case moves on), and after the third landing the supervisor holds."""
    log: list[str] = []
    sup = make(model, log=log, steps=3)
    t = T0
    assert_controls(sup.cycle(t, inp(t, "A", phi_deg=PHI_SHAPE_DEG)), "shape")
    for k, case in enumerate(("B", "C")):
        t += PERIOD_NS
        out = sup.cycle(t, inp(t, case))  # landed in `case`: step k + 2 rolls there
        assert out.mode in ("cog", "shape") and out.contact_case == case and not sup.landed, (case, out.mode)
        assert out.fault_code in (Fault.NONE, Fault.SINGULAR) and sup.step_case == case and sup.steps_done == k + 1
        assert sup.law is not None and sup.law.model.case.name == case
        assert out.mode == "cog"  # a new step starts in COG mode: the switch latch is the new law's
        assert f"step {k + 2} of 3 in case {case}" in log[-1]
        t += PERIOD_NS
        # an input in the previous case now is neither this step's case nor its landing case
        assert sup.cycle(t, inp(t, "A")).fault_code == Fault.INPUT_INVALID
    t += PERIOD_NS
    out = sup.cycle(t, inp(t, "D"))  # the third landing: steps done, HOLD
    assert out.mode == "hold" and sup.landed and sup.steps_done == 3
    assert "rolling step ended" in log[-1]
    sup.reset()
    t += PERIOD_NS
    assert sup.cycle(t, inp(t, "D")).mode in ("cog", "shape") and sup.steps_done == 0 and sup.step_case == "D"


def test_steps_is_validated(model: RobotModel) -> None:
    values = settings_values(ControllerSettings())
    for bad in (0, -1, 1001, 1.5, True, "2"):
        with pytest.raises(ConfigError, match="steps"):
            settings_from_values({**values, "steps": bad}, model.cases)
    assert settings_from_values({**values, "steps": 5}, model.cases).steps == 5


def test_a_plans_file_sets_the_law_of_each_planned_case(model: RobotModel, tmp_path: Any) -> None:
    """``plan_file``: a case with a feasible plan runs the plan's law settings (validated on load for
    this controller's limits); a case without one runs the parameters'."""
    from fivebar_ros.planning.planner import default_plans_path, load_plan, read_plans

    path = default_plans_path()
    stored = read_plans(path)
    planned = sorted(c for c, e in stored.items() if e.get("feasible") is True)
    unplanned = sorted(set(model.cases) - set(planned))
    assert planned and unplanned
    values = {**settings_values(ControllerSettings()), "plan_file": str(path), "rate_hz": 1000.0}
    settings = settings_from_values(values, model.cases)
    assert sorted(settings.plans) == planned
    case = planned[0]
    assert settings.control_for(case) == load_plan(path, case)
    assert settings.control_for(unplanned[0]) == settings.control
    sup = Supervisor(model, settings, epoch_ns=T0)
    sup.cycle(T0, inp(T0, case))
    assert sup.law is not None and sup.law.params == load_plan(path, case)
    # validated on load: plans made for another rate, torque limit or floor are refused, naming it
    for bad, text in (({"rate_hz": 500.0}, "rate_hz"), ({"torque_limit": [5.0, 5.0]}, "torque_limit"),
                      ({"plan_mu": 1.0}, "mu"), ({"plan_file": str(tmp_path / "missing.yaml")}, "missing.yaml")):
        with pytest.raises(ConfigError, match=text):
            settings_from_values({**values, **bad}, model.cases)
    (tmp_path / "none.yaml").write_text("version: 1\nplans: {}\n")
    with pytest.raises(ConfigError, match="no feasible plan"):
        settings_from_values({**values, "plan_file": str(tmp_path / "none.yaml")}, model.cases)


def test_tracking_runs_the_feedback_stored_with_the_plans(model: RobotModel) -> None:
    """``tracking``: off (the default) the plans' laws alone; on, each plan and each step of the full
    turn with its stored gains, and the law sends reference + feedback through the same saturation
    step; the cycle's output stays finite. Without a plan_file it is refused, naming the parameter."""
    from fivebar_ros.control.plans import default_plans_path

    path = default_plans_path()
    values = {**settings_values(ControllerSettings()), "plan_file": str(path), "rate_hz": 1000.0, "steps": 5}
    off = settings_from_values(values, model.cases)
    on = settings_from_values({**values, "tracking": True}, model.cases)
    assert off.tracking is False and on.tracking is True
    assert settings_values(on)["tracking"] is True
    assert all(p.tracking_gains is None for p in off.plans.values())
    assert [p.tracking_gains is not None for _c, p in on.sequences["A"]] == [True] * 5
    assert on.control_for("A", 1, "A").tracking_gains == on.sequences["A"][0][1].tracking_gains
    # the same plan otherwise: only the feedback differs
    assert on.control_for("B", 2, "A").with_(tracking_gains=None) == off.control_for("B", 2, "A")
    sup = Supervisor(model, on, epoch_ns=T0)
    out = sup.cycle(T0, inp(T0, "A"))
    assert sup.law is not None and sup.law.params.tracking_gains is not None
    assert out.result is not None and out.result.feedback is not None
    assert np.isfinite(out.torque).all() and np.all(np.abs(out.torque) <= 6.0)
    for bad in ("yes", 1):
        with pytest.raises(ConfigError, match="tracking"):
            settings_from_values({**values, "tracking": bad}, model.cases)
    with pytest.raises(ConfigError, match="tracking=true needs a plan_file"):
        settings_from_values({**values, "tracking": True, "plan_file": ""}, model.cases)


def test_per_step_plans_of_a_sequence_set_the_law_of_each_step(model: RobotModel, tmp_path: Any) -> None:
    """A plans file with a multi-step sequence (``fivebar-plan --steps N``): step k of a rolling sequence
    that started in the sequence's first case runs step k's plan when it is in step k's case; other
    steps (or another first case) run the case's plan."""
    import yaml

    from fivebar_ros.control.law import ControlParams
    from fivebar_ros.control.plans import PLANS_VERSION, Limits, params_to_dict
    from fivebar_ros.planning.planner import sec41_start

    limits = Limits(rate_hz=1000.0)

    def entry(kappa: float) -> dict[str, Any]:
        return {"feasible": True, "limits": limits.as_dict(), "params": params_to_dict(ControlParams(kappa=kappa))}

    start = sec41_start("A").as_dict()
    steps = [{"step": k, "case": c, "start": {**start, "case": c, "resting": k > 1}, **entry(kappa)}
             for k, (c, kappa) in enumerate((("A", 0.7), ("B", 0.3), ("C", 0.2)), start=1)]
    path = tmp_path / "plans.yaml"
    path.write_text(yaml.safe_dump({"version": PLANS_VERSION, "plans": {"A": entry(0.7), "B": entry(0.6)},
                                    "sequences": {"A": {"limits": limits.as_dict(), "steps": steps}}}))
    values = {**settings_values(ControllerSettings()), "plan_file": str(path), "rate_hz": 1000.0, "steps": 3}
    settings = settings_from_values(values, model.cases)
    assert [c for c, _ in settings.sequences["A"]] == ["A", "B", "C"]
    assert settings.control_for("B", 2, "A").kappa == 0.3
    assert settings.control_for("B", 1, "B").kappa == 0.6  # no sequence from B: the case's plan
    assert settings.control_for("B", 3, "A").kappa == 0.6  # step 3 of the sequence is in C
    assert settings.control_for("C", 3, "A").kappa == 0.2
    sup = Supervisor(model, settings, epoch_ns=T0)
    t = T0
    sup.cycle(t, inp(t, "A"))
    assert sup.law is not None and sup.law.params.kappa == 0.7
    for case, kappa in (("B", 0.3), ("C", 0.2)):
        t += PERIOD_NS
        sup.cycle(t, inp(t, case))  # landed in `case`
        assert sup.law is not None and sup.law.model.case.name == case and sup.law.params.kappa == kappa
    # a sequence made for other limits is refused on load, naming the mismatch
    bad = yaml.safe_load(path.read_text())
    bad["sequences"]["A"]["limits"]["mu"] = 1.0
    path.write_text(yaml.safe_dump(bad))
    with pytest.raises(ConfigError, match="sequence A: made for mu=1.0"):
        settings_from_values(values, model.cases)


def test_a_plan_with_a_torque_profile_runs_it_from_the_step_s_first_cycle(model: RobotModel, tmp_path: Any) -> None:
    """A stored plan whose law has a torque profile (fivebar-plan's profile plans): the controller loads
    it from plan_file and sends the profile from the step's first cycle, on the law's own clock (the
    supervisor's epoch is not the step's start), status mode ``profile`` (code 5); after the profile,
    the plan's modes."""
    import yaml

    from fivebar_ros.control.law import ControlParams
    from fivebar_ros.control.plans import PLANS_VERSION, Limits, params_to_dict

    limits = Limits(rate_hz=500.0)
    law = ControlParams(strategy="shape", profile_t=(0.0, 0.004), profile_torque=((1.0, -1.0), (3.0, 1.0)))
    path = tmp_path / "plans.yaml"
    path.write_text(yaml.safe_dump({"version": PLANS_VERSION, "plans": {
        "A": {"feasible": True, "limits": limits.as_dict(), "params": params_to_dict(law)}}}))
    values = {**settings_values(ControllerSettings()), "plan_file": str(path), "rate_hz": 500.0}
    sup = Supervisor(model, settings_from_values(values, model.cases), epoch_ns=T0)
    t = T0 + 7 * PERIOD_NS  # the first cycle is 14 ms after the epoch
    outs = []
    for _ in range(4):
        outs.append(sup.cycle(t, inp(t, "A")))
        t += PERIOD_NS
    assert [o.mode for o in outs] == ["profile", "profile", "profile", "shape"]
    assert [o.mode_code for o in outs[:3]] == [Mode.PROFILE] * 3
    assert [o.torque.tolist() for o in outs[:3]] == [[1.0, -1.0], [2.0, 0.0], [3.0, 1.0]]
