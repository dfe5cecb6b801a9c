"""Regenerate the shipped object models in ``models/`` (BOP layout, millimetres).

Usage (from the repository root)::

    .venv/bin/python scripts/make_models.py [--out models]

Writes ``obj_000001.ply/.png`` (salt box), ``obj_000002.ply/.png`` (3-fold symmetric can) and
``models_info.json``. Seeded: the same command writes the same bytes on one machine and lock
(other CPUs: the same values, tests/regen_compare.py). Teach them afterwards with
``mpgpose teach models`` (see docs/models.md).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mpgpose.io.bop import write_models_info  # noqa: E402
from mpgpose.objects.info import compute_model_info  # noqa: E402
from mpgpose.objects.mesh import save_ply_mm  # noqa: E402
from mpgpose.objects.shipped import make_salt_box, make_symmetric_can  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="models", help="output folder (default: models)")
    ap.add_argument("--seed", type=int, default=20240601, help="texture seed")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    box = make_salt_box(np.random.default_rng(args.seed))
    can, syms = make_symmetric_can(np.random.default_rng(args.seed + 1))
    save_ply_mm(box, out / "obj_000001.ply")
    save_ply_mm(can, out / "obj_000002.ply")
    infos = {1: compute_model_info(box), 2: compute_model_info(can, symmetries_discrete=syms)}
    write_models_info(out / "models_info.json", infos)
    print(f"wrote {out}/obj_000001.ply (salt box), {out}/obj_000002.ply (can), models_info.json")


if __name__ == "__main__":
    main()
