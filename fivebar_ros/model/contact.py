"""The landing criterion: one definition for the simulator, the plants and the estimator.

The robot rolls on its floor link (link 3: vertices 0, the pivot, and 4, its far end, in
:data:`fivebar_ros.model.dynamics.VERTEX_NAMES` order). It has *landed* when one of the other
vertices (1: the theta1 joint, the far end of link 2, where the next step's pivot is; 2: the
coupling; 3: the theta4 joint) reaches the floor, i.e. its height in the floor frame is at most a
tolerance: 0 for the simulators (which locate the contact instant), a millimetre for the estimator
(encoder quantisation and gyro drift put the estimated vertex a little off).
"""

from __future__ import annotations

import numpy as np

#: the vertices whose floor contact ends a rolling step (rows of CaseModel.vertices)
LANDING_CANDIDATES = (1, 2, 3)
#: the regular landing: the far end of link 2 (the next case's pivot, see fivebar_ros.model.impact)
NEXT_PIVOT_VERTEX = 1


def landing_vertex(vertices: np.ndarray, tolerance: float = 0.0) -> int | None:
    """The vertex (row index of ``vertices``, floor-frame positions in m, y up) that has landed:
    the lowest of :data:`LANDING_CANDIDATES` whose height is ``<= tolerance`` (m), or None."""
    heights = vertices[LANDING_CANDIDATES, 1]
    k = int(np.argmin(heights))
    return LANDING_CANDIDATES[k] if heights[k] <= tolerance else None
