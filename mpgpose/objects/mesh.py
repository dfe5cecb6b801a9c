"""Triangle meshes with colour (texture or per-vertex), loaded and saved at the BOP boundary.

Inside mpgpose a mesh is in **metres** in the object frame (``p_obj``). Files follow BOP: PLY in
millimetres, with either per-vertex ``red, green, blue`` or per-vertex ``texture_u, texture_v``
plus a ``comment TextureFile <image>`` header line naming the texture image beside the PLY.
Texture coordinates follow the OpenGL / BOP convention: ``u`` to the right, ``v`` upwards
(``v = 0`` is the bottom row of the image).

A texture image that cannot be found is not an error: the mesh loads without colour and one
warning line is logged (logger ``mpgpose.objects.mesh``; trimesh's own logged traceback about
it is silenced).
"""

from __future__ import annotations

import contextlib
import io
import logging
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError
from ..io.atomic import write_bytes_atomic

MM_PER_M = 1000.0
_log = logging.getLogger(__name__)


@contextlib.contextmanager
def _trimesh_quiet():
    """Silence trimesh's logger: it logs a traceback for a missing texture (reported here in
    one line instead); real load failures still raise."""
    loggers = [logging.getLogger(n) for n in ("trimesh", "trimesh.util")]  # util: its `log`
    was = [lg.disabled for lg in loggers]
    for lg in loggers:
        lg.disabled = True
    try:
        yield
    finally:
        for lg, w in zip(loggers, was, strict=True):
            lg.disabled = w


@dataclass
class TexturedMesh:
    """A triangle mesh in metres with optional texture or per-vertex colours.

    Attributes
    ----------
    vertices
        (V, 3) float64 vertex positions ``p_obj`` in metres.
    faces
        (F, 3) int64 vertex indices, counter-clockwise seen from outside.
    uv
        (V, 2) float64 texture coordinates (u right, v up, in [0, 1]) or None.
    texture
        (H, W, 3) uint8 RGB texture image or None.
    vertex_colors
        (V, 3) uint8 RGB per-vertex colours or None (used when there is no texture).
    name
        A short name for messages.
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    vertex_colors: np.ndarray | None = None
    name: str = "mesh"
    _mip: list[np.ndarray] | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise InputError(f"vertices must be (V,3), got {self.vertices.shape}", field="vertices")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or len(self.faces) == 0:
            raise InputError(f"faces must be (F,3) and non-empty, got {self.faces.shape}")
        if self.faces.min() < 0 or self.faces.max() >= len(self.vertices):
            raise InputError("face indices out of range", field="faces")
        if self.uv is not None and self.texture is None:
            self.uv = None
        if self.texture is not None and self.uv is None:
            self.texture = None
        if self.uv is not None:
            self.uv = np.ascontiguousarray(self.uv, dtype=np.float64)
        if self.texture is not None:
            self.texture = np.ascontiguousarray(self.texture[..., :3], dtype=np.uint8)
        if self.vertex_colors is not None:
            self.vertex_colors = np.ascontiguousarray(self.vertex_colors[:, :3], dtype=np.uint8)

    # ------------------------------------------------------------------ geometry
    @property
    def face_normals(self) -> np.ndarray:
        """(F, 3) unit outward face normals in the object frame."""
        v = self.vertices[self.faces]
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        return n / np.where(norm > 0, norm, 1.0)

    @property
    def has_color(self) -> bool:
        return self.texture is not None or self.vertex_colors is not None

    def diameter(self) -> float:
        """Largest distance between two vertices (metres), as BOP's ``diameter``."""
        from scipy.spatial import ConvexHull

        pts = self.vertices
        try:
            pts = pts[ConvexHull(pts).vertices]
        except Exception:  # degenerate (flat) meshes: use all vertices
            pass
        if len(pts) > 4000:
            pts = pts[:: int(np.ceil(len(pts) / 4000))]
        d2 = ((pts[:, None, :] - pts[None, :, :]) ** 2).sum(-1)
        return float(np.sqrt(d2.max()))

    # ------------------------------------------------------------------ colour
    def _mipmaps(self) -> list[np.ndarray]:
        if self._mip is None:
            levels = [self.texture.astype(np.float32)]
            while min(levels[-1].shape[:2]) > 8:
                levels.append(cv2.pyrDown(levels[-1]))
            self._mip = levels
        return self._mip

    def colors_at(
        self, tri: np.ndarray, bary: np.ndarray, footprint_px: np.ndarray | None = None
    ) -> np.ndarray:
        """Surface colour at points given by triangle and barycentric coordinates.

        Parameters
        ----------
        tri
            (N,) int triangle indices.
        bary
            (N, 2) barycentric coordinates ``(b1, b2)`` (Open3D's ``primitive_uvs``): the point is
            ``(1-b1-b2) v0 + b1 v1 + b2 v2``.
        footprint_px
            (N,) optional size in texels of one image pixel on the texture; selects the mip level
            (trilinear filtering) so that far surfaces do not alias.

        Returns
        -------
        (N, 3) float32 RGB in [0, 255].
        """
        tri = np.asarray(tri, dtype=np.int64)
        b = np.asarray(bary, dtype=np.float64)
        w = np.stack([1.0 - b[:, 0] - b[:, 1], b[:, 0], b[:, 1]], axis=1)  # (N,3)
        idx = self.faces[tri]  # (N,3)
        if self.texture is not None:
            uv = (self.uv[idx] * w[:, :, None]).sum(1)
            h, wd = self.texture.shape[:2]
            x = uv[:, 0] * wd - 0.5
            y = (1.0 - uv[:, 1]) * h - 0.5
            levels = self._mipmaps()
            if footprint_px is None:
                lod = np.zeros(len(tri))
            else:
                lod = np.clip(np.log2(np.maximum(footprint_px, 1e-6)), 0, len(levels) - 1)
            out = np.zeros((len(tri), 3), np.float32)
            lo = np.floor(lod).astype(int)
            frac = (lod - lo).astype(np.float32)
            for lev in np.unique(np.concatenate([lo, np.minimum(lo + 1, len(levels) - 1)])):
                sel_lo = lo == lev
                sel_hi = (np.minimum(lo + 1, len(levels) - 1) == lev) & (frac > 0)
                sel = sel_lo | sel_hi
                if not sel.any():
                    continue
                s = 0.5**lev
                img = levels[lev]
                c = bilinear(img, (x[sel] + 0.5) * s - 0.5, (y[sel] + 0.5) * s - 0.5)
                wgt = np.zeros(sel.sum(), np.float32)
                wgt[sel_lo[sel]] += 1.0 - frac[sel][sel_lo[sel]]
                wgt[sel_hi[sel]] += frac[sel][sel_hi[sel]]
                out[sel] += c * wgt[:, None]
            return out
        if self.vertex_colors is not None:
            col = self.vertex_colors[idx].astype(np.float32)  # (N,3,3)
            return (col * w[:, :, None].astype(np.float32)).sum(1)
        return np.full((len(tri), 3), 180.0, np.float32)

    def interpolated_normals(self, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """(N, 3) smooth normals (area-weighted vertex normals, interpolated), object frame."""
        vn = self.vertex_normals()
        b = np.asarray(bary, dtype=np.float64)
        w = np.stack([1.0 - b[:, 0] - b[:, 1], b[:, 0], b[:, 1]], axis=1)
        n = (vn[self.faces[tri]] * w[:, :, None]).sum(1)
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)

    def vertex_normals(self) -> np.ndarray:
        """(V, 3) unit vertex normals: area-weighted mean of adjacent face normals.

        Vertices that share a position but not an index (texture seams, box corners) are not
        welded, so a box keeps sharp normals.
        """
        v = self.vertices[self.faces]
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])  # area-weighted
        vn = np.zeros_like(self.vertices)
        for k in range(3):
            np.add.at(vn, self.faces[:, k], n)
        return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)


def bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Sample (H, W, C) float32 ``img`` bilinearly at (N,) pixel coordinates; (N, C) result."""
    n = len(x)
    cols = 1024
    rows = max(1, -(-n // cols))
    mx = np.zeros(rows * cols, np.float32)
    my = np.zeros(rows * cols, np.float32)
    mx[:n], my[:n] = x, y
    c = cv2.remap(
        img, mx.reshape(rows, cols), my.reshape(rows, cols), cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REFLECT,
    )  # fmt: skip
    return c.reshape(rows * cols, -1)[:n]


# ---------------------------------------------------------------------- file I/O
def save_ply_mm(mesh: TexturedMesh, path: str | Path, texture_name: str | None = None) -> None:
    """Write ``mesh`` as a binary little-endian PLY in millimetres (BOP layout).

    With a texture, the image is written beside the PLY as ``texture_name`` (default: the PLY's
    stem + ``.png``) and named in a ``comment TextureFile`` header line; per-vertex
    ``texture_u, texture_v`` are stored. Otherwise per-vertex colours (if any) are stored.
    The output is byte-for-byte deterministic.
    """
    path = Path(path)
    v = (mesh.vertices * MM_PER_M).astype("<f4")
    vn = mesh.vertex_normals().astype("<f4")
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    header = ["ply", "format binary_little_endian 1.0", "comment made by mpgpose, units mm"]
    cols: list[np.ndarray] = [v[:, 0], v[:, 1], v[:, 2], vn[:, 0], vn[:, 1], vn[:, 2]]
    if mesh.texture is not None:
        texture_name = texture_name or (path.stem + ".png")
        header.append(f"comment TextureFile {texture_name}")
        fields += [("texture_u", "<f4"), ("texture_v", "<f4")]
        cols += [mesh.uv[:, 0].astype("<f4"), mesh.uv[:, 1].astype("<f4")]
    elif mesh.vertex_colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
        cols += [mesh.vertex_colors[:, k] for k in range(3)]
    header.append(f"element vertex {len(v)}")
    ply_type = {"<f4": "float", "u1": "uchar"}
    header += [f"property {ply_type[t]} {n}" for n, t in fields]
    header.append(f"element face {len(mesh.faces)}")
    header.append("property list uchar int vertex_indices")
    header.append("end_header")
    vert = np.empty(len(v), dtype=fields)
    for (n, _), c in zip(fields, cols, strict=True):
        vert[n] = c
    face = np.empty(len(mesh.faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"] = 3
    face["i"] = mesh.faces
    buf = io.BytesIO()
    buf.write(("\n".join(header) + "\n").encode("ascii"))
    buf.write(vert.tobytes())
    buf.write(face.tobytes())
    write_bytes_atomic(path, buf.getvalue())
    if mesh.texture is not None:
        write_png(path.parent / texture_name, mesh.texture)


def write_png(path: str | Path, image: np.ndarray, compression: int = 9) -> None:
    """Write an RGB (H,W,3) uint8, grey (H,W) uint8 or uint16 image as PNG, atomically.

    OpenCV's PNG writer adds no time stamps, so the same array gives the same bytes.
    """
    img = image
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ok, data = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, compression])
    if not ok:
        raise InputError("could not encode PNG", file=str(path))
    write_bytes_atomic(path, data.tobytes())


def read_image(path: str | Path, *, unchanged: bool = False) -> np.ndarray:
    """Read an image; colour images come back RGB (H,W,3) uint8, ``unchanged`` keeps depth."""
    path = Path(path)
    flag = cv2.IMREAD_UNCHANGED if unchanged else cv2.IMREAD_COLOR
    img = cv2.imread(str(path), flag)
    if img is None:
        raise InputError("cannot read image (missing or not an image)", file=str(path))
    if img.ndim == 3 and img.shape[2] >= 3:
        img = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2RGB)
    return img


def _texture_file_from_ply_header(path: Path) -> str | None:
    with open(path, "rb") as fh:
        head = fh.read(65536)
    end = head.find(b"end_header")
    for line in head[: end if end >= 0 else None].decode("latin-1").splitlines():
        low = line.lower()
        if low.startswith("comment") and "texturefile" in low:
            return line[low.index("texturefile") + len("texturefile") :].strip()
    return None


def load_mesh(path: str | Path, *, unit: str = "mm", name: str | None = None) -> TexturedMesh:
    """Load a PLY or OBJ mesh with its colour and convert it to metres.

    Parameters
    ----------
    path
        A ``.ply`` (BOP: per-vertex colours, or ``texture_u/texture_v`` + ``comment TextureFile``)
        or ``.obj`` (with ``.mtl`` and ``map_Kd`` texture) file.
    unit
        Length unit of the file: ``"mm"`` (BOP, default) or ``"m"``.
    name
        Name used in messages (default: the file stem).

    Raises
    ------
    InputError
        When the file is missing, unreadable, or has no triangles.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise InputError("mesh file not found", file=str(path))
    scale = {"mm": 1.0 / MM_PER_M, "m": 1.0}.get(unit)
    if scale is None:
        raise InputError(f"unit must be 'mm' or 'm', got {unit!r}", field="unit")
    try:
        with _trimesh_quiet():
            tm = trimesh.load(str(path), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types
        raise InputError(f"cannot read mesh: {exc}", file=str(path)) from exc
    if not isinstance(tm, trimesh.Trimesh) or len(tm.faces) == 0:
        raise InputError("file holds no triangle mesh", file=str(path))
    uv = texture = colors = None
    vis = tm.visual
    if isinstance(vis, trimesh.visual.texture.TextureVisuals) and vis.uv is not None:
        img = getattr(vis.material, "image", None)
        if img is None:
            img = getattr(vis.material, "baseColorTexture", None)
        tex_name = _texture_file_from_ply_header(path) if path.suffix.lower() == ".ply" else None
        if tex_name and not (path.parent / tex_name).is_file():
            img = None  # trimesh put a 2x2 placeholder image in place of the missing file
        elif img is None and tex_name:
            texture = read_image(path.parent / tex_name)
        if img is not None:
            texture = np.asarray(img.convert("RGB"))
        if texture is not None:
            uv = np.asarray(vis.uv, dtype=np.float64)
        else:
            what = f"texture image {tex_name!r}" if tex_name else "its texture image"
            # an unconfigured logger prints the bare message: say "warning" in the text itself
            _log.warning("warning: %s: %s not found; the mesh is loaded without texture",
                         path, what)  # fmt: skip
    if texture is None:
        try:
            cv = vis if vis.kind in ("vertex", "face") and hasattr(vis, "vertex_colors") else None
            if cv is None:
                cv = vis.to_color()
            vc = np.asarray(cv.vertex_colors)
            if vc.ndim == 2 and len(vc) == len(tm.vertices):
                if not np.all(vc[:, :3] == vc[0, :3]):
                    colors = vc[:, :3].astype(np.uint8)
        except Exception:
            colors = None
    return TexturedMesh(
        vertices=np.asarray(tm.vertices, dtype=np.float64) * scale,
        faces=np.asarray(tm.faces, dtype=np.int64),
        uv=uv,
        texture=texture,
        vertex_colors=colors,
        name=name or path.stem,
    )
