"""Model-side geometric features for depth-only matching: oriented points, FPFH, PPF table.

Computed from the mesh (no teaching files needed, so every taught model, old or new, has them)
the first time an object is estimated with the ``oriented_points`` source, and cached on the
:class:`~mpgpose.objects.model.ObjectModel` per parameter set. Deterministic: the surface
samples come from a fixed-seed generator and voxel averaging orders voxels by coordinate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..perception.geometric import (
    OrientedPoints,
    PPFModel,
    build_ppf_model,
    model_oriented_points,
)
from .model import model_cached


@dataclass
class ShapeFeatures:
    """Geometric features of one model (object frame, metres).

    Attributes
    ----------
    coarse : OrientedPoints
        Voxel-averaged oriented points at ``voxel`` with FPFH (the points PPF voting uses).
    ppf : PPFModel
        Hashed point-pair features of ``coarse``.
    dense : OrientedPoints
        Finer samples (``voxel / 4``) of the surface: ICP target, depth verification and the
        model points matched oriented points are associated with.
    voxel : float
        Coarse voxel size (m).
    """

    coarse: OrientedPoints
    ppf: PPFModel
    dense: OrientedPoints
    voxel: float


def shape_features(
    model, voxel_frac: float, fpfh_radius_frac: float, ppf_angle_deg: float,
    ppf_max_per_bin: int = 256,
) -> ShapeFeatures:  # fmt: skip
    """The (cached) :class:`ShapeFeatures` of ``model`` (an ObjectModel).

    ``voxel = voxel_frac × diameter``, FPFH radius ``fpfh_radius_frac × diameter``, PPF angle
    quantization ``ppf_angle_deg``; the PPF distance step is the voxel; at most
    ``ppf_max_per_bin`` pairs per PPF bin.
    """

    def make() -> ShapeFeatures:
        d = float(model.info.diameter)
        voxel = voxel_frac * d
        v, f = model.mesh.vertices, model.mesh.faces
        coarse = model_oriented_points(v, f, voxel, fpfh_radius_frac * d)
        ppf = build_ppf_model(coarse.points, coarse.normals, voxel, np.deg2rad(ppf_angle_deg),
                              ppf_max_per_bin)  # fmt: skip
        dense = model_oriented_points(v, f, voxel / 4, None, n_samples=80_000)
        return ShapeFeatures(coarse, ppf, dense, voxel)

    key = (float(voxel_frac), float(fpfh_radius_frac), float(ppf_angle_deg), int(ppf_max_per_bin))
    return model_cached(model, "_shape_features", key, make)
