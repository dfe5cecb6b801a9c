"""Texture check: the rendered print decides the turns depth cannot (config ``texture``).

Depth sees the shape only. A can is round: depth gets its axis and position, not its turn
about the axis, nor (nearly) which end is which; a printed box turned 180° has the same shape.
SIFT decides where it finds enough matches, but an object of 60 px gives it one or two, often
wrong. The texture check compares the model's texture, rendered at candidate poses, with the
frame's image, and uses the agreement as a likelihood term. Run after the twins step
(:func:`~mpgpose.pipeline.twins.add_twins`), on models with a texture or vertex colours.

**Candidates.** For each heavy component ``k`` of the posterior (a *base*, pose ``T_k``),
the family ``T_k ∘ S_j ∘ A(δ_i)``: ``S_j`` the shape's discrete twins
(:func:`~mpgpose.pipeline.twins.model_twins` without its ring members, identity first) and
``A(δ)`` the turn by ``δ`` about the model's *ring axis* (the axis its shape is round about,
one period of its ``models_info`` symmetries about it, else a full turn; :func:`ring_axis`),
``δ_i = i · scan_step_deg``. A model without a ring gets ``δ = 0`` only.
Components whose poses lie on a base's candidates (within 10° and 0.1 diameters, up to
``models_info`` symmetries) belong to its family and are replaced by it.

**Score.** Each candidate is rendered into the object's region (pipeline/../objects/
texture_views.py) and compared with the image by the ZNCC of the intensity gradients over the
pixels it puts the object on, seen (not behind the measured depth by more than
``depth_check.tol_m``) and inside the region (:mod:`mpgpose.perception.texture_score`). The
base's pose is only as good as depth made it (a few mm, a few pixels at a metre): every family
shares one image shift, the best over ``± max_shift_px`` (step 2 px), and each candidate its
best within 1 px of it (the profile likelihood over that nuisance). Gradient ZNCC is robust to
the lighting (gain, offset, smooth shading); both sides are blurred by ``blur_px`` first.

**As evidence** (MPG terms). The texture log likelihood of candidate ``c`` is
``ℓ_c = −½ (n_c / pixels_per_sample) log(1 − ρ₊²)`` (:func:`texture_log_lr`), and its
prior the tempered depth likelihood ``d_c = depth_log_factor(v_c, twins.n_eff, c_c,
depth_check.support)`` (as the twins step's; flat along the ring for a round shape, where
depth says nothing). The family's mass ``M_b`` (the weights of the components it replaces) is
redistributed as ``ω_c ∝ exp(d_c + ℓ_c)``; the family's mass becomes ``M_b E_b[L] / max_b'
E_b'[L]`` with ``E_b[L] = Σ_c softmax(d)_c exp(ℓ_c)`` (only the families' *differences*
count, as in the appearance check: the uniform component has no pose to render at). Along
the ring, the grid's weights are split into basins (each node climbs to its local maximum);
each basin becomes one component: the base with its spread along the ring removed
(``Σ − v vᵀ / (vᵀ Σ⁻¹ v)``, ``v`` the turn's direction in the chart), composed with
``S_j ∘ A(δ̄)`` at the basin's weighted mean turn ``δ̄`` with the basin's variance
(``Σ ω (δ − δ̄)² / W + step²/12``) about the axis. Approximations: the texture term is
evaluated at the base's other coordinates (it does not move the axis or the position); the
turn's continuum is a grid of ``scan_step_deg``; the basins are moment-matched.

**Gate.** The check is skipped (the posterior returned as it is, the cost a few ms) when it
is off, the mesh has no texture image (vertex colours count only with ``vertex_colors``: on
LM-O's scanned colours it turned the can end over end), or at least ``gate_sift_support``
SIFT features support the dominant mode (they are texture evidence already: a sharp,
well-matched posterior such as the salt box's pays nothing).

``meta["texture"]`` records the families (candidates, best correlation, shift, masses before
and after) and the seconds.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.special import logsumexp

from ..geometry.chart import from_chart
from ..geometry.quaternion import matrix_to_quat, quat_distance, quat_to_matrix
from ..mpg.composition import compose_pair_arrays
from ..mpg.mixture import LOG_PI2, MPG
from ..mpg.reduction import reduce
from ..objects.texture_views import render_candidates
from ..perception.texture_score import gradients, grey, masked_zncc, texture_log_lr
from ..sensors.depth_check import component_poses, depth_log_factor
from .feature_set import KIND_SIFT
from .twins import model_twins, twin_operands

__all__ = ["ring_axis", "discrete_twins", "texture_check", "family_scores"]

_COVER_DEG, _COVER_FRAC = 10.0, 0.1  # a component on a family's candidates belongs to it
_EPS = 1e-12  # covariance floor (as pipeline/twins.py)


def _axis_of(T: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Unit axis ``(3,)``, a point on it ``(3,)`` and the angle (rad) of a rigid ``T (4,4)``."""
    R, t = T[:3, :3], T[:3, 3]
    w, V = np.linalg.eig(R)
    a = np.real(V[:, np.argmin(np.abs(w - 1))])
    a /= np.linalg.norm(a)
    c = np.linalg.lstsq(np.eye(3) - R, t, rcond=None)[0]
    ang = float(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
    return a, c - a * (a @ c), ang


def ring_axis(model, tw, tol_frac: float) -> dict | None:
    """The model's ring axis: ``axis (3,)``, ``centre (3,)`` (m, object frame), ``period``
    (rad), or None.

    A ring needs a shape round about the axis: the near-twin ring of
    :func:`~mpgpose.objects.shape_symmetry.model_near_twins` (turns at two or more ring steps
    that map the surface onto itself). Its period is ``2π / (n + 1)`` when ``models_info``'s
    ``n`` discrete symmetries all turn about that axis (the print repeats), else ``2π``.
    None without a ring (a ``models_info`` symmetry alone, such as an egg box's half-turn, says
    nothing about the turns between), or when the axis is one of ``models_info``'s continuous
    symmetries (the texture does not change along it).
    """
    from ..objects.shape_symmetry import model_near_twins

    info = model.info
    near = model_near_twins(model, tol_frac, tw.near_tol_frac, tw.ring_step_deg)
    if not near["ring"].any():
        return None
    j = int(np.argmax(near["ring"]))
    ring = {"axis": near["axis"][j], "centre": near["centre"][j], "period": 2 * np.pi}
    syms = [_axis_of(np.asarray(S, float)) for S in (info.symmetries_discrete or [])]
    if syms and all(abs(a @ ring["axis"]) > np.cos(np.deg2rad(5)) for a, _, _ in syms):
        ring["period"] = 2 * np.pi / (len(syms) + 1)
    for c in info.symmetries_continuous or []:
        a = np.asarray(c["axis"], float)
        if abs(a @ ring["axis"]) > np.linalg.norm(a) * np.cos(np.deg2rad(5)):
            return None
    return ring


def _turn(axis: np.ndarray, centre: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """``(n,4,4)`` turns by ``angles (n,)`` (rad) about the line through ``centre`` along
    ``axis`` (Rodrigues)."""
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    s, c = np.sin(angles)[:, None, None], np.cos(angles)[:, None, None]
    R = np.eye(3) + s * K + (1 - c) * (K @ K)
    T = np.tile(np.eye(4), (len(angles), 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = centre - R @ centre
    return T


def discrete_twins(model, tw, tol_frac: float, ring: dict | None) -> np.ndarray:
    """``(J,4,4)`` the discrete twins (identity first) that the ring scan does not already
    reach: the twins step's table without its ring members, one per class of twins that
    differ only by a turn about the ring axis."""
    table = model_twins(model, tw, tol_frac)
    out: list[np.ndarray] = []
    for T, spread in zip(table["T"], table["spread"], strict=True):
        if spread > 0:
            continue
        dup = False
        for S in out:
            D = np.linalg.inv(S) @ T
            a, _, ang = _axis_of(D)
            same_axis = ring is not None and abs(a @ ring["axis"]) > np.cos(np.deg2rad(5))
            dup = dup or ang < np.deg2rad(10) or same_axis
        if not dup:
            out.append(T)
    return np.array(out)


def _crop(img: np.ndarray, x0: int, y0: int, w: int, h: int, fill) -> np.ndarray:
    """``img[y0:y0+h, x0:x0+w]`` with ``fill`` outside the image."""
    H, W = img.shape[:2]
    out = np.full((h, w) + img.shape[2:], fill, dtype=img.dtype)
    xa, ya, xb, yb = max(0, x0), max(0, y0), min(W, x0 + w), min(H, y0 + h)
    if xb > xa and yb > ya:
        out[ya - y0 : yb - y0, xa - x0 : xb - x0] = img[ya:yb, xa:xb]
    return out


def _pool(a: np.ndarray, f: int) -> np.ndarray:
    """Block means of ``a (h f, w f, ...)`` over ``f × f`` pixels (NaN-aware)."""
    if f == 1:
        return a
    h, w = a.shape[0] // f, a.shape[1] // f
    b = a.reshape((h, f, w, f) + a.shape[2:]).astype(np.float64)
    if not np.isnan(b).any():
        return b.mean(axis=(1, 3))
    n = (~np.isnan(b)).sum(axis=(1, 3))
    with np.errstate(invalid="ignore", divide="ignore"):  # all-NaN blocks stay NaN
        return np.where(n > 0, np.nansum(b, axis=(1, 3)) / n, np.nan)


def _blur(img: np.ndarray, valid: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of ``img (..., h, w)`` inside ``valid`` (normalized convolution)."""
    if sigma <= 0:
        return img
    import cv2

    v = valid.astype(np.float32)
    x = (np.nan_to_num(img) * v).astype(np.float32)
    lead = img.shape[:-2]
    x, v = x.reshape((-1,) + img.shape[-2:]), v.reshape((-1,) + img.shape[-2:])
    num = np.stack([cv2.GaussianBlur(xi, (0, 0), sigma) for xi in x])
    den = np.stack([cv2.GaussianBlur(vi, (0, 0), sigma) for vi in v])
    return np.where(den > 1e-3, num / np.maximum(den, 1e-3), 0.0).reshape(lead + img.shape[-2:])


class _ImageSide:
    """The frame's image, depth and region around one box, at the comparison's resolution
    (``f`` image pixels per side of a compared pixel), padded by the shift range."""

    def __init__(self, frame, region, box, f: int, pad: int, blur: float):
        x0, y0, w, h = box
        X0, Y0, Wp, Hp = x0 - pad * f, y0 - pad * f, w + 2 * pad * f, h + 2 * pad * f
        H, W = frame.depth.shape
        reg = np.ones((H, W), bool) if region is None else region
        inside = _pool(_crop(np.ones((H, W), np.float32), X0, Y0, Wp, Hp, 0.0), f) > 0.5
        self.region = (_pool(_crop(reg.astype(np.float32), X0, Y0, Wp, Hp, 0.0), f) > 0.5) & inside
        self.depth = _pool(_crop(frame.depth.astype(np.float64), X0, Y0, Wp, Hp, np.nan), f)
        g = _pool(grey(_crop(frame.rgb, X0, Y0, Wp, Hp, 0)), f)
        self.grad, self.grad_ok = gradients(_blur(g, inside, blur), inside)
        self.pad = pad


def _family_rho(side: _ImageSide, rgb, z, covered, tol: float, blur: float, max_shift: int):
    """Correlation ``(C,)``, compared pixels ``(C,)`` and image shift ``(2,)`` of one family's
    renders ``(C,h,w,...)``.

    The shift: one for the family, the best of the full renders' correlations over
    ``± max_shift`` (step 2, then ±1): the silhouette's inner edges and the ends anchor it. The
    correlation of each candidate: of its render *minus the family's mean render* (per pixel,
    over the candidates that cover it) with the image, at the best of ±1 px around that shift.
    What all turns share (the rim of a can's end, its shading) says nothing about the turn and,
    left in, dominates the correlation of a small view; the residual is the print that moves.
    """
    C, h, w = covered.shape
    a = _blur(grey(rgb), covered, blur)
    ga, oka = gradients(a, covered)
    cnt = oka.sum(axis=0)
    mean = (ga * oka[..., None]).sum(axis=0) / np.maximum(cnt, 1)[..., None]
    ga, res = ga.reshape(C, -1), (ga - mean[None]).reshape(C, -1)
    P = side.pad

    def at(dx: int, dy: int, template: np.ndarray):
        sl = (slice(P + dy, P + dy + h), slice(P + dx, P + dx + w))
        d = side.depth[sl]
        seen = np.isfinite(d)[None] & (np.nan_to_num(d, nan=0.0)[None] > z - tol)
        vis = oka & seen & (side.grad_ok[sl] & side.region[sl])[None]
        m2 = np.repeat(vis.reshape(C, -1), 2, axis=1)  # (gx, gy) interleaved per pixel
        rho, n = masked_zncc(template, side.grad[sl].reshape(-1), m2)
        return rho, n / 2

    coarse = [(dx, dy) for dy in range(-max_shift, max_shift + 1, 2)
              for dx in range(-max_shift, max_shift + 1, 2)]  # fmt: skip
    best = max(coarse, key=lambda s: float(at(*s, ga)[0].max()))
    fine = [(best[0] + dx, best[1] + dy) for dy in (-1, 0, 1) for dx in (-1, 0, 1)
            if max(abs(best[0] + dx), abs(best[1] + dy)) <= max_shift]  # fmt: skip
    best = max(fine, key=lambda s: float(at(*s, ga)[0].max()))
    tmpl = res if C > 1 else ga
    out = [at(best[0] + dx, best[1] + dy, tmpl) for dy in (-1, 0, 1) for dx in (-1, 0, 1)
           if max(abs(best[0] + dx), abs(best[1] + dy)) <= max_shift]  # fmt: skip
    rhos = np.array([r for r, _ in out])
    pick = np.argmax(rhos, axis=0)
    rho = rhos[pick, np.arange(C)]
    n = np.array([out[p][1][c] for c, p in enumerate(pick)])
    return rho, n, np.array(best)


def _box(frame, region, R, t, model) -> tuple[int, int, int, int] | None:
    """Crop ``(x0, y0, w, h)``: the region's bounding box, or (no region) the projected
    bounding box of the model's bounding-box corners at the candidates."""
    H, W = frame.depth.shape
    if region is not None and region.any():
        ys, xs = np.nonzero(region)
        return (
            int(xs.min()),
            int(ys.min()),
            int(xs.max() - xs.min() + 1),
            int(ys.max() - ys.min() + 1),
        )
    from ..geometry.camera import project

    v = model.mesh.vertices
    corners = np.array(np.meshgrid(*zip(v.min(0), v.max(0), strict=True))).T.reshape(-1, 3)
    p = np.einsum("cij,nj->cni", R, corners) + t[:, None]
    if (p[..., 2] <= 0).any():
        return None
    uv = project(frame.K, p).reshape(-1, 2)
    x0, y0 = np.clip(np.floor(uv.min(0)), 0, [W - 1, H - 1]).astype(int)
    x1, y1 = np.clip(np.ceil(uv.max(0)) + 1, 1, [W, H]).astype(int)
    return (int(x0), int(y0), int(x1 - x0), int(y1 - y0)) if x1 > x0 and y1 > y0 else None


def family_scores(frame, model, R, t, cfg) -> dict:
    """Texture log likelihoods of one family's candidate poses ``R (C,3,3)``, ``t (C,3)``
    (camera frame): ``log_lr (C,)``, ``rho (C,)``, ``n (C,)`` (compared pixels, at the
    comparison's resolution times its pixel area), ``shift (2,)`` (image px), ``scale``."""
    tx = cfg.texture
    region = frame.regions.get(model.obj_id)
    box = _box(frame, region, R, t, model)
    C = len(R)
    if box is None:
        return {"log_lr": np.zeros(C), "rho": np.zeros(C), "n": np.zeros(C),
                "shift": np.zeros(2), "scale": 1}  # fmt: skip
    x0, y0, w, h = box
    f = max(1, int(np.ceil(np.sqrt(w * h / tx.max_pixels))))  # compared pixels at most ~max
    w, h = -(-w // f) * f, -(-h // f) * f
    K = np.array(frame.K, float)
    # intrinsics of the f-times coarser grid whose pixel (0, 0) covers image pixels
    # [x0, x0+f) x [y0, y0+f): u' = (u - x0 + 0.5) / f - 0.5
    Kc = K.copy()
    Kc[0, :] /= f
    Kc[1, 1:] /= f
    Kc[0, 2] = (K[0, 2] - x0 + 0.5) / f - 0.5
    Kc[1, 2] = (K[1, 2] - y0 + 0.5) / f - 0.5
    shift = int(round(tx.max_shift_px / f))
    side = _ImageSide(frame, region, (x0, y0, w, h), f, shift, tx.blur_px / f)
    rgb, z, covered = render_candidates(model.mesh, R, t, Kc, (0, 0, w // f, h // f), ss=1)
    rho, n, sh = _family_rho(side, rgb, z, covered, cfg.depth_check_tol_m, tx.blur_px / f, shift)
    n_px = n * f * f  # in image pixels: the tempering is per image pixel
    return {"log_lr": texture_log_lr(rho, n_px, tx.pixels_per_sample), "rho": rho, "n": n_px,
            "shift": sh * f, "scale": f}  # fmt: skip


def _sift_support(post: MPG, mixtures: list, kinds, enough: int) -> int:
    """SIFT features whose density at the dominant mode exceeds their wrong-match density,
    counted up to ``enough`` (the gate needs no more)."""
    sift = [m for m, k in zip(mixtures, kinds, strict=True) if k == KIND_SIFT and len(m)]
    if not sift or not len(post):
        return 0
    k = int(np.argmax(post.log_weight))
    q = from_chart(post.tangent[k], post.mean[k, :3])[None]
    t = post.mean[k, 3:][None]
    n = 0
    for m in sift:  # a few tens of features at one pose
        best = float(np.max(m.component_log_pdf(q, t)[0] + m.log_weight))
        n += best > m.uniform_log_weight - LOG_PI2 - np.log(m.box.volume)
        if n >= enough:
            break
    return n


def _shrink_along(cov: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``Σ − v vᵀ / (vᵀ Σ⁻¹ v)`` per component: the spread along ``v (K,6)`` removed (the
    covariance given the coordinate along ``v``), floored by ``_EPS``."""
    Si_v = np.linalg.solve(cov, v[..., None])[..., 0]
    s = np.einsum("ki,ki->k", v, Si_v)
    out = cov - np.einsum("ki,kj->kij", v, v) / s[:, None, None]
    out = 0.5 * (out + np.swapaxes(out, 1, 2))
    return out + 1e-10 * np.eye(6)


def _basins(lw: np.ndarray, circular: bool) -> np.ndarray:
    """Peak index ``(n,)`` each node of the curve ``lw (n,)`` climbs to (steepest ascent
    over its two neighbours; a circular curve wraps)."""
    n = len(lw)
    if n == 1:
        return np.zeros(1, int)
    idx = np.arange(n)
    left, right = (idx - 1) % n, (idx + 1) % n
    if not circular:
        left[0], right[-1] = 0, n - 1
    up = np.where(lw[right] > lw[left], right, left)
    nxt = np.where(np.maximum(lw[left], lw[right]) > lw, up, idx)
    for _ in range(n):  # pointer jumping to the fixed points (peaks)
        nxt2 = nxt[nxt]
        if np.array_equal(nxt2, nxt):
            break
        nxt = nxt2
    return nxt


def _covered(post: MPG, k: int, ops: np.ndarray, syms: np.ndarray, diameter: float) -> np.ndarray:
    """``(K,)`` bool: components of ``post`` within ``_COVER_DEG`` and ``_COVER_FRAC`` diameters
    of a candidate ``T_k ∘ op ∘ sym`` of base ``k`` (``ops (C,4,4)``, ``syms (M,4,4)``)."""
    R, t = component_poses(post.tangent, post.mean)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R[k], t[k]
    cand = (T @ ops)[:, None] @ syms[None]  # (C, M, 4, 4)
    cand = cand.reshape(-1, 4, 4)
    qc, qm = matrix_to_quat(cand[:, :3, :3]), matrix_to_quat(R)
    ang = quat_distance(qc[:, None], qm[None])  # (CM, K)
    dist = np.linalg.norm(cand[:, None, :3, 3] - t[None], axis=-1)
    return ((ang < np.deg2rad(_COVER_DEG)) & (dist < _COVER_FRAC * diameter)).any(axis=0)


def _families(post: MPG, ops, syms, diameter: float, tx) -> tuple[list[int], np.ndarray]:
    """Bases (heaviest first, each not on an earlier base's candidates; at most
    ``tx.max_modes``, weight at least ``tx.min_weight`` times the heaviest's) and the family
    ``(K,)`` each component belongs to (-1: none, left as it is)."""
    w = post.weights
    owner = np.full(len(post), -1)
    bases: list[int] = []
    for k in np.argsort(-post.log_weight, kind="stable"):
        if w[k] < tx.min_weight * w.max() or len(bases) >= tx.max_modes:
            break
        if owner[k] >= 0:
            continue
        cov = _covered(post, int(k), ops, syms, diameter) & (owner < 0)
        cov[k] = True
        owner[cov] = len(bases)
        bases.append(int(k))
    return bases, owner


def _twin_prior(R, w, members: np.ndarray, Rc: np.ndarray, syms: np.ndarray, J: int):
    """``(J,)`` log prior of the family's twins: the posterior mass of the members nearest to
    each twin's candidates (``Rc (J n, 3, 3)``, twin-major; up to the symmetries ``syms``).
    The twins step weighed the discrete twins with all the evidence (depth, SIFT) counted
    once; the texture adds to that split, it does not redo it."""
    qc = matrix_to_quat((Rc[:, None] @ syms[None, :, :3, :3]).reshape(-1, 3, 3))
    ang = quat_distance(qc[:, None], matrix_to_quat(R[members])[None])  # (J n M, m)
    nearest = np.argmin(ang, axis=0) // len(syms) // (len(Rc) // J)
    mass = np.bincount(nearest, weights=w[members], minlength=J)
    with np.errstate(divide="ignore"):
        return np.log(mass / mass.sum())


def _family_base(R, t, w, members: np.ndarray, k: int, ring: dict | None):
    """Pose ``(R (3,3), t (3,))`` the family's candidates are built on: the heaviest member
    ``k`` with its ring axis turned onto the members' weighted mean axis (signs aligned: the
    twins turned end over end point it the other way) and its axis centre moved to theirs.
    Each member came from depth with its own small tilt and offset; their mean is a better
    guess than the heaviest alone, and the texture is compared at this one pose."""
    if ring is None or len(members) < 2:
        return R[k], t[k]
    a, c = ring["axis"], ring["centre"]
    A = R[members] @ a  # (m, 3) the members' axes, camera frame
    A *= np.sign(A @ A[members == k][0])[:, None]
    wm = w[members] / w[members].sum()
    mean_axis = wm @ A
    mean_axis /= np.linalg.norm(mean_axis)
    ak = R[k] @ a
    v, cth = np.cross(ak, mean_axis), float(np.clip(ak @ mean_axis, -1, 1))
    sv = np.linalg.norm(v)
    Rb = R[k]
    if sv > 1e-12:
        Rb = _turn(v / sv, np.zeros(3), np.array([np.arctan2(sv, cth)]))[0, :3, :3] @ R[k]
    centre = wm @ (R[members] @ c + t[members])
    return Rb, centre - Rb @ c


def _basin_turns(lw: np.ndarray, angles: np.ndarray, step: float, circular: bool):
    """Basins of one twin's curve ``lw (n,)`` over ``angles (n,)``: ``(peak, log W, mean,
    var)`` per basin (module docstring)."""
    peak = _basins(lw, circular)
    out = []
    for p in np.unique(peak):
        sel = peak == p
        lmax = lw[sel].max()
        om = np.exp(lw[sel] - lmax)
        W = om.sum()
        d = angles[sel] - angles[p]
        if circular:
            period = step * len(angles)
            d = (d + 0.5 * period) % period - 0.5 * period
        mu = float((om * d).sum() / W)
        var = float((om * (d - mu) ** 2).sum() / W) + step**2 / 12.0
        out.append((int(p), float(np.log(W) + lmax), float(angles[p] + mu), var))
    return out


def _family_components(base: tuple, lw: np.ndarray, twins, angles, ring, step):
    """One family's components from its base ``(tangent (4,), mean (6,), cov (6,6))`` and its
    candidates' log weights ``lw (J, n)`` (normalized over the family): ``tangent, mean, cov,
    log_weight`` (module docstring)."""
    tangent, mean, cov = (np.asarray(x)[None] for x in base)
    T_ops, spreads, lws = [], [], []
    for j in range(len(twins)):
        if not np.isfinite(lw[j]).any():  # a twin the posterior gave no mass
            continue
        if ring is None:
            T_ops.append(twins[j])
            spreads.append(0.0)
            lws.append(float(lw[j, 0]))
            continue
        for _, lW, mu, var in _basin_turns(np.maximum(lw[j], -1e300), angles, step, True):
            T_ops.append(twins[j] @ _turn(ring["axis"], ring["centre"], np.array([mu]))[0])
            spreads.append(np.sqrt(var))
            lws.append(lW)
    n = len(T_ops)
    axis = np.zeros((n, 3)) if ring is None else np.tile(ring["axis"], (n, 1))
    centre = np.zeros((n, 3)) if ring is None else np.tile(ring["centre"], (n, 1))
    tY, mY, SY = twin_operands({"T": np.array(T_ops), "axis": axis, "centre": centre,
                                "spread": np.array(spreads)})  # fmt: skip
    if ring is not None:  # the base's own spread along the turn: the grid replaces it
        a, c = ring["axis"], ring["centre"]
        v = np.concatenate([0.5 * a, quat_to_matrix(tangent[0]) @ np.cross(c, a)])[None]
        cov = _shrink_along(cov, v)
    t2, m2, c2 = compose_pair_arrays(np.repeat(tangent, n, 0), np.repeat(mean, n, 0),
                                     np.repeat(cov, n, 0), tY, mY, SY)  # fmt: skip
    return t2, m2, c2, np.array(lws)


def _skip(post: MPG, why: str, t0: float) -> MPG:
    post.meta["texture"] = {"skipped": why, "seconds": time.perf_counter() - t0}
    return post


def _scan(model, cfg) -> dict:
    """The candidates' operands of every family: ``ring`` (or None), ``twins (J,4,4)``,
    ``angles (n,)`` and ``step`` (rad), ``ops (J n, 4, 4)`` (twin-major: ``S_j ∘ A(δ_i)``) and
    ``syms (M,4,4)`` (identity and ``models_info``'s discrete symmetries)."""
    tol_frac = cfg.shape_symmetry_tol_frac
    ring = ring_axis(model, cfg.twins, tol_frac)
    twins = discrete_twins(model, cfg.twins, tol_frac, ring)
    step = np.deg2rad(cfg.texture.scan_step_deg)
    if ring is None:
        angles, turns = np.zeros(1), np.eye(4)[None]
    else:
        n = max(1, int(round(ring["period"] / step)))
        step = ring["period"] / n
        angles = np.arange(n) * step
        turns = _turn(ring["axis"], ring["centre"], angles)
    syms = [np.eye(4)] + [np.asarray(S, float) for S in model.info.symmetries_discrete or []]
    ops = (twins[:, None] @ turns[None]).reshape(-1, 4, 4)
    return {"ring": ring, "twins": twins, "angles": angles, "step": step, "ops": ops,
            "syms": np.array(syms)}  # fmt: skip


def _score_family(post: MPG, R, t, owner, b: int, k: int, scan: dict, frame, model, check, cfg):
    """One family's record: its base pose, masses, log evidence ``log E_b[L]`` and the
    candidates' log weights ``lw (J, n)`` normalized over the family (module docstring)."""
    ops, J = scan["ops"], len(scan["twins"])
    members = np.nonzero(owner == b)[0]
    Rb, tb = _family_base(R, t, post.weights, members, k, scan["ring"])
    Rc = Rb @ ops[:, :3, :3]
    tc = ops[:, :3, 3] @ Rb.T + tb
    sc = family_scores(frame, model, Rc, tc, cfg)
    d = np.zeros(len(ops))
    if check is not None:
        qc = matrix_to_quat(Rc)
        viol, cons = check.fractions(qc, np.concatenate([np.zeros((len(qc), 3)), tc], 1))
        d = depth_log_factor(viol, cfg.twins.n_eff, cons, cfg.depth_check_support)
    # along the ring: the depth (flat for a round shape); between twins: the posterior's split
    d = d.reshape(J, -1)
    d = d - logsumexp(d, axis=1, keepdims=True)
    prior_j = _twin_prior(R, post.weights, members, Rc, scan["syms"], J)
    lam = (d + prior_j[:, None]).ravel() + sc["log_lr"]
    log_ev = float(logsumexp(lam))  # log E_b[L]
    return {"base": k, "pose": (matrix_to_quat(Rb), np.concatenate([np.zeros(3), tb]), post.cov[k]),
            "log_mass": float(logsumexp(post.log_weight[members])), "log_evidence": log_ev,
            "lw": (lam - log_ev).reshape(J, -1), "rho_max": float(sc["rho"].max()),
            "shift_px": sc["shift"].tolist(), "scale": int(sc["scale"])}  # fmt: skip


def _assemble(post: MPG, owner, fams: list, scan: dict, cfg) -> MPG:
    """The posterior with each family replaced by its basins' components, its mass scaled by
    ``E_b[L] / max E[L]``; reduced with the reasoning's settings."""
    top = max(f["log_evidence"] for f in fams)
    keep = owner < 0
    tg, mn, cv = [post.tangent[keep]], [post.mean[keep]], [post.cov[keep]]
    lw = [post.log_weight[keep]]
    for f in fams:
        f["log_mass_after"] = f["log_mass"] + f["log_evidence"] - top
        t2, m2, c2, l2 = _family_components(f.pop("pose"), f.pop("lw"), scan["twins"],
                                            scan["angles"], scan["ring"], scan["step"])  # fmt: skip
        tg.append(t2), mn.append(m2), cv.append(c2), lw.append(l2 + f["log_mass_after"])
    out = MPG.from_log_weights(np.concatenate(tg), np.concatenate(mn), np.concatenate(cv),
                               np.concatenate(lw), post.uniform_log_weight, post.box,
                               dict(post.meta), validate=False)  # fmt: skip
    out = reduce(out, prune_mass=cfg.prune_mass, merge_distance=cfg.merge_distance,
                 max_components=cfg.max_components)  # fmt: skip
    # the reasoning's own reduction report stays; this step's goes with the families
    red = out.meta.pop("reduction", None)
    if "reduction" in post.meta:
        out.meta["reduction"] = post.meta["reduction"]
    out.meta["texture"] = {"reduction": red}
    return out


def texture_check(post: MPG, model, frame, check, mixtures: list, kinds, cfg) -> MPG:
    """``post`` with its heavy families weighed and refined by the rendered texture (module
    docstring).

    Parameters
    ----------
    post : MPG
        Posterior ``T_cam_obj`` after the twins step (camera frame).
    model : ObjectModel
        The object: mesh with texture or vertex colours (else ``post`` is returned as it is),
        ``models_info`` symmetries.
    frame : Frame
        ``rgb``, ``depth``, ``K`` and the object's region (``frame.regions``).
    check : DepthCheck or None
        The object's depth check (the candidates' prior along the ring; ``None``: flat).
    mixtures, kinds
        The feature mixtures and their match kinds (the SIFT support of the gate).
    cfg : EstimateConfig
        ``texture`` section; ``twins`` (twins, ``n_eff``), ``depth_check`` (``tol_m``,
        ``support``), the reasoning's reduction settings.

    Returns
    -------
    MPG
        The posterior, ``meta["texture"]`` recording what was done (or why not).
    """
    tx, t0 = cfg.texture, time.perf_counter()
    if not tx.enabled or len(post) == 0:
        return post
    if model.mesh.texture is None and (model.mesh.vertex_colors is None or not tx.vertex_colors):
        return _skip(post, "mesh without texture (vertex colours: texture.vertex_colors)", t0)
    if _sift_support(post, mixtures, kinds, tx.gate_sift_support) >= tx.gate_sift_support:
        return _skip(post, f"at least {tx.gate_sift_support} SIFT features support the mode", t0)
    scan = _scan(model, cfg)
    post = post.recenter()
    bases, owner = _families(post, scan["ops"], scan["syms"], float(model.info.diameter), tx)
    if len(scan["ops"]) == 1 and len(bases) == 1:
        return _skip(post, "one mode and no turn or twin to compare", t0)
    R, t = component_poses(post.tangent, post.mean)
    fams = [_score_family(post, R, t, owner, b, k, scan, frame, model, check, cfg)
            for b, k in enumerate(bases)]  # fmt: skip
    out = _assemble(post, owner, fams, scan, cfg)
    ring = scan["ring"]
    out.meta["texture"].update({
        "ring_period_deg": None if ring is None else float(np.rad2deg(ring["period"])),
        "twins": int(len(scan["twins"])), "candidates": int(len(scan["ops"])),
        "families": [{k: (float(v) if isinstance(v, np.floating) else v) for k, v in f.items()}
                     for f in fams],
        "seconds": time.perf_counter() - t0,
    })  # fmt: skip
    return out
