"""Pure-NumPy rotation maths: quaternions, dual quaternions, tangent charts and chart changes.

Conventions (docs/conventions.md): Hamilton product, scalar first ``(w, x, y, z)``; a pose
``(q, t)`` maps object to reference coordinates, ``p_ref = R(q) p_obj + t``. All functions are
batch-first and broadcast over leading axes.
"""

from .chart import (
    chart_change,
    chart_change_jacobian,
    from_chart,
    gibbs_compose,
    gibbs_compose_jacobians,
    gibbs_rotate,
    gibbs_to_matrix,
    to_chart,
)
from .dualquat import dq_from_qt, dq_mul, dq_to_qt
from .quaternion import (
    canonical,
    matrix_to_quat,
    qconj,
    qinv,
    qmul,
    quat_angle,
    quat_distance,
    quat_from_axis_angle,
    quat_to_matrix,
    rotate,
    skew,
)
from .rigid import compose_qt, inverse_qt

__all__ = [
    "canonical",
    "chart_change",
    "chart_change_jacobian",
    "compose_qt",
    "dq_from_qt",
    "dq_mul",
    "dq_to_qt",
    "from_chart",
    "gibbs_compose",
    "gibbs_compose_jacobians",
    "gibbs_rotate",
    "gibbs_to_matrix",
    "inverse_qt",
    "matrix_to_quat",
    "qconj",
    "qinv",
    "qmul",
    "quat_angle",
    "quat_distance",
    "quat_from_axis_angle",
    "quat_to_matrix",
    "rotate",
    "skew",
    "to_chart",
]
