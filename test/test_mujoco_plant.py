"""MuJoCo plant: the MJCF against robot.yaml, and the floor-contact runs against the
pinned-pivot Pinocchio simulator (Sec. 4.1 start, passive and Fig. 6 runs at 1 kHz).

Tolerances (docs/mujoco.md gives the measured figures):
- model: masses, lengths, COM offsets and inertias exact to 1e-12 (text round trip at 10 digits);
  kinematics and kinetic energy of random closed shapes against Pinocchio to 1e-6 (m, relative);
- agreement while the pivot sticks (rows strictly before the first event of either run, where both
  controllers are in the same mode): phi_G within 0.5 deg (the agreement required of the contact
  plant); the pivot's normal force within 5 % and the tangential within 5 % of max(|F_t|, 0.1 F_n)
  (F_t crosses zero).
"""

from __future__ import annotations

import math
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from fivebar_ros.model import kinematics as kin
from fivebar_ros.control.law import ControlParams, SwitchingController
from fivebar_ros.model.dynamics import VERTEX_NAMES, RobotModel
from fivebar_ros.errors import ConfigError, InputError
from fivebar_ros.sim.mujoco_model import MujocoParams, compile_model, device_torque_limits, generate_mjcf, vertex_sites
from fivebar_ros.sim.mujoco_plant import SLIP_DISTANCE, MujocoPlant, PlantLog, run_plant
from fivebar_ros.sim.simulator import PAPER_Q0, PAPER_QD0, RollingSimulator, SimConfig, SimLog
from fivebar_ros.model.urdf import com_in_link_frame

RATE = 1000.0
PHI_G_TOL = math.radians(0.5)
FORCE_REL_TOL = 0.05


# -- the MJCF ---------------------------------------------------------------------------------
def test_mjcf_mass_properties_and_lengths_match_robot_yaml(model: RobotModel) -> None:
    robot = model.robot
    limits = device_torque_limits()
    m = compile_model(generate_mjcf(robot, limits))
    assert mujoco.mj_getTotalmass(m) == pytest.approx(robot.total_mass, abs=1e-12)
    for name, link in robot.links.items():
        b = m.body(name)
        cx, cy = com_in_link_frame(robot, link)
        assert b.mass[0] == pytest.approx(link.mass, abs=1e-12)
        np.testing.assert_allclose(b.ipos, [cx, 0.0, cy], atol=1e-12)  # front view y -> world z
        np.testing.assert_allclose(b.inertia, [link.inertia] * 3, atol=1e-12)
    # each child body sits at its parent joint: the parent's length or 0 (left_base_joint at the origin)
    for child, parent in (("left_distal_link", "left_proximal_link"), ("right_proximal_link", "base_link"),
                          ("right_distal_link", "right_proximal_link")):
        assert m.body(child).pos[0] == pytest.approx(robot.links[parent].length, abs=1e-12)
    assert m.body("left_proximal_link").pos[0] == 0.0
    for site, link in (("left_distal_tip", "left_distal_link"), ("right_distal_tip", "right_distal_link")):
        assert m.site(site).pos[0] == pytest.approx(robot.links[link].length, abs=1e-12)
    for joint, (body, x) in vertex_sites(robot).items():
        g = m.geom(f"vertex_{joint}")
        assert m.body(int(g.bodyid[0])).name == body and g.pos[0] == pytest.approx(x, abs=1e-12)
    for j in robot.actuated_joints:
        np.testing.assert_allclose(m.actuator(j).ctrlrange, [-limits[j], limits[j]])
    np.testing.assert_allclose(m.opt.gravity, [0.0, 0.0, -robot.gravity])
    assert m.neq == 1 and m.nu == 2 and m.nv == 7


def test_mjcf_rejects_bad_parameters(model: RobotModel) -> None:
    with pytest.raises(ConfigError, match="contact_timeconst"):
        MujocoParams(timestep=2e-3, contact_timeconst=1e-3).validate()  # below MuJoCo's 2 timesteps
    with pytest.raises(ConfigError, match="integrator"):
        MujocoParams(integrator="leapfrog").validate()
    with pytest.raises(ConfigError, match="torque limit"):
        generate_mjcf(model.robot, {"left_motor_joint": 6.0})


@pytest.mark.parametrize("case", ["A", "C", "E_rev"])
def test_placement_kinematics_and_kinetic_energy_match_pinocchio(model: RobotModel, case: str) -> None:
    """Random closed shapes (seeded) placed in MuJoCo: vertices, COM and kinetic energy against the
    Pinocchio case model (an independent tree, root and coordinates)."""
    rng = np.random.default_rng(13)
    cm = model.case_model(case)
    sim = RollingSimulator(cm, None, SimConfig())
    for _ in range(3):
        t2, t4 = PAPER_Q0[1] + rng.uniform(-0.3, 0.3), PAPER_Q0[3] + rng.uniform(-0.3, 0.3)
        theta = kin.solve_closure((t2, t4), (1, 3), cm.lengths, mode=1)
        q = np.array([*theta, rng.uniform(0.1, 0.6)])
        qd = sim.project(q, rng.normal(0.0, 1.0, 5))[1]
        plant = MujocoPlant(model, case, q0=q, qd0=qd)
        qm, qdm = plant.model_state()
        np.testing.assert_allclose(np.mod(qm[:4] - q[:4] + math.pi, 2 * math.pi) - math.pi, 0.0, atol=1e-9)
        assert qm[4] == pytest.approx(q[4], abs=1e-9)
        np.testing.assert_allclose(qdm, qd, atol=1e-9)
        gt = plant.ground_truth()
        np.testing.assert_allclose(gt["com"], cm.com(q), atol=1e-6)
        piv = plant.data.geom_xpos[plant._vertex_geom[cm.case.pivot_joint]][[0, 2]]
        verts = {v: plant.data.geom_xpos[g][[0, 2]] - piv for v, g in plant._vertex_geom.items()}
        ref = cm.vertices(q)
        # VERTEX_NAMES rows -> model joint index: pivot theta2, theta1, coupling theta5, theta4, theta3
        for row, k in zip(range(len(VERTEX_NAMES)), (1, 0, 4, 3, 2), strict=True):
            v = verts[cm.case.joints[k]]
            np.testing.assert_allclose([cm.case.view * v[0], v[1]], ref[row], atol=1e-6)
        # kinetic energy with MuJoCo's mass matrix at the pinned-pivot velocity (the plant starts the
        # pivot sphere rolling: its centre moves at -r w; undo that on the base slides)
        M = np.zeros((plant.model.nv, plant.model.nv))
        mujoco.mj_fullM(plant.model, plant.data, M)  # MuJoCo 4: (m, d, dst)
        w, vc = plant._geom_motion(plant._vertex_geom[cm.case.pivot_joint])
        v = plant.data.qvel.copy()
        v[plant._slide_v] -= vc[[0, 2]]
        assert 0.5 * v @ M @ v == pytest.approx(cm.energy(q, qd)[0], rel=1e-9)
        assert abs(plant.heights()[cm.case.pivot_joint]) < 1e-6  # the pivot on the floor (sunk by its load)


# -- the plant interface ----------------------------------------------------------------------
def test_step_validates_saturates_and_keeps_time(model: RobotModel) -> None:
    plant = MujocoPlant(model)
    with pytest.raises(InputError):
        plant.step(np.array([math.nan, 0.0]), 1e-3)
    with pytest.raises(InputError):
        plant.step(np.zeros(3), 1e-3)
    plant.step(np.array([10.0, -10.0]), 1e-3)  # beyond the 6 N m of devices.yaml
    np.testing.assert_allclose(plant.torque, [6.0, -6.0])
    np.testing.assert_allclose(plant.sensors().effort, [0.0, 6.0, 0.0, -6.0])  # encoder order
    for _ in range(7):
        plant.step(np.zeros(2), 3e-4)  # not a multiple of the MuJoCo step: the remainder carries
    assert plant.t == pytest.approx(1e-3 + 7 * 3e-4, abs=1e-15)
    assert abs(plant.data.time - plant.t) <= 0.5 * plant.model.opt.timestep + 1e-12


def test_default_path_does_not_import_mujoco() -> None:
    code = ("import sys, fivebar_ros.cli.sim, fivebar_ros.sim.plant, fivebar_ros.sim.simulator, fivebar_ros.sim.mujoco_model; "
            "sys.exit(1 if 'mujoco' in sys.modules else 0)")
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


# -- agreement with the pinned-pivot model ----------------------------------------------------
def _pair(model: RobotModel, kappa: float | None, mu: float = 1.0) -> tuple[SimLog, PlantLog, MujocoPlant]:
    cm = model.case_model("A")

    def ctrl() -> SwitchingController | None:
        return None if kappa is None else SwitchingController(cm, ControlParams(kappa=kappa))

    ref = RollingSimulator(cm, ctrl(), SimConfig(rate_hz=RATE, duration=1.5, mu=mu)).run()
    plant = MujocoPlant(model, "A", params=MujocoParams(mu=mu))
    return ref, run_plant(plant, ctrl(), RATE, 1.5), plant


@pytest.fixture(scope="module")
def runs(model: RobotModel) -> dict[float | None, tuple[SimLog, PlantLog, MujocoPlant]]:
    return {k: _pair(model, k) for k in (None, 1.0, 0.8, 0.1)}


def _window(ref: SimLog, log: PlantLog) -> int:
    """Rows strictly before the first event of either run."""
    t_ref = ref.events[0][0] if ref.events else ref.t[-1]
    t_mj = log.contact_events[0][0] if log.contact_events else log.t[-1]
    return int(round(min(t_ref, t_mj) * RATE))


@pytest.mark.parametrize("kappa", [None, 1.0, 0.8, 0.1])
def test_phi_g_and_pivot_force_agree_while_the_pivot_sticks(runs, kappa) -> None:  # type: ignore[no-untyped-def]
    ref, log, _ = runs[kappa]
    n = _window(ref, log)
    assert n > 100  # a real stretch of sticking
    dphi = np.abs(np.asarray(log.phi_g[:n]) - np.asarray(ref.phi_g[:n]))
    assert dphi.max() < PHI_G_TOL, f"phi_G parts by {math.degrees(dphi.max()):.3f} deg at t={dphi.argmax() / RATE}"
    same = np.array([a == b for a, b in zip(log.mode[:n], ref.mode[:n], strict=True)])
    assert same.sum() >= n - 2  # the switch to shape mode may fall one control period apart
    f_mj = np.asarray(log.pivot_force[:n])[same]  # (normal, tangential)
    f_ne = np.asarray(ref.reaction[:n])[same][:, ::-1]  # Newton-Euler m (a_G - g): (x, y) -> (n, t)
    assert np.all(np.abs(f_mj[:, 0] - f_ne[:, 0]) <= FORCE_REL_TOL * np.abs(f_ne[:, 0]))
    scale_t = np.maximum(np.abs(f_ne[:, 1]), 0.1 * np.abs(f_ne[:, 0]))
    assert np.all(np.abs(f_mj[:, 1] - f_ne[:, 1]) <= FORCE_REL_TOL * scale_t)
    assert max(np.abs(log.slip[:n])) < 1e-5  # a sticking pivot creeps by micrometres at most
    assert max(log.residual[:n]) < 1e-5  # the loop closure's drift (m)


def test_kappa_1_falls_back_like_the_pinned_model(runs) -> None:  # type: ignore[no-untyped-def]
    ref, log, plant = runs[1.0]
    assert ref.first("fell_back") is not None and log.first("fell_back") is not None
    assert max(log.phi_g) < math.radians(90.0) and "shape" not in log.mode
    assert abs(log.first("fell_back") - ref.first("fell_back")) < 0.01  # type: ignore[operator]
    assert plant.case.name == "A"


@pytest.mark.parametrize("kappa", [0.8, 0.1])
def test_fig6_runs_pass_90_deg_and_land_on_the_next_case(runs, kappa: float) -> None:  # type: ignore[no-untyped-def]
    ref, log, plant = runs[kappa]
    assert max(log.phi_g) > math.radians(90.0) and ref.first("landed") is not None
    assert log.first("landed") is not None and log.first("fell_back") is None
    assert abs(log.first("landed") - ref.first("landed")) < 0.01  # type: ignore[operator]
    # relabelled: case B, whose pivot is the vertex that landed (case A's model theta1 joint)
    case_a = plant.robot_model.case("A")
    assert plant.case.name == case_a.next_case and plant.case.pivot_joint == case_a.joints[0]
    assert {case_a.pivot_joint, case_a.joints[0]} <= plant.contacts


def test_passive_run_slides_where_the_pinned_model_flags_slip(runs) -> None:  # type: ignore[no-untyped-def]
    """The pinned model flags slip when |F_t| > mu F_n; on the contact the friction saturates at the
    cone at the same moment (the pivot then slides until link 3 falls back on the floor)."""
    ref, log, _ = runs[None]
    t_slip = ref.first("slip")
    assert t_slip is not None
    f = np.asarray(log.pivot_force)
    use = np.abs(f[:, 1]) / np.maximum(f[:, 0], 1e-9)
    k = int(np.argmax(use >= 0.999))
    assert use[k] >= 0.999 and abs(log.t[k] - t_slip) <= 3e-3
    assert log.first("fell_back") is not None


def test_slippery_floor_slips(model: RobotModel) -> None:
    """mu 0.15 is below the friction the kappa 0.8 run needs (~0.23): the pinned model flags slip, and
    on the contact the pivot slides past SLIP_DISTANCE, later than the flag (it must travel)."""
    ref, log, _ = _pair(model, 0.8, mu=0.15)
    t_flag, t_slip = ref.first("slip"), log.first("slip")
    assert t_flag is not None and t_slip is not None and t_slip >= t_flag
    k = log.t.index(t_slip)
    assert abs(log.slip[k]) > SLIP_DISTANCE


def test_fast_start_lifts_off(model: RobotModel) -> None:
    """phi_dot0 = 600 deg/s: the centrifugal pull exceeds gravity at once; the pinned model flags
    lift-off (negative normal force), and on the contact the robot leaves the floor."""
    cm = model.case_model("A")
    qd0 = PAPER_QD0.copy()
    qd0[4] = math.radians(600.0)
    ref = RollingSimulator(cm, None, SimConfig(rate_hz=RATE)).run(PAPER_Q0, qd0)
    assert ref.first("lift_off") is not None and ref.first("lift_off") < 0.01  # type: ignore[operator]
    log = run_plant(MujocoPlant(model, "A", qd0=qd0), None, RATE, 0.05, stop_on=("lift_off",))
    assert log.first("lift_off") is not None and not log.contacts[-1]


def test_interface_matches_rolling_plant(model: RobotModel) -> None:
    """The mock driver's view: the same constructor arguments, sensors and ground-truth keys."""
    from fivebar_ros.sim.plant import RollingPlant

    pin, mj = RollingPlant(model, "A", 0.0, PAPER_Q0, PAPER_QD0, 1e-3), MujocoPlant(model, "A", 0.0, PAPER_Q0, PAPER_QD0, 1e-3)
    assert set(pin.ground_truth()) <= set(mj.ground_truth())
    a, b = pin.sensors(), mj.sensors()
    assert a.joint_names == b.joint_names
    np.testing.assert_allclose(b.position, a.position, atol=1e-9)
    np.testing.assert_allclose(b.velocity, a.velocity, atol=1e-9)
    assert b.gyro_rate == pytest.approx(a.gyro_rate, abs=1e-9) and b.base_angle == pytest.approx(a.base_angle)
    np.testing.assert_allclose(mj.physical()[0], pin.physical()[0], atol=1e-9)
    assert mj.case.name == pin.case.name and mj.case_model is pin.case_model


@pytest.mark.parametrize(("kappa", "expect"), [("0.8", ("passed 90 deg: yes", "end: landed")),
                                               ("1.0", ("passed 90 deg: no", "end: fell_back"))])
def test_cli_plant_mujoco(kappa: str, expect: tuple[str, str], capsys: pytest.CaptureFixture[str]) -> None:
    """The agreement runs of docs/mujoco.md: fivebar-sim --plant mujoco --kappa 0.8/1.0 --rate 1000."""
    from fivebar_ros.cli.sim import main

    assert main(["--plant", "mujoco", "--kappa", kappa, "--rate", "1000"]) == 0
    out = capsys.readouterr().out
    assert all(e in out for e in expect) and "contact events" in out


def test_roll_mujoco_gives_each_step_the_case_it_lands_in(model: RobotModel,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """The landing guard (``landing_horizon``) needs the next case's model; the MuJoCo runner gives
    each step's law the model of its case's ``next_case``, as the pinned runner does."""
    from fivebar_ros.sim import mujoco_plant
    from fivebar_ros.sim.multistep import StepLaw

    made: list[tuple[str, str | None]] = []

    class Recording(StepLaw):
        def __init__(self, cm, params=None, next_model=None):  # type: ignore[no-untyped-def]
            made.append((cm.case.name, None if next_model is None else next_model.case.name))
            super().__init__(cm, params, next_model)

    monkeypatch.setattr(mujoco_plant, "StepLaw", Recording)
    plant = MujocoPlant(model, "A", params=MujocoParams(mu=1.0))
    mujoco_plant.roll_mujoco(plant, model, 1, RATE, 0.02, lambda *_: ControlParams(friction_limit=0.4,
                                                                                 landing_horizon=0.02))
    assert made == [("A", model.case_model("A").case.next_case)]
