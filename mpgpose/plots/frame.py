"""Per-frame posterior figure for ``mpgpose estimate --plots`` (the seed's figures 4 to 6).

One PNG (or SVG) per object and frame, panels left to right:

1. the per-feature posteriors before fusion, each feature's mixture sampled and drawn as flags
   with **green** poles (one pennant colour per feature);
2. the fused object posterior, flags with **silver-blue** poles, the model at the mode pose;
3. with a frame image and a camera: the object posterior's flags and the model outline (strong at
   the mode, faint at a few sampled poses) over the image.

All poses are in the camera frame (metres). Panels 1 and 2 share neither scale nor view box:
feature posteriors are usually much wider than the fused one.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.bop import CameraInfo
from ..mpg.mixture import MPG
from ..objects.mesh import TexturedMesh, read_image
from .figure import new_figure, rc_context, save_figure
from .flags import add_flags_axes
from .overlay import draw_overlay
from .posesets import PoseSet, from_mixture

_PANEL_PX = 520
_MAX_FEATURES_LEGEND = 8


def _mesh_of(model) -> TexturedMesh | None:
    if model is None or isinstance(model, TexturedMesh):
        return model
    mesh = getattr(model, "mesh", None)
    if not isinstance(mesh, TexturedMesh):
        raise InputError("expected an ObjectModel or a TexturedMesh", field="model")
    return mesh


def _K_of(camera) -> np.ndarray | None:
    if camera is None:
        return None
    K = camera.K if isinstance(camera, CameraInfo) else np.asarray(camera, float)
    K = np.asarray(K, float)
    if K.shape != (3, 3):
        raise InputError(f"camera intrinsics must be 3x3, got {K.shape}", field="camera")
    return K


def plot_frame_posteriors(
    object_mixture: MPG,
    feature_mixtures: Sequence[MPG],
    out_path: str | Path,
    *,
    rng: np.random.Generator,
    n_samples: int = 200,
    camera=None,
    image=None,
    model=None,
    feature_labels: Sequence[str] | None = None,
    title: str | None = None,
) -> Path:
    """Write the posterior figure of one object in one frame.

    Parameters
    ----------
    object_mixture
        Fused posterior of ``T_cam_obj``.
    feature_mixtures
        Posteriors of the individual features before fusion (feature poses ``T_cam_feat`` or
        their object poses after composing with the taught transform; camera frame). May be
        empty: the panel then says so.
    out_path
        ``.png`` or ``.svg`` (written atomically).
    rng
        Generator for all samples (same seed, same bytes on the same machine and lock).
    n_samples
        Samples of the object posterior; each feature gets ``max(20, n_samples // n_features)``.
    camera
        :class:`~mpgpose.io.bop.CameraInfo` or (3, 3) ``K``; with ``image`` adds the overlay panel.
    image
        (H, W, 3) RGB array or an image path.
    model
        :class:`~mpgpose.objects.model.ObjectModel` or :class:`TexturedMesh` (metres): drawn at
        the mode pose in panel 2, outlined in panel 3.
    feature_labels
        Legend names of the features (default ``feature 1`` …; legend shows at most 8).
    title
        Figure title (e.g. ``scene 0, image 4, object 1``).

    Returns
    -------
    Path
        ``out_path``.
    """
    if not isinstance(object_mixture, MPG):
        raise InputError("expected an MPG", field="object_mixture")
    feats = list(feature_mixtures)
    if feature_labels is not None and len(feature_labels) != len(feats):
        raise InputError(
            f"{len(feature_labels)} labels for {len(feats)} features", field="feature_labels"
        )
    mesh = _mesh_of(model)
    K = _K_of(camera)
    if isinstance(image, (str, Path)):
        image = read_image(image)
    with_overlay = K is not None and image is not None
    feat_sets, obj_set = _pose_sets(object_mixture, feats, feature_labels, int(n_samples), rng)
    n_panels = 3 if with_overlay else 2
    fig = new_figure(_PANEL_PX * n_panels, _PANEL_PX)
    _draw_panels(fig, feat_sets, obj_set, n_panels, mesh, image if with_overlay else None, K, title)
    return save_figure(fig, out_path)


def _pose_sets(object_mixture: MPG, feats: list, feature_labels, n_obj: int,
               rng: np.random.Generator) -> tuple[list, PoseSet]:  # fmt: skip
    """Samples of each feature posterior (``max(20, n_obj / n_features)`` each, labelled) and
    ``n_obj`` of the fused object posterior, as pose sets."""
    n_feat = max(20, n_obj // max(len(feats), 1))
    feat_sets = [
        from_mixture(
            f,
            n_feat,
            rng,
            label=feature_labels[i] if feature_labels is not None else f"feature {i + 1}",
            kind="feature",
        )
        for i, f in enumerate(feats)
    ]
    obj_set = from_mixture(object_mixture, n_obj, rng, label="object posterior", kind="object")
    return feat_sets, obj_set


def _draw_panels(fig, feat_sets: list, obj_set: PoseSet, n_panels: int, mesh, image, K,
                 title: str | None) -> None:  # fmt: skip
    """The figure's panels: feature posteriors, the fused posterior with ``mesh`` at its mode,
    and (when ``image`` is given, with intrinsics ``K``) the fused samples on the frame; the
    figure ``title`` above them."""
    with rc_context():
        if feat_sets:
            add_flags_axes(
                fig,
                feat_sets,
                position=(1, n_panels, 1),
                title=f"{len(feat_sets)} feature posteriors before fusion",
                legend=len(feat_sets) <= _MAX_FEATURES_LEGEND,
            )
        else:
            ax = fig.add_subplot(1, n_panels, 1)
            ax.set_axis_off()
            ax.text(0.5, 0.5, "no feature posteriors", ha="center", va="center")
        add_flags_axes(
            fig,
            [obj_set],
            position=(1, n_panels, 2),
            mesh=mesh,
            title="object posterior (fused)",
        )
        if image is not None:
            ax = fig.add_subplot(1, n_panels, 3)
            draw_overlay(ax, image, K, [obj_set], mesh=mesh)
            ax.set_title("on the frame")
        if title:
            fig.suptitle(title)
        fig.subplots_adjust(left=0.01, right=0.99, bottom=0.03, top=0.9, wspace=0.08)
