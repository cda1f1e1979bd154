"""Rolling simulator: the paper's Fig. 6 result, energy conservation, events, CLI."""

from __future__ import annotations

import csv
import math
import subprocess
import sys

import numpy as np
import pytest

from fivebar_ros.control.law import ControlParams, SwitchingController
from fivebar_ros.model.dynamics import RobotModel
from fivebar_ros.errors import ConfigError, InputError
from fivebar_ros.sim.simulator import CSV_COLUMNS, PAPER_Q0, RollingSimulator, SimConfig


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel.load()


def run(model: RobotModel, kappa: float, **kw: object):  # type: ignore[no-untyped-def]
    cm = model.case_model("A", kw.pop("slope", 0.0))  # type: ignore[arg-type]
    sim = RollingSimulator(cm, SwitchingController(cm, ControlParams(kappa=kappa)), SimConfig(duration=2.0, **kw))  # type: ignore[arg-type]
    return sim.run()


@pytest.fixture(scope="module")
def fig6(model: RobotModel):  # type: ignore[no-untyped-def]
    return {k: run(model, k) for k in (1.0, 0.8, 0.1)}


def test_fig6_kappa_1_fails_to_pass_90_deg(fig6) -> None:  # type: ignore[no-untyped-def]
    log = fig6[1.0]
    assert max(log.phi_g) < math.radians(90.0)
    assert log.first("fell_back") is not None and "shape" not in log.mode


@pytest.mark.parametrize("kappa", [0.8, 0.1])
def test_fig6_kappa_below_1_passes_90_deg_and_lands(fig6, kappa: float) -> None:  # type: ignore[no-untyped-def]
    log = fig6[kappa]
    assert max(log.phi_g) > math.radians(90.0)
    t_switch = next(t for t, m in zip(log.t, log.mode, strict=True) if m == "shape")
    k = log.t.index(t_switch)
    assert log.phi_g[k] > math.radians(90.0) >= log.phi_g[k - 1]  # Sec. 3.4: switch at 90 deg
    assert log.first("landed") is not None and log.first("fell_back") is None
    # after the switch phi_G keeps growing: gravity now accelerates the roll
    assert log.phi_g[-1] > log.phi_g[k]


def test_fig7_smaller_kappa_changes_the_shape_more(fig6) -> None:  # type: ignore[no-untyped-def]
    def max_shape_change(log) -> float:  # type: ignore[no-untyped-def]
        q = np.asarray(log.q)[:, :4]
        return float(np.max(np.abs(np.mod(q - PAPER_Q0[:4] + math.pi, 2 * math.pi) - math.pi)))

    assert max_shape_change(fig6[0.1]) > max_shape_change(fig6[0.8]) > max_shape_change(fig6[1.0])


def test_loop_stays_closed(fig6) -> None:  # type: ignore[no-untyped-def]
    for log in fig6.values():
        assert max(log.residual) < 1e-9


def test_passive_run_conserves_energy(model: RobotModel) -> None:
    """Zero torque, 1 s, RK4 at 0.5 ms: total energy to 1e-6 relative, closure below 1e-9 m.

    Energy is kinetic plus potential with the potential zero at the pivot's height; the chain
    collapses under gravity (no actuator holds it), so the test covers large joint motions. Events
    are not stopping here (the collapsing chain slips and touches the floor).
    """
    cm = model.case_model("A")
    log = RollingSimulator(cm, None, SimConfig(duration=1.0, physics_dt=5e-4, rate_hz=2000.0,
                                                stop_on_event=False)).run()
    energy = np.asarray(log.energy)
    assert log.t[-1] == pytest.approx(1.0)
    assert (energy.max() - energy.min()) / abs(energy[0]) < 1e-6
    assert max(log.residual) < 1e-9
    # the motion is not trivial: the shape moves by radians
    assert np.ptp(np.asarray(log.q)[:, 1]) > 1.0


def test_low_friction_slips_and_reaction_is_logged(model: RobotModel) -> None:
    log = run(model, 0.8, mu=0.05)
    assert log.first("slip") is not None
    n = np.asarray(log.reaction)
    assert n.shape[1] == 2 and n[0, 1] > 0  # normal force pushes up at the start


def test_uphill_slope_decelerates_more(model: RobotModel) -> None:
    flat, up = run(model, 1.0), run(model, 1.0, slope=math.radians(5.0))
    assert max(up.phi_g) < max(flat.phi_g)


def test_bad_settings_raise(model: RobotModel) -> None:
    with pytest.raises(ConfigError, match="physics_dt"):
        SimConfig(physics_dt=0.01, rate_hz=500.0).validate()
    cm = model.case_model("A")
    bad = PAPER_Q0.copy()
    bad[0] += 0.3
    with pytest.raises(InputError, match="does not close"):
        RollingSimulator(cm, None).run(bad)


def test_start_idle_gives_zero_torque_then_the_law(model: RobotModel) -> None:
    """start_idle 1 ms at 500 Hz with 1 ms physics steps: the first physics step gets zero torque (the
    first tick's generalised forces and reaction are the passive robot's), the second the law's first
    command, so after one period the state differs from the law-from-the-start run by the missing
    torque of one millisecond; the law's commands themselves are unchanged at tick 0 and the start
    idle outlasting the run leaves it passive. A negative or NaN start_idle is refused by name."""
    cm = model.case_model("A")

    def sim(**kw: float) -> RollingSimulator:
        return RollingSimulator(cm, SwitchingController(cm, ControlParams(kappa=0.8)),
                                SimConfig(rate_hz=500.0, physics_dt=1e-3, duration=0.01, **kw))

    law, idle = sim().run(), sim(start_idle=0.001).run()
    passive = RollingSimulator(cm, None, SimConfig(rate_hz=500.0, physics_dt=1e-3, duration=0.01)).run()
    assert np.array_equal(idle.torque[0], law.torque[0]) and np.any(law.torque[0] != 0.0)
    assert not np.any(idle.tau_model[0]) and np.any(law.tau_model[0])
    np.testing.assert_allclose(idle.reaction[0], passive.reaction[0], rtol=1e-9, atol=1e-9)
    assert abs(idle.qd[1][0] - law.qd[1][0]) > 1e-3  # rad/s: a millisecond without the law's torque
    assert np.array_equal(sim(start_idle=0.0).run().qd[1], law.qd[1])
    assert not np.any(np.array(sim(start_idle=1.0).run().tau_model))
    for bad in (-0.001, math.nan):
        with pytest.raises(ConfigError, match="start_idle"):
            SimConfig(start_idle=bad).validate()


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "fivebar_ros.cli.sim", *args], capture_output=True, text=True,
                          timeout=120)


def test_cli_writes_the_documented_csv(tmp_path) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "run.csv"
    png = tmp_path / "run.png"
    res = _cli("--kappa", "0.8", "--duration", "1.5", "--csv", str(out), "--plot", str(png))
    assert res.returncode == 0, res.stderr
    assert "passed 90 deg: yes" in res.stdout
    rows = list(csv.reader(out.open()))
    assert tuple(rows[0]) == CSV_COLUMNS
    data = rows[1:]
    assert {r[1] for r in data} <= {"cog", "shape", "passive"}
    assert data[-1][-1] == "landed"
    t = [float(r[0]) for r in data]
    assert t[1] - t[0] == pytest.approx(1 / 500.0)
    # tau on passive joints of case A (theta2, theta3) is zero
    assert all(float(r[15]) == 0.0 and float(r[16]) == 0.0 for r in data)
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize("args", [["--kappa", "nan"], ["--case", "Z"], ["--init-deg", "1,2,3"],
                                  ["--init-deg", "280,108,72,72,20"], ["--rate", "0"], ["--bogus"],
                                  ["--config", "/nonexistent"]])
def test_cli_bad_input_exits_2_with_a_message(args: list[str]) -> None:
    res = _cli(*args)
    assert res.returncode == 2, (res.returncode, res.stdout, res.stderr)
    assert "error" in res.stderr and "Traceback" not in res.stderr


def test_control_rate_choice_is_converged(model: RobotModel) -> None:
    """500 Hz (the default) gives the phi_G trajectory of 2 kHz to 0.25 deg over the Fig. 6 run (the
    zero-order hold's error is first order in the period: 250 Hz is about 3x further off; measured
    0.14 and 0.46 deg, the largest at the end, where the roll past 90 deg amplifies differences)."""
    cm = model.case_model("A")

    def phi_g_at(rate: float) -> np.ndarray:
        sim = RollingSimulator(cm, SwitchingController(cm, ControlParams(kappa=0.8)),
                               SimConfig(duration=1.0, rate_hz=rate, physics_dt=min(1e-3, 1 / rate)))
        log = sim.run()
        return np.interp(np.linspace(0, 1.0, 101), log.t, log.phi_g)

    fine = phi_g_at(2000.0)
    err_500 = np.degrees(np.abs(phi_g_at(500.0) - fine)).max()
    err_250 = np.degrees(np.abs(phi_g_at(250.0) - fine)).max()
    assert err_500 < 0.25
    assert err_250 > 2.0 * err_500


def test_shape_pd_gains_hold_the_shape_critically_damped(model: RobotModel) -> None:
    """Kp = 100, Kd = 20 (critically damped at 10 rad/s): a 5 deg step of theta1's reference settles
    to 2% in about 0.58 s (4 / zeta w_n = 0.4 s plus the one-sided settling of a double pole) without
    overshoot beyond 1%, while the robot rolls (shape-only strategy)."""
    cm = model.case_model("A")
    ref = list(PAPER_Q0[:4])
    ref[0] += math.radians(5.0)
    sim = RollingSimulator(cm, SwitchingController(cm, ControlParams(strategy="shape", theta_ref=tuple(ref))),
                           SimConfig(duration=0.9, rate_hz=500.0))
    log = sim.run()
    err = np.degrees(np.asarray(log.q)[:, 0] - ref[0])
    t = np.asarray(log.t)
    assert err[0] == pytest.approx(-5.0, abs=1e-6)
    assert np.abs(err[t >= 0.6]).max() < 0.1  # within 2% of the step
    assert err.max() < 0.05  # no overshoot


def test_lift_off_is_detected_from_the_normal_force(model: RobotModel) -> None:
    cm = model.case_model("A")
    sim = RollingSimulator(cm, None)
    assert sim.check_events(PAPER_Q0, None, np.array([0.0, 10.0])) == ""
    assert sim.check_events(PAPER_Q0, None, np.array([0.0, -1.0])) == "lift_off"
    assert sim.check_events(PAPER_Q0, None, np.array([20.0, 10.0])) == "slip"


def test_slope_experiment_of_sec5_switching_passes_shape_only_fails(model: RobotModel) -> None:
    """Sec. 5 on the 5 deg slope with Table 2's initial rates: the switching strategy (kappa 0.8,
    89.02 deg/s) rolls over and lands, the shape mode alone (92.78 deg/s) falls back. The switch is
    taken from the horizontal (phi_G > 90 deg + slope), where gravity starts to help."""
    cm = model.case_model("A", math.radians(5.0))

    def run_with(strategy: str, rate_deg: float):  # type: ignore[no-untyped-def]
        qd0 = np.zeros(5)
        qd0[4] = math.radians(rate_deg)
        sim = RollingSimulator(cm, SwitchingController(cm, ControlParams(strategy=strategy, kappa=0.8)),
                               SimConfig(duration=2.5))
        return sim.run(PAPER_Q0, qd0)

    switching = run_with("switching", 89.02)
    assert switching.first("landed") is not None
    k = switching.t.index(switching.switch_time)
    assert switching.phi_g[k] > math.radians(95.0) >= switching.phi_g[k - 1]
    assert run_with("shape", 92.78).first("fell_back") is not None
