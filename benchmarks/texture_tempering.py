"""Measure the texture check's tempering ``texture.pixels_per_sample`` on generated frames.

Run: ``.venv/bin/python benchmarks/texture_tempering.py SCENE [SCENE ...] [--model
models/taught/obj_000002] [--tilt-deg 3] [--offset-mm 5] [--seed 2024]``, with scenes made by
``mpgpose synth -o DIR --obj-id 2 ...`` (never data_samples: docs/estimate.md, "Texture check").

Per frame, the GT pose is spoiled as a depth-only mode is (axis tilted by ``--tilt-deg`` about a
random axis, position moved by ``--offset-mm``) and turned about the ring axis by a random angle;
the family's candidates (pipeline/texture_check.py: twins x turns) are scored with
:func:`~mpgpose.pipeline.texture_check.family_scores`. For each tempering of the grid, with a
flat prior over the candidates: the mean log probability of the candidate nearest to the truth
(up to models_info's symmetries) and the share of frames whose truth candidate lies in the 90 %
highest-probability set. Prints one row per tempering and the per-frame results.
"""

from __future__ import annotations

import argparse

import numpy as np

from mpgpose.geometry.quaternion import matrix_to_quat, quat_distance
from mpgpose.objects.model import load_model
from mpgpose.perception.texture_score import texture_log_lr
from mpgpose.pipeline import texture_check as tc
from mpgpose.pipeline.config import EstimateConfig
from mpgpose.pipeline.frames import SceneFrames


def frame_rows(scene: str, model, cfg, rng, tilt_deg: float, offset_mm: float) -> list[dict]:
    """Correlations, compared pixels and the truth's candidate of every frame of ``scene``."""
    sf = SceneFrames(scene, 0, gt_boxes=True)
    scan = tc._scan(model, cfg)
    ring, ops = scan["ring"], scan["ops"]
    syms = scan["syms"][:, :3, :3]
    rows = []
    for im in sf.im_ids:
        f = sf.load(im, [model.obj_id]).frame
        g = sf.gt[im][0]
        ax = rng.normal(size=3)
        Rp = tc._turn(ax / np.linalg.norm(ax), np.zeros(3), np.deg2rad([tilt_deg]))[0, :3, :3]
        turn = tc._turn(ring["axis"], ring["centre"], rng.uniform(0, 2 * np.pi, 1))[0, :3, :3]
        Rb = Rp @ g.R_cam_obj @ turn
        tb = g.t_cam_obj + rng.normal(size=3) * offset_mm * 1e-3 / np.sqrt(3)
        Rc, tcand = Rb @ ops[:, :3, :3], ops[:, :3, 3] @ Rb.T + tb
        sc = tc.family_scores(f, model, Rc, tcand, cfg)
        qc = matrix_to_quat(Rc)
        d = np.min([quat_distance(qc, matrix_to_quat(g.R_cam_obj @ S)) for S in syms], axis=0)
        rows.append({"scene": scene, "im": im, "rho": sc["rho"], "n": sc["n"],
                     "truth": int(np.argmin(d)), "best": int(np.argmax(sc["rho"]))})  # fmt: skip
    return rows


def scores(rows: list[dict], pps: float) -> tuple[float, float]:
    """Mean log p(truth candidate) and the 90 % set's coverage at tempering ``pps``."""
    logp, cover = [], []
    for r in rows:
        ll = texture_log_lr(r["rho"], r["n"], pps)
        p = np.exp(ll - ll.max())
        p /= p.sum()
        logp.append(np.log(p[r["truth"]] + 1e-300))
        o = np.argsort(-p)
        k = int(np.searchsorted(np.cumsum(p[o]), 0.9)) + 1
        cover.append(r["truth"] in o[:k])
    return float(np.mean(logp)), float(np.mean(cover))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scenes", nargs="+")
    ap.add_argument("--model", default="models/taught/obj_000002")
    ap.add_argument("--tilt-deg", type=float, default=3.0)
    ap.add_argument("--offset-mm", type=float, default=5.0)
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--grid", default="40,100,160,200,240,320")
    a = ap.parse_args()
    model, cfg = load_model(a.model), EstimateConfig()
    rng = np.random.default_rng(a.seed)
    rows = [r for s in a.scenes for r in frame_rows(s, model, cfg, rng, a.tilt_deg, a.offset_mm)]
    n_cand = len(rows[0]["rho"])
    for r in rows:
        print(f"{r['scene']} {r['im']:3d} truth {r['truth']:3d} best {r['best']:3d} "
              f"rho {r['rho'].max():.3f} n {int(r['n'].max())}")  # fmt: skip
    print(f"pixels_per_sample  mean_log_p_truth  in_90%   (uniform: {np.log(1 / n_cand):.2f})")
    for pps in (float(x) for x in a.grid.split(",")):
        lp, cv = scores(rows, pps)
        print(f"{pps:17.0f}  {lp:16.3f}  {cv:6.3f}")


if __name__ == "__main__":
    main()
