"""``mpgpose export-bop``: an ``estimate`` run's results under the file name BOP's scripts need.

The BOP toolkit (``bop_toolkit_lib/inout.py``, ``scripts/eval_bop19_pose.py``) reads the method,
dataset and split from the results file's name, ``METHOD_DATASET-SPLIT.csv`` (``SPLIT`` may carry
a split type, ``test-primesense``): the method name must not contain ``_``, the dataset and split
names neither ``_`` nor ``-``. The rows are those of ``RUN_DIR/results.csv`` (one per object and
image: its chosen mode, scored by the mode's posterior mass). With ``--top-k K`` each object gets
up to ``K`` rows, its ``K`` heaviest modes (:func:`mpgpose.mpg.modes.mixture_modes`, read from
``frames/*/obj_*.mixture.json``), each scored by its mass: BOP's 6D localization takes the
top-scored estimates of each object, so the second mode of a symmetric-looking object can count.
"""

# No "from __future__ import annotations": typer would eval every option's string annotation
# twice per command at each start (0.1 s CPU for all commands); evaluated once at import here.
import re
from pathlib import Path
from typing import Annotated

import typer

from ..errors import InputError
from ._app import app
from .options import out_option

_METHOD_RE = re.compile(r"^[A-Za-z0-9+-]+$")
_NAME_RE = re.compile(r"^[A-Za-z0-9]+$")
_SPLIT_RE = re.compile(r"^[A-Za-z0-9]+(-[A-Za-z0-9]+)?$")


def bop_result_name(method: str, dataset: str, split: str) -> str:
    """``METHOD_DATASET-SPLIT.csv``; names BOP's scripts cannot parse back are an InputError."""
    if not _METHOD_RE.match(method):
        raise InputError(f"expected letters, digits, '-' or '+' (no '_'), got {method!r}",
                         field="--method")  # fmt: skip
    if not _NAME_RE.match(dataset):
        raise InputError(f"expected letters and digits (no '_' or '-'), got {dataset!r}",
                         field="--dataset")  # fmt: skip
    if not _SPLIT_RE.match(split):
        raise InputError(f"expected SPLIT or SPLIT-TYPE of letters and digits (no '_'), got "
                         f"{split!r}", field="--split")  # fmt: skip
    return f"{method}_{dataset}-{split}.csv"


def bop_results_text(run_dir: str | Path, top_k: int = 1) -> str:
    """BOP results CSV text of an ``estimate`` run: its results.csv rows, or the top-k modes.

    Parameters
    ----------
    run_dir : path
        The ``--out`` folder of ``mpgpose estimate`` (``results.csv``, ``frames/``).
    top_k : int
        ``1``: the rows of ``results.csv`` unchanged. ``K > 1``: per object and image, up to
        ``K`` rows, its modes by decreasing posterior mass (score = mass; pose = the mode's, R
        row-major, t in mm; time = the image's, as in results.csv).
    """
    from ..geometry import quat_to_matrix
    from ..io.bop import RESULTS_HEADER, read_results_csv, results_csv_text
    from ..io.dataset import RESULTS_CSV, object_stem
    from ..io.mixture_files import load_mixture
    from ..mpg.modes import mixture_modes

    run_dir = Path(run_dir)
    if top_k < 1:
        raise InputError(f"must be >= 1, got {top_k}", field="--top-k")
    path = run_dir / RESULTS_CSV
    if not path.is_file():
        raise InputError("not found: expected the results.csv of a finished `mpgpose estimate` "
                         "run", file=str(path))  # fmt: skip
    lines = path.read_text(encoding="utf-8").splitlines()
    if not lines or lines[0].strip() != RESULTS_HEADER:
        raise InputError(f"expected the header {RESULTS_HEADER}", file=str(path), field="line 1")
    results = read_results_csv(path)  # every row checked (names the file, line and column)
    if top_k == 1:
        return "\n".join([RESULTS_HEADER] + [ln for ln in lines[1:] if ln.strip()]) + "\n"
    frames: dict[tuple[int, int], dict] = {}
    for (sid, iid, oid), (_, _, _, tm) in sorted(results.items()):
        mp = Path(str(object_stem(run_dir, sid, iid, oid)) + ".mixture.json")
        if not mp.is_file():
            raise InputError(f"--top-k needs the mixture of results.csv's row (scene {sid}, "
                             f"image {iid}, object {oid})", file=str(mp))  # fmt: skip
        doc = frames.setdefault((sid, iid), {"time_s": tm, "results": []})
        for mode in mixture_modes(load_mixture(mp), top=top_k):
            doc["results"].append({"obj_id": oid, "score": mode.mass,
                                   "R": quat_to_matrix(mode.q).reshape(-1).tolist(),
                                   "t_mm": (mode.t * 1000.0).tolist()})  # fmt: skip
    return results_csv_text(frames)


@app.command("export-bop")
def export_bop_cmd(
    run_dir: Annotated[
        Path,
        typer.Argument(
            help="Output folder of `mpgpose estimate` (results.csv; frames/ for --top-k).",
            metavar="RUN_DIR",
            show_default=False,
        ),
    ],
    method: Annotated[
        str,
        typer.Option(
            "--method",
            metavar="NAME",
            help="Method name for BOP: letters, digits, '-', '+' (no '_').",
        ),
    ],
    dataset: Annotated[
        str,
        typer.Option(
            "--dataset",
            metavar="NAME",
            help="BOP dataset name, e.g. lmo, ycbv, tless (no '_' or '-').",
        ),
    ],
    split: Annotated[
        str,
        typer.Option(
            "--split",
            metavar="NAME",
            help="BOP split, e.g. test, or SPLIT-TYPE such as test-primesense.",
        ),
    ],
    out: Annotated[
        Path | None,
        out_option(
            "Folder to write METHOD_DATASET-SPLIT.csv into (default RUN_DIR).", metavar="DIR"
        ),
    ] = None,
    top_k: Annotated[
        int,
        typer.Option(
            "--top-k",
            metavar="K",
            help="Rows per object and image: its K heaviest modes, each scored by its posterior "
            "mass (needs frames/*/obj_*.mixture.json). 1: results.csv's rows.",
        ),
    ] = 1,
) -> None:
    """Write a run's BOP results as METHOD_DATASET-SPLIT.csv, the name BOP's scripts need.

    Rows: scene_id,im_id,obj_id,score,R,t,time (R row-major, t in mm, time per image), those of
    RUN_DIR/results.csv, or with --top-k K up to K modes per object (docs/outputs.md). The file
    is written atomically; the names are checked before anything is read.
    """
    from ..io.atomic import check_output_folder, write_text_atomic

    name = bop_result_name(method, dataset, split)
    dest_dir = run_dir if out is None else out
    check_output_folder(dest_dir, "--out")
    text = bop_results_text(run_dir, top_k)
    dest_dir.mkdir(parents=True, exist_ok=True)
    dest = dest_dir / name
    write_text_atomic(dest, text)
    n = text.count("\n") - 1
    typer.echo(f"wrote {dest} ({n} row{'' if n == 1 else 's'})")
