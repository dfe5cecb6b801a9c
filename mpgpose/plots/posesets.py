"""Sets of sampled poses to draw, and their mode pose.

A :class:`PoseSet` holds samples ``(q, t)`` of one distribution of ``T_cam_obj`` (or of a
feature pose ``T_cam_feat``; camera frame, metres, quaternions wxyz), where they came from, a
label and a kind (``"object"``: silver-blue poles, ``"feature"``: green poles), and the *mode
pose* at which the model and the strong outline are drawn:

- for a mixture, the pose of its chosen mode (:func:`mpgpose.mpg.modes.main_mode`: the mean
  pose of its heaviest projected Gaussian, DESIGN §1, the same pose as ``results.csv``); with no
  components (uniform only) there is no mode;
- for a sample file, the sample with the largest kernel density among the samples
  (Gaussian kernel, 1 cm in translation and 5° in rotation), a medoid-like choice that stays on
  one mode of a multi-modal cloud.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..geometry import quat_distance
from ..io.mixture_files import load_mixture, load_samples
from ..mpg.mixture import MPG
from ..mpg.modes import main_mode

KINDS = ("object", "feature")
_MODE_KERNEL_T = 0.01  # metres
_MODE_KERNEL_R = np.deg2rad(5.0)
_MODE_MAX = 600  # samples used for the sample-set mode


@dataclass
class PoseSet:
    """Sampled poses of one distribution, ready to draw.

    Attributes
    ----------
    q_cam : (n, 4)
        Unit quaternions (wxyz) of the sampled rotations.
    t_cam : (n, 3)
        Sampled positions in the camera frame (metres).
    component : (n,)
        Component index per sample, ``-1`` for the uniform part.
    label : str
        Legend text.
    kind : str
        ``"object"`` or ``"feature"`` (pole colour).
    mode_q, mode_t : (4,), (3,) or None
        Mode pose (see the module text); None when there is none.
    """

    q_cam: np.ndarray
    t_cam: np.ndarray
    component: np.ndarray
    label: str = ""
    kind: str = "object"
    mode_q: np.ndarray | None = None
    mode_t: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.q_cam = np.asarray(self.q_cam, float).reshape(-1, 4)
        self.t_cam = np.asarray(self.t_cam, float).reshape(-1, 3)
        n = len(self.q_cam)
        if len(self.t_cam) != n:
            raise InputError(f"{n} rotations but {len(self.t_cam)} positions", field="t_cam")
        self.component = (
            np.zeros(n, np.int64)
            if self.component is None
            else np.asarray(self.component, np.int64).reshape(n)
        )
        if self.kind not in KINDS:
            raise InputError(f"must be one of {', '.join(KINDS)}, got {self.kind!r}", field="kind")

    def __len__(self) -> int:
        return len(self.q_cam)


def mixture_mode(m: MPG) -> tuple[np.ndarray, np.ndarray] | None:
    """Pose ``(q (4,), t (3,))`` of the chosen mode (:func:`mpgpose.mpg.modes.main_mode`, as
    ``results.csv``); None for a uniform-only mixture."""
    mode = main_mode(m)
    return None if mode is None else (mode.q, mode.t)


def samples_mode(q: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The sample of highest kernel density among (at most the first 600) samples; None if empty.

    Kernel ``exp(-½(|Δt|/1 cm)² - ½(angle/5°)²)``, summed over the other samples; deterministic
    (ties go to the earliest sample).
    """
    q = np.asarray(q, float).reshape(-1, 4)[:_MODE_MAX]
    t = np.asarray(t, float).reshape(-1, 3)[:_MODE_MAX]
    if len(q) == 0:
        return None
    dt2 = np.sum((t[:, None] - t[None]) ** 2, axis=-1) / _MODE_KERNEL_T**2
    ang = quat_distance(q[:, None], q[None])
    score = np.exp(-0.5 * dt2 - 0.5 * (ang / _MODE_KERNEL_R) ** 2).sum(1)
    i = int(np.argmax(score))
    return q[i].copy(), t[i].copy()


def from_mixture(
    m: MPG, n: int, rng: np.random.Generator, *, label: str = "", kind: str = "object"
) -> PoseSet:
    """``n`` exact samples of mixture ``m`` (shuffled, uniform part included) and its mode."""
    if n < 0:
        raise InputError(f"must be >= 0, got {n}", field="n_samples")
    q, t, comp = m.sample(int(n), rng)
    mode = mixture_mode(m) or (None, None)
    return PoseSet(q, t, comp, label, kind, mode[0], mode[1])


def from_samples(q, t, component=None, *, label: str = "", kind: str = "object") -> PoseSet:
    """A pose set from given samples; the mode is :func:`samples_mode`."""
    mode = samples_mode(q, t) or (None, None)
    return PoseSet(q, t, component, label, kind, mode[0], mode[1])


def load_pose_set(
    path: str | Path,
    n: int,
    rng: np.random.Generator,
    *,
    label: str | None = None,
    kind: str = "object",
) -> PoseSet:
    """Read a mixture (``.json``, mixture ``.csv``) or a sample CSV into a :class:`PoseSet`.

    A ``.csv`` whose header is the sample header (``qw,qx,qy,qz,tx,ty,tz,component``) is read
    as samples (``n`` and ``rng`` are then unused: all its samples are drawn); any other
    ``.csv`` or ``.json`` as a mixture, sampled ``n`` times with ``rng``.

    Raises
    ------
    InputError
        Unreadable or invalid files, naming the file and field.
    """
    path = Path(path)
    label = path.stem if label is None else label
    if path.suffix.lower() == ".csv" and path.is_file():
        with open(path, encoding="utf-8", errors="replace") as f:
            head = f.readline().strip().replace(" ", "")
        if head == "qw,qx,qy,qz,tx,ty,tz,component":
            q, t, comp = load_samples(path)
            return from_samples(q, t, comp, label=label, kind=kind)
    return from_mixture(load_mixture(path), n, rng, label=label, kind=kind)
