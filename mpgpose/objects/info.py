"""BOP ``models_info`` entries computed from a mesh (diameter, bounding box, symmetries)."""

from __future__ import annotations

import numpy as np

from ..io.bop import ModelInfo
from .mesh import TexturedMesh


def compute_model_info(
    mesh: TexturedMesh,
    symmetries_discrete: list[np.ndarray] | None = None,
    symmetries_continuous: list[dict] | None = None,
) -> ModelInfo:
    """ModelInfo (metres) of ``mesh``: diameter, axis-aligned box, and the given symmetries.

    Parameters
    ----------
    mesh
        Mesh in metres, object frame.
    symmetries_discrete
        (4, 4) ``T_obj_obj`` transforms (metres) that leave the appearance unchanged, identity
        excluded.
    symmetries_continuous
        ``{"axis": (3,), "offset": (3,) m}`` dicts.
    """
    lo = mesh.vertices.min(0)
    hi = mesh.vertices.max(0)
    return ModelInfo(
        diameter=mesh.diameter(),
        min_xyz=lo,
        size_xyz=hi - lo,
        symmetries_discrete=list(symmetries_discrete or []),
        symmetries_continuous=list(symmetries_continuous or []),
    )
