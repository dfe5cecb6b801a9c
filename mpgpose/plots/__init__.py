"""Pictures of pose posteriors: 3-D flags, overlays on the frame, evaluation plots.

Everything renders off-screen (matplotlib Agg, no display) into figures of an exact pixel size
and is written byte-for-byte deterministically for a given seed (:mod:`.figure`).

- :mod:`.posesets`: sampled poses to draw (:class:`PoseSet`), from mixtures or sample files.
- :mod:`.flags`: each sampled pose as a flag in 3-D (:func:`plot_flags`).
- :mod:`.overlay`: outline and flags projected onto the colour frame (:func:`plot_overlay`).
- :mod:`.frame`: per-frame posteriors for ``mpgpose estimate --plots``
  (:func:`plot_frame_posteriors`).
- :mod:`.evaluation`: error histograms and calibration for ``mpgpose evaluate --plots``
  (:func:`plot_evaluation`).
"""

from .figure import figure_to_rgb, new_figure, save_figure
from .flags import flags_figure, plot_flags
from .overlay import overlay_figure, plot_overlay
from .posesets import PoseSet, from_mixture, from_samples, load_pose_set

__all__ = [
    "PoseSet",
    "figure_to_rgb",
    "flags_figure",
    "from_mixture",
    "from_samples",
    "load_pose_set",
    "new_figure",
    "overlay_figure",
    "plot_flags",
    "plot_overlay",
    "save_figure",
]
