"""Sec. 4.3: condition numbers of M_G and M_S over the workspace (Fig. 8).

The shape is parametrised by two independent joints (theta2, theta4 as in Fig. 8); the dependent
ones come from :func:`fivebar_ros.model.kinematics.solve_closure` in the given assembly mode. A grid point
whose shape cannot close is area (c) and gets NaN. phi does not change either condition number
(the paper's observation; it is tested), so the map is evaluated at one phi.
"""

from __future__ import annotations

import math

import numpy as np

from fivebar_ros.model import kinematics as kin
from fivebar_ros.control.law import SHAPE_JOINTS, condition_numbers
from fivebar_ros.model.dynamics import CaseModel
from fivebar_ros.errors import ClosureError, ModelError


def condition_map(model: CaseModel, n: int = 121, cog_joint: int = 2, pair: tuple[int, int] = (1, 3),
                  mode: int = 1, phi: float = math.radians(20.0),
                  span: tuple[float, float] = (0.0, 2.0 * math.pi)) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(axis of pair[0], axis of pair[1], cond(M_G), cond(M_S)) on an n x n grid (rad; NaN: no closure)."""
    a_axis = np.linspace(span[0], span[1], n)
    b_axis = np.linspace(span[0], span[1], n)
    cond_g = np.full((n, n), np.nan)
    cond_s = np.full((n, n), np.nan)
    shape = tuple(j - 1 for j in SHAPE_JOINTS[model.case.arrangement])
    zero = np.zeros(5)
    for i, a in enumerate(a_axis):
        for k, b in enumerate(b_axis):
            try:
                theta = kin.solve_closure((a, b), pair, model.lengths, mode)
                terms = model.terms(np.array([*theta, phi]), zero)
            except (ClosureError, ModelError):
                continue
            cg, cs = condition_numbers(terms, model.torque_columns, cog_joint - 1, shape)  # type: ignore[arg-type]
            cond_g[i, k], cond_s[i, k] = cg, cs
    return a_axis, b_axis, cond_g, cond_s
