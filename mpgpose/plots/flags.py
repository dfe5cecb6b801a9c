"""Pose samples drawn as flags in 3-D (the seed's picture of a pose posterior).

A sampled pose ``(q, t)`` (``T_cam_obj`` or ``T_cam_feat``: ``p_cam = R(q) p + t``, metres) is
drawn as a flag standing at ``t``: the **pole** runs from ``t`` along the pose's z axis
``R(q) e_z`` for ``length`` metres, the **pennant** is a triangle at the top of the pole
pointing along the pose's x axis ``R(q) e_x``. Position, the direction of z and the direction of
x together show all six degrees of freedom.

Colours: poles are silver-blue for object-pose samples (:data:`OBJECT_POLE`) and green for
feature-pose samples (:data:`FEATURE_POLE`); pennants take one colour per input
(:data:`PENNANT_COLORS`), which is what the legend shows.

Axes: points are drawn in the camera frame, displayed with the camera's −y axis up (x right,
z = depth into the picture, −y up), with equal scale on all axes; the view box is centred on the
samples (2nd–98th percentile of the positions of non-uniform samples, so a uniform component
does not blow up the view) and samples outside it are not drawn (the legend counts them).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from mpl_toolkits.mplot3d import proj3d
from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

from ..errors import InputError
from ..geometry import quat_to_matrix
from ..objects.mesh import TexturedMesh
from .figure import new_figure, rc_context, save_figure
from .posesets import PoseSet

OBJECT_POLE = "#8fa9c9"
"""Pole colour of object-pose samples (silver-blue)."""
FEATURE_POLE = "#2ca02c"
"""Pole colour of feature-pose samples (green)."""
PENNANT_COLORS = (
    "#d62728",
    "#ff7f0e",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#bcbd22",
    "#17becf",
    "#7f7f7f",
)
"""Pennant colour of the i-th input (cycled)."""
MESH_FACE = "#b0b0b0"
MESH_EDGE = "#505050"

# display axes (X, Y, Z) = (x_cam, z_cam, -y_cam)
_DISPLAY = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
_MAX_MESH_FACES = 3000


def pole_color(kind: str) -> str:
    """Pole colour for ``"object"`` or ``"feature"`` samples."""
    return FEATURE_POLE if kind == "feature" else OBJECT_POLE


def pennant_color(i: int) -> str:
    """Pennant colour of input ``i`` (cycles through :data:`PENNANT_COLORS`)."""
    return PENNANT_COLORS[i % len(PENNANT_COLORS)]


def flag_geometry(
    q_cam: np.ndarray, t_cam: np.ndarray, length: float
) -> tuple[np.ndarray, np.ndarray]:
    """Poles and pennants of flags at poses ``(q_cam (n,4), t_cam (n,3))``.

    Returns
    -------
    poles : (n, 2, 3)
        Foot ``t`` and top ``t + length R e_z`` of each pole, camera frame (metres).
    pennants : (n, 3, 3)
        Triangle: the pole top, a point ``0.35 length`` down the pole, and the tip
        ``0.5 length`` along ``R e_x`` from the middle of those two.
    """
    q = np.asarray(q_cam, float).reshape(-1, 4)
    t = np.asarray(t_cam, float).reshape(-1, 3)
    R = quat_to_matrix(q) if len(q) else np.zeros((0, 3, 3))
    ex, ez = R[:, :, 0], R[:, :, 2]
    top = t + length * ez
    low = top - 0.35 * length * ez
    tip = 0.5 * (top + low) + 0.5 * length * ex
    return np.stack([t, top], axis=1), np.stack([top, low, tip], axis=1)


def sample_alpha(n: int) -> float:
    """Opacity of ``n`` flags: 0.9 up to 50 flags, then falling as ``1/sqrt(n)`` (min 0.2)."""
    return float(max(0.2, 0.9 * np.sqrt(50.0 / max(n, 50))))


def _display(p_cam: np.ndarray) -> np.ndarray:
    return np.asarray(p_cam, float) @ _DISPLAY.T


def _robust_extent(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lo = np.percentile(t, 2, axis=0)
    hi = np.percentile(t, 98, axis=0)
    return lo, hi


def view_box(
    sets: Sequence[PoseSet],
    length: float | None = None,
    mesh: TexturedMesh | None = None,
) -> tuple[np.ndarray, float, float]:
    """Automatic view: ``(centre (3,) camera frame, half-width (m), flag length (m))``.

    The box is a cube (equal axis scaling) around the 2nd–98th percentile range of the sample
    positions (non-uniform samples where there are any), grown by one flag length on every
    side and by the mesh at the mode pose, plus a 10% margin. Default flag length: 0.75 mesh
    diameters with a mesh, else 30% of the positions' extent, at least 1.5 cm.
    """
    pts = []
    for s in sets:
        t = s.t_cam[s.component >= 0] if np.any(s.component >= 0) else s.t_cam
        if len(t):
            pts.append(_robust_extent(t))
        elif s.mode_t is not None:
            pts.append((s.mode_t, s.mode_t))
    if not pts:
        raise InputError("nothing to draw: no samples and no mode pose", field="samples")
    lo = np.min([p[0] for p in pts], axis=0)
    hi = np.max([p[1] for p in pts], axis=0)
    if length is None:
        if mesh is not None:
            length = 0.75 * mesh.diameter()
        else:
            length = max(0.3 * float(np.max(hi - lo)), 0.015)
    lo, hi = lo - length, hi + length
    if mesh is not None:
        for s in sets:
            if s.mode_q is not None:
                v = mesh.vertices @ quat_to_matrix(s.mode_q).T + s.mode_t
                lo, hi = np.minimum(lo, v.min(0)), np.maximum(hi, v.max(0))
    centre = 0.5 * (lo + hi)
    half = 0.55 * float(np.max(hi - lo))
    return centre, half, float(length)


def draw_flags_3d(
    ax,
    q_cam: np.ndarray,
    t_cam: np.ndarray,
    *,
    length: float,
    pole: str = OBJECT_POLE,
    pennant: str = PENNANT_COLORS[0],
    alpha: float | None = None,
    linewidth: float = 1.2,
) -> None:
    """Draw flags for poses ``(q_cam (n,4), t_cam (n,3))`` on a 3-D axes (camera frame)."""
    poles, pennants = flag_geometry(q_cam, t_cam, length)
    if len(poles) == 0:
        return
    a = sample_alpha(len(poles)) if alpha is None else alpha
    lc = Line3DCollection(_display(poles), colors=pole, linewidths=linewidth, alpha=a)
    pc = Poly3DCollection(_display(pennants), facecolors=pennant, edgecolors="none", alpha=a)
    ax.add_collection3d(lc)
    ax.add_collection3d(pc)


def draw_mesh_3d(ax, mesh: TexturedMesh, q_cam: np.ndarray, t_cam: np.ndarray) -> None:
    """Draw ``mesh`` at pose ``(q_cam, t_cam)``, faint faces and edges (at most 3000 faces)."""
    faces = mesh.faces
    if len(faces) > _MAX_MESH_FACES:
        faces = faces[:: int(np.ceil(len(faces) / _MAX_MESH_FACES))]
    v = mesh.vertices @ quat_to_matrix(q_cam).T + np.asarray(t_cam, float)
    pc = Poly3DCollection(
        _display(v[faces]), facecolors=MESH_FACE, edgecolors=MESH_EDGE, linewidths=0.3, alpha=0.12
    )
    ax.add_collection3d(pc)


def add_flags_axes(
    fig: Figure,
    sets: Sequence[PoseSet],
    *,
    position=111,
    mesh: TexturedMesh | None = None,
    flag_length: float | None = None,
    elev: float = 25.0,
    azim: float = -75.0,
    title: str | None = None,
    legend: bool = True,
):
    """Add a 3-D axes with the flags of every set (and ``mesh`` at each set's mode pose).

    Parameters
    ----------
    fig
        Figure to draw in.
    sets
        Pose sets; set ``i`` gets pennant colour ``pennant_color(i)`` and its kind's pole colour.
    position
        Subplot position (``111``, ``(1, 3, 2)`` or a ``SubplotSpec``).
    mesh
        Object mesh (metres) drawn at the mode pose of each set that has one.
    flag_length
        Pole length in metres (default: see :func:`view_box`).
    elev, azim
        Viewing angles in degrees (matplotlib's; display up is the camera's −y).
    title
        Axes title.
    legend
        Draw a legend (pennant colour per label; pole colours when both kinds appear).

    Returns
    -------
    Axes3D
        The axes; its ``mpgpose_view`` attribute holds ``(centre, half, length)``.
    """
    with rc_context():
        args = position if isinstance(position, tuple) else (position,)
        ax = fig.add_subplot(*args, projection="3d")
        centre, half, length = view_box(sets, flag_length, mesh)
        lo, hi = centre - half, centre + half
        handles = _draw_sets(ax, sets, lo, hi, length, mesh)
        _set_view(ax, lo, hi, elev, azim)
        if title:
            ax.set_title(title)
        if legend and handles:
            ax.legend(handles=handles, loc="upper left", frameon=True)
        ax.mpgpose_view = (centre, half, length)
    return ax


def _draw_sets(ax, sets: Sequence[PoseSet], lo: np.ndarray, hi: np.ndarray, length: float,
               mesh: TexturedMesh | None) -> list:  # fmt: skip
    """Draw each set's flags inside the view box ``[lo, hi]`` (camera frame, m) and ``mesh`` at
    its mode pose; returns the legend handles (pennant colour per set, pole colour per kind
    when both kinds appear)."""
    handles = []
    for i, s in enumerate(sets):
        inside = np.all((s.t_cam >= lo) & (s.t_cam <= hi), axis=1)
        draw_flags_3d(
            ax,
            s.q_cam[inside],
            s.t_cam[inside],
            length=length,
            pole=pole_color(s.kind),
            pennant=pennant_color(i),
            alpha=sample_alpha(len(s)),
        )
        if mesh is not None and s.mode_q is not None:
            draw_mesh_3d(ax, mesh, s.mode_q, s.mode_t)
        text = s.label or f"input {i + 1}"
        n_out = int(np.sum(~inside))
        if n_out:
            text += f" ({n_out} of {len(s)} outside view)"
        handles.append(Patch(facecolor=pennant_color(i), label=text))
    kinds = sorted({s.kind for s in sets})
    if len(kinds) > 1:
        handles += [
            Line2D([], [], color=pole_color(k), lw=1.5, label=f"{k}-pose samples") for k in kinds
        ]
    return handles


def _set_view(ax, lo: np.ndarray, hi: np.ndarray, elev: float, azim: float) -> None:
    """Axis limits of the camera-frame box ``[lo, hi]`` in display axes (x, depth, up), equal
    aspect, labels and the viewing angles (degrees)."""
    dlo, dhi = np.sort(np.stack([_display(lo), _display(hi)]), axis=0)
    ax.set_xlim(dlo[0], dhi[0])
    ax.set_ylim(dlo[1], dhi[1])
    ax.set_zlim(dlo[2], dhi[2])
    ax.set_box_aspect((1.0, 1.0, 1.0))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z, depth (m)")
    ax.set_zlabel("−y, up (m)")
    ax.view_init(elev=elev, azim=azim)


def data_to_pixels(ax, p_cam: np.ndarray) -> np.ndarray:
    """Image pixels ``(n, 2)`` (column, row from the top) of camera-frame points on a 3-D axes.

    Valid after the figure has been drawn (the projection depends on the axes' final size).
    """
    d = _display(np.asarray(p_cam, float).reshape(-1, 3))
    x, y, _ = proj3d.proj_transform(d[:, 0], d[:, 1], d[:, 2], ax.get_proj())
    disp = ax.transData.transform(np.column_stack([x, y]))
    height = ax.figure.bbox.height
    return np.column_stack([disp[:, 0], height - disp[:, 1]])


def flags_figure(
    sets: Sequence[PoseSet],
    *,
    width_px: int = 800,
    height_px: int = 600,
    mesh: TexturedMesh | None = None,
    flag_length: float | None = None,
    elev: float = 25.0,
    azim: float = -75.0,
    title: str | None = None,
) -> Figure:
    """A figure of ``width_px × height_px`` pixels with one 3-D flags axes (see
    :func:`add_flags_axes`)."""
    if not sets:
        raise InputError("no inputs to draw", field="inputs")
    fig = new_figure(width_px, height_px)
    with rc_context():
        ax = add_flags_axes(
            fig,
            sets,
            mesh=mesh,
            flag_length=flag_length,
            elev=elev,
            azim=azim,
            title=title,
        )
        fig.subplots_adjust(left=0.0, right=1.0, bottom=0.02, top=0.95 if title else 1.0)
        fig.mpgpose_axes = ax
    return fig


def plot_flags(sets: Sequence[PoseSet], out_path: str | Path, **kwargs) -> Path:
    """Write :func:`flags_figure` ``(sets, **kwargs)`` to ``out_path`` (PNG or SVG)."""
    return save_figure(flags_figure(sets, **kwargs), out_path)
