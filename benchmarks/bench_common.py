"""What the benchmark scripts share: the repository root, running the CLI, the generated scene."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def cli(*args, quiet: bool = False) -> float:
    """Run ``mpgpose ARGS`` with this interpreter from the repository root; seconds it took.

    ``quiet``: discard its standard output. A failing command raises (the benchmark stops).
    """
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "mpgpose.cli.main", *map(str, args)], cwd=ROOT,
                   check=True, stdout=subprocess.DEVNULL if quiet else None)  # fmt: skip
    return time.perf_counter() - t0


def generated_scene(scene: Path, frames: int, seed: int = 101) -> Path:
    """``scene``, with ``frames`` generated salt-box RGB-D frames rendered into it unless it
    has them (``mpgpose synth``, configs/synth_samples.yaml, object 1)."""
    if not (scene / "scene_gt.json").exists():
        s = cli("synth", "-o", scene, "--config", ROOT / "configs/synth_samples.yaml",
                "--obj-id", 1, "--frames", frames, "--seed", seed, "--no-progress")  # fmt: skip
        print(f"synth: {s:.1f} s for {frames} frames")
    return scene
