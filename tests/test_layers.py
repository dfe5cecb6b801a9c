"""The package's map holds: the import-linter contracts of ``.importlinter`` (layers, an engine
free of OpenCV/Open3D/matplotlib/Dask, no cycles inside ``mpgpose.pipeline``), and the CLI
starts without the heavy libraries (docs/architecture.md)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_import_contracts_kept():
    """``lint-imports`` (next to this interpreter) keeps every contract of ``.importlinter``."""
    exe = Path(sys.executable).with_name("lint-imports")
    assert exe.is_file(), f"{exe} not found: install the test extra (import-linter)"
    r = subprocess.run(
        [str(exe), "--config", str(ROOT / ".importlinter"), "--no-cache"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    assert "0 broken" in r.stdout


def test_cli_start_imports_no_heavy_library():
    """Loading the CLI (as ``mpgpose --help`` does) imports none of the libraries that cost
    seconds at start-up; the commands import them where they are used."""
    heavy = ["open3d", "matplotlib", "cv2", "dask", "distributed", "trimesh", "scipy"]
    code = (
        f"import sys, mpgpose.cli.main\nprint(' '.join(m for m in {heavy!r} if m in sys.modules))\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == [], f"imported at CLI start: {r.stdout.strip()}"
