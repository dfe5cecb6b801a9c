"""Overlays on the colour frame: the model's outline and pose flags, projected with ``K``.

Projection is the pinhole model of :mod:`mpgpose.objects.render` (OpenCV axes, pixel centres
at integer coordinates): a camera-frame point ``p_cam`` lands at ``(K p_cam)[:2] / z``.
The image is shown with pixel ``(u, v)`` centred at data coordinates ``(u, v)``, so everything
drawn in pixel coordinates lines up with the frame exactly.

- **Outline**: the boundary of the model's silhouette at a pose, i.e. the contour of the mask
  that the ray-cast renderer produces for the mesh at ``T_cam_obj`` (outer boundary and holes;
  pixels on the mask's inner edge). The mode pose of each input is drawn strong
  (:data:`OUTLINE_COLOR`, 1.6 px), ``n_faint`` sampled poses faint (same colour, 35% opacity,
  0.8 px).
- **Flags**: each sample as in :mod:`mpgpose.plots.flags` (pole along z, pennant along x, foot
  at ``t``), projected; flags with any point less than 1 cm in front of the camera are skipped.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
from matplotlib import patheffects
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from ..errors import InputError
from ..geometry import quat_to_matrix
from ..objects.mesh import TexturedMesh
from ..objects.render import RenderItem, project, render
from .figure import new_figure, rc_context, save_figure
from .flags import flag_geometry, pennant_color, pole_color, sample_alpha
from .posesets import PoseSet

OUTLINE_COLOR = "#ffdd00"
"""Colour of the model outline (strong at the mode pose, faint at sampled poses)."""
_MIN_Z = 0.01


def T_from_qt(q: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(4, 4) ``T_cam_obj`` from a quaternion (wxyz) and a translation (metres)."""
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(np.asarray(q, float))
    T[:3, 3] = np.asarray(t, float)
    return T


def silhouette_mask(
    mesh: TexturedMesh, T_cam_obj: np.ndarray, K: np.ndarray, width: int, height: int
) -> np.ndarray:
    """(height, width) bool: pixels whose centre ray hits ``mesh`` placed at ``T_cam_obj``."""
    r = render([RenderItem(mesh, np.asarray(T_cam_obj, float))], K, width, height, shade=False)
    return r.item >= 0


def mask_contours(mask: np.ndarray) -> list[np.ndarray]:
    """Boundary polylines ``(m, 2)`` (x, y pixels, closed) of every region and hole of ``mask``.

    The points are the mask's own boundary pixels (8-connected contour, no simplification).
    """
    m = np.ascontiguousarray(mask, dtype=np.uint8)
    if not m.any():
        return []
    cs, _ = cv2.findContours(m, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    out = []
    for c in cs:
        p = c[:, 0, :].astype(float)
        out.append(np.vstack([p, p[:1]]))
    return out


def outline(
    mesh: TexturedMesh, T_cam_obj: np.ndarray, K: np.ndarray, width: int, height: int
) -> list[np.ndarray]:
    """Silhouette boundary polylines of ``mesh`` at ``T_cam_obj`` (see :func:`mask_contours`)."""
    return mask_contours(silhouette_mask(mesh, T_cam_obj, K, width, height))


def project_flags(
    K: np.ndarray, q_cam: np.ndarray, t_cam: np.ndarray, length: float
) -> tuple[np.ndarray, np.ndarray]:
    """Flags projected into the image: poles ``(n, 2, 2)`` and pennants ``(n, 3, 2)`` (pixels).

    Flags with a point closer than 1 cm to the camera plane (or behind it) are dropped.
    """
    poles, pennants = flag_geometry(q_cam, t_cam, length)
    if len(poles) == 0:
        return np.zeros((0, 2, 2)), np.zeros((0, 3, 2))
    ok = (poles[..., 2].min(1) > _MIN_Z) & (pennants[..., 2].min(1) > _MIN_Z)
    poles, pennants = poles[ok], pennants[ok]
    n = len(poles)
    uv_p = project(K, poles.reshape(-1, 3)).reshape(n, 2, 2)
    uv_f = project(K, pennants.reshape(-1, 3)).reshape(n, 3, 2)
    return uv_p, uv_f


def _as_rgb(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] < 3:
        raise InputError(f"expected an (H, W, 3) colour image, got {img.shape}", field="image")
    return img[..., :3]


def draw_overlay(
    ax,
    image: np.ndarray,
    K: np.ndarray,
    sets: Sequence[PoseSet],
    *,
    mesh: TexturedMesh | None = None,
    n_faint: int = 5,
    flag_length: float | None = None,
    legend: bool = True,
    draw_flags: bool = True,
) -> None:
    """Draw the frame, outlines and flags on a 2-D axes whose data coordinates become pixels.

    Parameters as in :func:`overlay_figure`.
    """
    img = _as_rgb(image)
    H, W = img.shape[:2]
    K = np.asarray(K, float)
    if K.shape != (3, 3):
        raise InputError(f"intrinsics must be 3x3, got {K.shape}", field="K")
    if flag_length is None:
        flag_length = 0.75 * mesh.diameter() if mesh is not None else 0.05
    ax.imshow(img, extent=(-0.5, W - 0.5, H - 0.5, -0.5), interpolation="nearest")
    ax.set_xlim(-0.5, W - 0.5)
    ax.set_ylim(H - 0.5, -0.5)
    ax.set_axis_off()
    handles = []
    for i, s in enumerate(sets):
        if mesh is not None:
            idx = np.nonzero(s.component >= 0)[0][: max(int(n_faint), 0)]
            for j in idx:
                for c in outline(mesh, T_from_qt(s.q_cam[j], s.t_cam[j]), K, W, H):
                    ax.plot(c[:, 0], c[:, 1], color=OUTLINE_COLOR, lw=0.8, alpha=0.35)
        if draw_flags and len(s):
            uv_p, uv_f = project_flags(K, s.q_cam, s.t_cam, flag_length)
            a = sample_alpha(len(s))
            halo = [patheffects.withStroke(linewidth=2.6, foreground="#202020", alpha=a)]
            ax.add_collection(
                LineCollection(uv_p, colors=pole_color(s.kind), lw=1.3, alpha=a, path_effects=halo)
            )
            ax.add_collection(
                PolyCollection(
                    uv_f, facecolors=pennant_color(i), edgecolors="#202020", lw=0.4, alpha=a
                )
            )
        if mesh is not None and s.mode_q is not None:
            for c in outline(mesh, T_from_qt(s.mode_q, s.mode_t), K, W, H):
                ax.plot(c[:, 0], c[:, 1], color=OUTLINE_COLOR, lw=1.6, solid_joinstyle="round")
        handles.append(Patch(facecolor=pennant_color(i), label=s.label or f"input {i + 1}"))
    if mesh is not None:
        handles.append(Line2D([], [], color=OUTLINE_COLOR, lw=1.6, label="outline at mode"))
    if legend and handles:
        ax.legend(handles=handles, loc="upper left", framealpha=0.8)


def overlay_figure(
    image: np.ndarray,
    K: np.ndarray,
    sets: Sequence[PoseSet],
    *,
    mesh: TexturedMesh | None = None,
    n_faint: int = 5,
    flag_length: float | None = None,
    width_px: int | None = None,
    height_px: int | None = None,
    legend: bool = True,
    draw_flags: bool = True,
) -> Figure:
    """The frame with outlines and flags of every pose set.

    Parameters
    ----------
    image
        (H, W, 3) uint8 RGB frame (or (H, W) grey).
    K
        (3, 3) intrinsics of the frame (pixels).
    sets
        Pose sets (camera frame); set ``i`` gets pennant colour ``pennant_color(i)``.
    mesh
        Object mesh in metres; without it only flags are drawn.
    n_faint
        Sampled poses (the first non-uniform samples of each set) whose outline is drawn faint.
    flag_length
        Pole length in metres; default 0.75 mesh diameters, else 5 cm.
    width_px, height_px
        Figure size; default the image size (then figure pixel = image pixel). Another size
        shows the whole frame scaled, aspect kept, letter-boxed in white.
    legend
        Label each set with its pennant colour.
    draw_flags
        Draw the flags (outlines only when False).

    Returns
    -------
    Figure
        Axes ``fig.mpgpose_axes`` spans the figure; its data coordinates are image pixels.
    """
    img = _as_rgb(image)
    H, W = img.shape[:2]
    fig = new_figure(width_px or W, height_px or H)
    with rc_context():
        ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
        draw_overlay(
            ax,
            img,
            K,
            sets,
            mesh=mesh,
            n_faint=n_faint,
            flag_length=flag_length,
            legend=legend,
            draw_flags=draw_flags,
        )
        fig.mpgpose_axes = ax
    return fig


def plot_overlay(
    image: np.ndarray, K: np.ndarray, sets: Sequence[PoseSet], out_path: str | Path, **kwargs
) -> Path:
    """Write :func:`overlay_figure` ``(image, K, sets, **kwargs)`` to ``out_path`` (PNG/SVG)."""
    return save_figure(overlay_figure(image, K, sets, **kwargs), out_path)
