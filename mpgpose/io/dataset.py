"""Where things are: scenes of a BOP-layout dataset, and the layout of an ``estimate`` output.

Dataset paths
-------------
``mpgpose estimate``/``evaluate`` accept either one scene folder (it holds ``scene_camera.json``;
its scene id is its folder name when numeric, else 0) or a split folder whose numeric-named
sub-folders are scenes (BOP: ``DATASET/test/000002/``).

Output layout (``OUT/``), documented in ``docs/outputs.md``::

    OUT/results.csv                                  BOP results CSV of the whole run
    OUT/status.json                                  every frame's status (done / failed + reason)
    OUT/summary.json                                 run summary (counts, timings)
    OUT/frames/SSSSSS_IIIIII/obj_OOOOOO.mixture.json object-pose mixture, camera frame, metres
    OUT/frames/SSSSSS_IIIIII/obj_OOOOOO.samples.csv  samples of it (``--samples N``)
    OUT/frames/SSSSSS_IIIIII/obj_OOOOOO.matches.npz  the feature matches used (for baselines)
    OUT/frames/SSSSSS_IIIIII/done.json               written last: the frame is complete
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError


@dataclass(frozen=True)
class SceneRef:
    """One scene folder of a dataset."""

    scene_id: int
    path: Path


def list_scenes(path: str | Path) -> list[SceneRef]:
    """Scenes under ``path`` (a scene folder, or a split folder of numeric scene folders)."""
    path = Path(path)
    if not path.exists():
        raise InputError("dataset folder not found", file=str(path))
    if (path / "scene_camera.json").is_file():
        sid = int(path.name) if path.name.isdigit() else 0
        return [SceneRef(sid, path)]
    scenes = [
        SceneRef(int(p.name), p)
        for p in sorted(path.iterdir())
        if p.is_dir() and p.name.isdigit() and (p / "scene_camera.json").is_file()
    ]
    if not scenes:
        raise InputError(
            "not a BOP scene folder (no scene_camera.json) nor a folder of numeric scene folders",
            file=str(path),
        )
    return scenes


def frame_dir(out: str | Path, scene_id: int, im_id: int) -> Path:
    """``OUT/frames/SSSSSS_IIIIII``."""
    return Path(out) / "frames" / f"{scene_id:06d}_{im_id:06d}"


def object_stem(out: str | Path, scene_id: int, im_id: int, obj_id: int) -> Path:
    """``OUT/frames/SSSSSS_IIIIII/obj_OOOOOO`` (add ``.mixture.json``, ``.samples.csv``, ...)."""
    return frame_dir(out, scene_id, im_id) / f"obj_{obj_id:06d}"


RESULTS_CSV = "results.csv"
STATUS_JSON = "status.json"
SUMMARY_JSON = "summary.json"
