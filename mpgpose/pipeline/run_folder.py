"""An honest ``mpgpose estimate`` output folder: one run at a time, made by one set of settings.

A run folder (``--out``) says what made it and admits one writer (docs/outputs.md):

- **fingerprint** (:func:`make_fingerprint`, ``OUT/fingerprint.json``): everything that changes
  a frame's files -- the estimator and frame-loader settings after defaults, the model files
  (SHA-256), the input (dataset path, SHA-256 of each scene's JSON files, names and sizes of
  its images; single-frame files with their SHA-256), the options that change results
  (``source``, ``samples``, ``seed``, ``obj_ids``, ``detections`` with its SHA-256,
  ``gt_boxes``, ``plots``) and the package version. Not in it: what only selects or schedules
  frames (``max_frames``, ``im_ids``, ``workers``, the scheduler, ``keep_going``, progress,
  ``debug``). Finished frames are resumed only under an equal fingerprint
  (:meth:`RunFolder.adopt`); ``force`` discards them instead.
- **lock** (``OUT/.lock``, ``fcntl.flock``, holding the owner's pid): a second run into the same
  folder stops at once naming the first one's pid; the kernel drops the lock when its process
  ends however it ends, so a killed run never leaves the folder locked.
- **stale leftovers** of a killed run -- hidden ``frames/.*.partial`` frame folders, temporary
  run files ``.results.csv.*.tmp`` and the like, a ``.discarded-*`` folder of an interrupted
  ``force`` -- are removed once the lock is held (no other run can own them then).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

from ..errors import InputError
from ..io.atomic import write_text_atomic
from ..io.dataset import RESULTS_CSV, STATUS_JSON, SUMMARY_JSON

FINGERPRINT_JSON = "fingerprint.json"
LOCK_NAME = ".lock"
FORMAT = "mpgpose.fingerprint/1"
_DISCARDED_PREFIX = ".discarded-"
_RUN_FILES = (RESULTS_CSV, STATUS_JSON, SUMMARY_JSON, FINGERPRINT_JSON)
_SHOWN_DIFFERENCES = 3  # a mismatch message names at most this many differing entries


# ---------------------------------------------------------------------- fingerprint
def sha256_file(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(1 << 20):
            h.update(block)
    return h.hexdigest()


def _files_under(folder: Path) -> list[Path]:
    """Regular files under ``folder`` (recursively), hidden names skipped, sorted."""

    def hidden(p: Path) -> bool:
        return any(part.startswith(".") for part in p.relative_to(folder).parts)

    return sorted(p for p in folder.rglob("*") if p.is_file() and not hidden(p))


def _mesh_files(mesh: Path) -> list[Path]:
    """A mesh file, its same-stem siblings (texture ``obj_000001.png``, ``.mtl``) and the
    folder's ``models_info.json`` (diameter, symmetries)."""
    folder = mesh.parent
    found = [p for p in folder.glob(f"{mesh.stem}.*") if p.is_file()]
    info = folder / "models_info.json"
    return [*found, *([info] if info.is_file() else [])]


def model_files(paths: list[str | os.PathLike]) -> list[Path]:
    """Every file a ``--model`` path's objects are loaded from (absolute, sorted, unique).

    A BOP ``models/`` folder: all files under it (meshes, textures, ``models_info.json``,
    ``taught/``). A taught folder (``features.json``): its files and the mesh its
    ``features.json`` names (with texture and ``models_info.json``). A mesh file: itself, its
    texture, ``models_info.json`` and its taught folder ``taught/<stem>/``.
    """
    out: set[Path] = set()
    for p in map(Path, paths):
        p = p.resolve()
        if p.is_file():
            out.update(_mesh_files(p))
            taught = p.parent / "taught" / p.stem
            out.update(_files_under(taught) if taught.is_dir() else [])
        elif (p / "features.json").is_file():
            out.update(_files_under(p))
            mesh = _taught_mesh(p)
            if mesh is not None and mesh.is_file():
                out.update(_mesh_files(mesh))
        elif p.is_dir():
            out.update(_files_under(p))
    return sorted(out)


def _taught_mesh(taught: Path) -> Path | None:
    """The mesh a taught folder's ``features.json`` names (field ``mesh``, relative to it)."""
    try:
        rel = json.loads((taught / "features.json").read_text(encoding="utf-8")).get("mesh")
    except (OSError, ValueError, AttributeError):
        return None
    return (taught / rel).resolve() if isinstance(rel, str) and rel else None


def _listing_digest(folder: Path, skip: Path) -> str:
    """SHA-256 of the names and sizes of every file under ``folder`` but those under ``skip``
    (the output folder, when it is inside the dataset); a cheap image check: reading every
    image would cost as much as loading the frames."""
    h = hashlib.sha256()
    for p in _files_under(folder):
        if p.is_relative_to(skip):
            continue
        h.update(f"{p.relative_to(folder).as_posix()}\t{p.stat().st_size}\n".encode())
    return h.hexdigest()


def _scene_fingerprint(scene: Path, skip: Path) -> dict:
    """``{path: sha256}`` of a scene's top-level files (its JSON files) and ``{path: listing
    digest}`` of its sub-folders (``rgb/``, ``depth/``, ...), the output folder ``skip`` left
    out."""
    files, folders = {}, {}
    for p in sorted(scene.iterdir()):
        if p.name.startswith(".") or p == skip:
            continue
        if p.is_file():
            files[str(p)] = sha256_file(p)
        elif p.is_dir():
            folders[str(p)] = _listing_digest(p, skip)
    return {"files": files, "folders": folders}


def make_fingerprint(opts, estimator_settings, frame_settings: dict, scene_paths) -> dict:
    """The fingerprint of a run (module docstring): a JSON-able dict.

    Parameters
    ----------
    opts
        The run's :class:`mpgpose.pipeline.run.RunOptions`.
    estimator_settings, frame_settings
        The estimator's and the frame loader's settings after defaults, JSON-able.
    scene_paths
        The dataset's scene folders (all of them, not only the planned frames': the plan may
        grow on a resumed run), empty for a single frame.
    """
    from .. import __version__

    inputs: dict = {"dataset": None, "files": {}, "folders": {}, "single": None}
    if opts.dataset is not None:
        inputs["dataset"] = str(Path(opts.dataset).resolve())
        for sc in sorted({Path(s).resolve() for s in scene_paths}):
            fp = _scene_fingerprint(sc, Path(opts.out).resolve())
            inputs["files"].update(fp["files"])
            inputs["folders"].update(fp["folders"])
    if opts.single is not None:
        s = opts.single
        inputs["single"] = {"scene_id": int(s.scene_id), "im_id": int(s.im_id)}
        for name in ("camera", "rgb", "depth", "left", "right"):
            p = getattr(s, name)
            inputs["single"][name] = None if p is None else str(Path(p).resolve())
            if p is not None:
                inputs["files"][str(Path(p).resolve())] = sha256_file(p)
    det = None
    if opts.detections is not None:
        det = {"path": str(Path(opts.detections).resolve()), "sha256": sha256_file(opts.detections)}
    return {
        "format": FORMAT,
        "mpgpose": __version__,
        "options": {
            "source": opts.source,
            "samples": int(opts.samples),
            "seed": int(opts.seed),
            "obj_ids": sorted(int(i) for i in opts.obj_ids) if opts.obj_ids else None,
            "gt_boxes": bool(opts.gt_boxes),
            "plots": bool(opts.plots),
            "detections": det,
        },
        "input": inputs,
        "models": {str(p): sha256_file(p) for p in model_files(opts.models)},
        "frames": frame_settings,
        "estimator": estimator_settings,
    }


def fingerprint_digest(fp: dict) -> str:
    """SHA-256 of the fingerprint's canonical JSON (sorted keys): one id for ``summary.json``."""
    return hashlib.sha256(json.dumps(fp, sort_keys=True).encode()).hexdigest()


def _leaves(x, key: tuple = ()) -> dict[tuple, object]:
    if isinstance(x, dict) and x:
        out = {}
        for k, v in x.items():
            out.update(_leaves(v, (*key, str(k))))
        return out
    return {key: x}


def _short(v) -> str:
    s = json.dumps(v)
    return s if len(s) <= 40 else s[:37] + "..."


def differences(old: dict, new: dict) -> list[str]:
    """What differs between two fingerprints, one phrase per entry (files: ``changed``,
    ``added``, ``removed``; settings: ``key: old -> new``), in key order."""
    a, b = _leaves(old), _leaves(new)
    out = []
    for k in sorted(set(a) | set(b)):
        if a.get(k, _MISSING) == b.get(k, _MISSING):
            continue
        if k[0] in ("models", "input") and len(k) >= 2 and k[-1].startswith("/"):
            what = "removed" if k not in b else "added" if k not in a else "changed"
            out.append(f"{'model file' if k[0] == 'models' else 'input'} {k[-1]} {what}")
        else:
            out.append(f"{'.'.join(k)}: {_short(a.get(k))} -> {_short(b.get(k))}")
    return out


_MISSING = object()


# ---------------------------------------------------------------------- the folder
class RunFolder:
    """Exclusive use of an output folder by this process (a context manager).

    ``with RunFolder(out) as rf:`` creates ``out`` if needed and takes its lock (raising
    :class:`InputError` naming the holder's pid when another run has it); leaving the block
    releases it, on errors too. While held: :meth:`adopt` checks the fingerprint and
    :meth:`clean_stale` removes a killed run's leftovers.
    """

    def __init__(self, out: str | os.PathLike):
        self.out = Path(out)
        self._fd: int | None = None

    # -------------------------------------------------------------- lock
    def __enter__(self) -> RunFolder:
        path = self.out / LOCK_NAME
        while True:  # the holder may unlink the file as we open it: retry on a new inode
            try:
                self.out.mkdir(parents=True, exist_ok=True)
                fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise InputError(f"cannot write into the output folder ({exc.strerror})",
                                 file=str(self.out), field="--out") from None  # fmt: skip
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                os.close(fd)
                if exc.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                    raise
                raise InputError(f"another run (pid {_read_pid(path)}) is writing into this "
                                 "folder; wait for it to end or use another --out",
                                 file=str(self.out)) from None  # fmt: skip
            try:
                same = os.stat(path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def release(self) -> None:
        """Remove the lock file and release the lock (idempotent)."""
        if self._fd is None:
            return
        with contextlib.suppress(FileNotFoundError):
            (self.out / LOCK_NAME).unlink()  # before unlocking: no other run holds it yet
        os.close(self._fd)
        self._fd = None

    # -------------------------------------------------------------- fingerprint
    def adopt(self, fp: dict, *, has_frames: bool, force: bool = False) -> None:
        """Make ``fp`` this folder's fingerprint, or refuse.

        Parameters
        ----------
        fp
            The new run's fingerprint (:func:`make_fingerprint`).
        has_frames
            Whether the folder holds finished frames (``done.json``).
        force
            Discard every finished frame and the run files (``--force``) instead of checking.

        Raises
        ------
        InputError
            The folder holds finished frames made with another fingerprint (or with none:
            an older mpgpose), and not ``force``. Nothing in the folder is changed then.
        """
        old_path = self.out / FINGERPRINT_JSON
        try:
            old = json.loads(old_path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            old = None
        except ValueError:
            old = {}  # unreadable: differs from any fingerprint
        if not force and old == fp:
            return
        if not force and has_frames and old is None:
            raise InputError("holds finished frames but no fingerprint.json (made by an older "
                             "mpgpose?): cannot tell what made them; use --force to recompute "
                             "them, or another --out", file=str(self.out))  # fmt: skip
        if not force and has_frames:
            diff = differences(old, fp)
            more = len(diff) - _SHOWN_DIFFERENCES
            what = "; ".join(diff[:_SHOWN_DIFFERENCES]) + (f"; and {more} more" if more > 0 else "")
            raise InputError(f"made with other settings ({what}); use --force to recompute "
                             "every frame, or another --out", file=str(old_path))  # fmt: skip
        # --force, or no finished frame to protect: what an earlier run left is not this run's
        self._discard()
        write_text_atomic(old_path, json.dumps(fp, indent=1, sort_keys=True) + "\n")

    def _discard(self) -> None:
        """Remove the frames and run files of an earlier run: the frames folder is first
        renamed aside (one atomic step, so no run resumes half of it), then deleted."""
        frames = self.out / "frames"
        if frames.exists():
            aside = Path(tempfile.mkdtemp(prefix=_DISCARDED_PREFIX, dir=self.out))
            os.replace(frames, aside / "frames")
            shutil.rmtree(aside, ignore_errors=True)
        for name in _RUN_FILES:
            with contextlib.suppress(FileNotFoundError):
                (self.out / name).unlink()

    # -------------------------------------------------------------- leftovers
    def clean_stale(self) -> list[Path]:
        """Remove what a killed run left (module docstring); returns the removed paths."""
        gone = []
        for p in self.out.glob(f"{_DISCARDED_PREFIX}*"):
            shutil.rmtree(p, ignore_errors=True)
            gone.append(p)
        frames = self.out / "frames"
        if frames.is_dir():
            for p in frames.glob(".*.partial"):
                shutil.rmtree(p, ignore_errors=True)
                gone.append(p)
        for name in _RUN_FILES:  # io.atomic's temporary names: .NAME.XXXXXXXX.tmp
            for p in self.out.glob(f".{name}.*.tmp"):
                p.unlink(missing_ok=True)
                gone.append(p)
        return gone


def _read_pid(path: Path) -> str:
    """The pid in a held lock file (its holder writes it right after locking: wait a little)."""
    for _ in range(50):
        try:
            pid = path.read_text(encoding="utf-8").strip()
        except OSError:
            pid = ""
        if pid:
            return pid
        time.sleep(0.01)
    return "unknown"
