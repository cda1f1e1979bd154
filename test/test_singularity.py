"""Fig. 8's condition map (fivebar_ros.control.singularity.condition_map). ROS-free, small grids.

Cross-checks: each map value against M_G and M_S assembled here from Eq. (14) and numpy's 2-norm
condition number, and against what the controller itself computes at that state; NaN exactly where
the shape cannot close; two properties that hold analytically: the mirror image about link 3's line
(every link's centre of mass lies on its axis, so the other assembly mode at -theta has the same
matrices up to signs), and the parallel (actuation) singularity where the coupling joint lies on
link 3's line, at which both mode matrices are singular.
Tolerances: relative 1e-8 on condition numbers below 1e4 (the SVD's round-off grows with cond).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from fivebar_ros.control.law import SHAPE_JOINTS, ControlParams, SwitchingController, condition_numbers
from fivebar_ros.control.singularity import condition_map
from fivebar_ros.errors import ClosureError
from fivebar_ros.model import kinematics as kin
from fivebar_ros.model.dynamics import CaseModel, RobotModel

SEED = 8
RTOL = 1e-8
WELL_CONDITIONED = 1e4  # below this the comparisons use RTOL
PHI = math.radians(20.0)
CASES = ("A", "B", "C", "D", "E")


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel.load()


def _mode_matrices(model: CaseModel, theta: np.ndarray, phi: float, cog_joint: int) -> tuple[np.ndarray, np.ndarray]:
    """(M_G, M_S) from Eq. (14) as the paper writes it: unknowns (q_ddot, phi_G_ddot, f, tau), rows the
    dynamics, the phi_G acceleration (Eq. 12) and the loop closure (Eq. 13); M_G drops the columns of
    the COG-mode joint and phi_G_ddot, M_S those of the case's two shape joints (1-based here)."""
    terms = model.terms(np.array([*theta, phi]), np.zeros(5))
    Z = model.torque_columns
    W = np.zeros((8, 10))
    W[:5, :5], W[:5, 6:8], W[:5, 8:] = terms.M, terms.psi.T, -Z  # M q'' + Psi^T (-f) ... = tau terms
    W[5, :5], W[5, 5] = terms.L, -1.0  # L q'' - phi_G'' = -K
    W[6:8, :5] = terms.psi  # Psi q'' = -Psi' q'
    drop_g = {cog_joint - 1, 5}
    drop_s = {j - 1 for j in SHAPE_JOINTS[model.case.arrangement]}
    return (W[:, [c for c in range(10) if c not in drop_g]], W[:, [c for c in range(10) if c not in drop_s]])


def test_axes_shape_and_closure_area(robot: RobotModel) -> None:
    model = robot.case_model("A")
    n = 15
    a, b, cg, cs = condition_map(model, n=n)
    assert a.shape == b.shape == (n,) and cg.shape == cs.shape == (n, n)
    assert a[0] == 0.0 and a[-1] == pytest.approx(2 * math.pi)
    closes = np.zeros((n, n), dtype=bool)
    for i, x in enumerate(a):
        for k, y in enumerate(b):
            try:
                kin.solve_closure((x, y), (1, 3), model.lengths, 1)
                closes[i, k] = True
            except ClosureError:
                pass
    # NaN (area c) exactly where the shape cannot close, and both kinds of points exist
    assert np.array_equal(np.isfinite(cg), closes) and np.array_equal(np.isfinite(cs), closes)
    assert 0 < closes.sum() < n * n
    assert np.all(cg[closes] >= 1.0) and np.all(cs[closes] >= 1.0)


@pytest.mark.parametrize("case", CASES)
def test_map_matches_eq14_and_the_controller(robot: RobotModel, case: str) -> None:
    """At seeded points of the grid: the map is cond_2 of the mode matrices of Eq. (14) at (a_i, b_k)
    (not transposed, the law's COG joint and the case's shape joints), and what the controller's
    step reports as cond_g/cond_s at that state."""
    model = robot.case_model(case)
    n = 11
    a, b, cg, cs = condition_map(model, n=n, phi=PHI)
    params = ControlParams()
    ctrl = SwitchingController(model, params)
    ok = np.argwhere(np.isfinite(cg) & (cg < WELL_CONDITIONED) & (cs < WELL_CONDITIONED))
    assert len(ok) >= 10, f"case {case}: only {len(ok)} well-conditioned closing points"
    rng = np.random.default_rng(SEED)
    for i, k in ok[rng.choice(len(ok), size=10, replace=False)]:
        theta = kin.solve_closure((a[i], b[k]), (1, 3), model.lengths, 1)
        assert kin.wrap(theta[1] - a[i]) == pytest.approx(0.0, abs=1e-12)  # pair (1, 3): theta2 on axis 0
        assert kin.wrap(theta[3] - b[k]) == pytest.approx(0.0, abs=1e-12)
        MG, MS = _mode_matrices(model, theta, PHI, params.cog_joint)
        assert cg[i, k] == pytest.approx(np.linalg.cond(MG, 2), rel=RTOL), (case, i, k)
        assert cs[i, k] == pytest.approx(np.linalg.cond(MS, 2), rel=RTOL), (case, i, k)
        ctrl.reset()
        step = ctrl.step(0.0, np.array([*theta, PHI]), np.zeros(5))
        assert (step.cond_g, step.cond_s) == pytest.approx((cg[i, k], cs[i, k]), rel=RTOL), (case, i, k)


def test_other_pair_and_cog_joint(robot: RobotModel) -> None:
    """The arguments are used: another independent pair and COG-mode joint change the map consistently."""
    model = robot.case_model("A")
    a, b, cg, cs = condition_map(model, n=9, cog_joint=3, pair=(0, 2))
    ok = np.argwhere(np.isfinite(cg) & (cg < WELL_CONDITIONED) & (cs < WELL_CONDITIONED))
    assert len(ok) >= 5
    for i, k in ok[:5]:
        theta = kin.solve_closure((a[i], b[k]), (0, 2), model.lengths, 1)
        MG, MS = _mode_matrices(model, theta, PHI, 3)
        assert cg[i, k] == pytest.approx(np.linalg.cond(MG, 2), rel=RTOL)
        assert cs[i, k] == pytest.approx(np.linalg.cond(MS, 2), rel=RTOL)
        terms = model.terms(np.array([*theta, PHI]), np.zeros(5))
        assert condition_numbers(terms, model.torque_columns, 2, (0, 3)) == pytest.approx((cg[i, k], cs[i, k]),
                                                                                          rel=RTOL)


def test_phi_does_not_change_the_map(robot: RobotModel) -> None:
    """Sec. 4.3: phi (a rotation of the whole robot) leaves M, L and Psi, hence both matrices, unchanged."""
    model = robot.case_model("A")
    _, _, cg1, cs1 = condition_map(model, n=9, phi=math.radians(5.0))
    _, _, cg2, cs2 = condition_map(model, n=9, phi=math.radians(60.0))
    assert np.array_equal(np.isfinite(cg1), np.isfinite(cg2))
    ok = np.isfinite(cg1) & (cg1 < WELL_CONDITIONED) & (cs1 < WELL_CONDITIONED)
    assert ok.sum() >= 10
    np.testing.assert_allclose(cg1[ok], cg2[ok], rtol=RTOL)
    np.testing.assert_allclose(cs1[ok], cs2[ok], rtol=RTOL)


@pytest.mark.parametrize("case", ("A", "C"))
def test_mirror_image_in_the_other_assembly_mode(robot: RobotModel, case: str) -> None:
    """Mirroring the shape about link 3's line (theta -> -theta, which swaps the assembly mode) keeps
    both condition numbers: every link's centre of mass is on its axis, so the mass matrix, the phi_G
    row and the constraint Jacobian change only by signs of rows and columns. On the grid 0..2pi,
    -a_i is a_(n-1-i). (n = 12: a 13-point grid puts points exactly on the closure boundary, 60 and
    120 deg, where round-off decides between closing and not.)"""
    model = robot.case_model(case)
    assert all(link.com[1] == 0.0 for link in model.case.links)  # the premise
    n = 12
    _, _, cg_p, cs_p = condition_map(model, n=n, mode=1)
    _, _, cg_m, cs_m = condition_map(model, n=n, mode=-1)
    cg_r, cs_r = cg_m[::-1, ::-1], cs_m[::-1, ::-1]
    assert np.array_equal(np.isfinite(cg_p), np.isfinite(cg_r))
    ok = np.isfinite(cg_p) & (cg_p < WELL_CONDITIONED) & (cs_p < WELL_CONDITIONED)
    assert ok.sum() >= 10
    np.testing.assert_allclose(cg_p[ok], cg_r[ok], rtol=1e-7)  # (a_i and 2 pi - a_(n-1-i) differ by ulps)
    np.testing.assert_allclose(cs_p[ok], cs_r[ok], rtol=1e-7)
    # and the mode matters: the map of the other mode itself is a different map
    assert not np.allclose(cg_p[ok], cg_m[ok], rtol=1e-3)


def test_parallel_singularity_on_link_3s_line(robot: RobotModel) -> None:
    """Where the coupling joint lies on the line of link 3 (pivot, coupling and link 3's far end
    collinear), the passive joints' columns of Psi (theta2, theta3 in case A) are parallel: a loop
    force then balances with the actuator torques alone, [Psi^T  Z] loses rank, and both M_G and M_S
    are singular. On the diagonal theta2 = theta4 that happens near 261 deg; a 3x3 map centred on it
    is singular at the centre only."""
    model = robot.case_model("A")
    L = model.lengths

    def coupling_height(x: float) -> float:
        return float(kin.chain_points(kin.solve_closure((x, x), (1, 3), L, 1), L)["tip_a"][1])

    x = brentq(coupling_height, math.radians(255.0), math.radians(265.0), xtol=1e-15)
    theta = kin.solve_closure((x, x), (1, 3), L, 1)
    assert abs(coupling_height(x)) < 1e-12 and np.hypot(*kin.closure_residual(theta, L)) < 1e-12
    psi = kin.psi(theta, L)
    passive = [j for j in range(4) if j + 1 not in model.case.actuated]
    assert passive == [1, 2] and abs(np.linalg.det(psi[:, passive])) < 1e-12
    s = np.linalg.svd(np.hstack([psi.T, model.torque_columns]), compute_uv=False)
    assert s[-1] < 1e-12 * s[0]  # [Psi^T Z] has rank 3
    delta = math.radians(0.5)
    _, _, cg, cs = condition_map(model, n=3, span=(x - delta, x + delta))
    assert cg[1, 1] > 1e12 and cs[1, 1] > 1e12
    off = np.ones((3, 3), dtype=bool)
    off[1, 1] = False
    assert np.all(np.isfinite(cg[off])) and np.all(cg[off] < 1e-6 * cg[1, 1]) and np.all(cs[off] < 1e-6 * cs[1, 1])
    # ... and it approaches as the distance to it shrinks (cond(M_G) ~ 1/distance)
    _, _, cg_near, _ = condition_map(model, n=3, span=(x - delta / 100, x + delta / 100))
    assert cg_near[0, 0] > 30 * cg[0, 0]
