"""Sharp straight edges of a mesh, their length classes and symmetry orbits.

An edge feature (DESIGN.md section 8) is a 3-D line segment; a detected edge is ambiguous in
direction and in which model edge it is, within its length class. This module extracts, from the
mesh geometry alone:

* sharp mesh edges: shared by two faces whose normals differ by more than ``min_dihedral_deg``;
* straight segments: chains of collinear sharp mesh edges with the same two face normals, merged,
  and kept when at least ``min_length`` (m) long;
* length classes: segments sorted by length, a new class starting where the length grows by more
  than ``class_rel_gap`` (relative); names ``short``/``long`` for two classes, ``short``/
  ``medium``/``long`` for three, ``class<k>`` otherwise;
* symmetry classes: segments that the model's discrete symmetries map onto each other.

File format ``mpgpose.edges/1`` (``edges.json``): ``format``, ``length_unit`` (``"m"``),
``params``, ``length_classes`` (``[{"id", "name", "mean_length", "count"}]``) and ``edges``:
``[{"id", "p0", "p1", "length", "normal_a", "normal_b", "dihedral_deg", "length_class",
"sym_class"}]`` (points in the object frame, normals outward unit vectors of the two faces).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.atomic import write_text_atomic
from ..io.jsonfile import read_json
from .mesh import TexturedMesh

FORMAT = "mpgpose.edges/1"


@dataclass
class EdgeFeatures:
    """Straight sharp edges of a model (object frame, metres), struct of arrays (E edges).

    Attributes: ``p0``, ``p1`` (E,3) end points; ``normal_a``, ``normal_b`` (E,3) adjacent face
    normals; ``dihedral_deg`` (E,); ``length_class`` (E,) int; ``sym_class`` (E,) int;
    ``class_names`` list of names per length class; ``params`` extraction parameters.
    """

    p0: np.ndarray
    p1: np.ndarray
    normal_a: np.ndarray
    normal_b: np.ndarray
    dihedral_deg: np.ndarray
    length_class: np.ndarray
    sym_class: np.ndarray
    class_names: list[str] = field(default_factory=list)
    params: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.p0)

    @property
    def lengths(self) -> np.ndarray:
        """(E,) segment lengths (m)."""
        return np.linalg.norm(self.p1 - self.p0, axis=1)

    @property
    def directions(self) -> np.ndarray:
        """(E, 3) unit directions p0 -> p1 (the sign is arbitrary: edges are undirected)."""
        return (self.p1 - self.p0) / np.maximum(self.lengths[:, None], 1e-12)


def _uf_find(parent: np.ndarray, a: int) -> int:
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


def _uf_union(parent: np.ndarray, i: int, j: int) -> None:
    """Join the sets of ``i`` and ``j``; the smaller root index stays the root (order-stable)."""
    a, b = _uf_find(parent, i), _uf_find(parent, j)
    if a != b:
        parent[max(a, b)] = min(a, b)


def _welded_faces(mesh: TexturedMesh, weld_tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weld coincident vertices and drop degenerate faces.

    Texture seams duplicate vertices; two vertices whose coordinates round to the same multiple of
    ``weld_tol`` become one, so that faces on both sides of a seam share an edge.

    Parameters
    ----------
    mesh
        Mesh in the object frame (metres), ``vertices`` (V, 3), ``faces`` (F, 3).
    weld_tol
        Weld grid step (m).

    Returns
    -------
    pos : (W, 3) float
        Welded vertex positions (object frame, m); W <= V.
    faces : (G, 3) int
        Faces indexing ``pos``, zero-area faces (cross product norm <= 1e-14 m^2) dropped.
    normals : (G, 3) float
        Outward unit normals of those faces (``mesh.face_normals`` rows kept).
    """
    key = np.rint(mesh.vertices / weld_tol).astype(np.int64)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    pos = np.zeros((inv.max() + 1, 3))
    pos[inv] = mesh.vertices
    F = inv[mesh.faces]
    fn = mesh.face_normals
    good = np.linalg.norm(np.cross(pos[F[:, 1]] - pos[F[:, 0]], pos[F[:, 2]] - pos[F[:, 0]]),
                          axis=1) > 1e-14  # fmt: skip
    return pos, F[good], fn[good]


def _sharp_edges(
    faces: np.ndarray, normals: np.ndarray, min_dihedral_deg: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Manifold mesh edges whose two faces' normals differ by more than ``min_dihedral_deg``.

    Only edges shared by exactly two faces count (an edge of three or more faces is not a crease
    of a closed surface and is skipped).

    Parameters
    ----------
    faces : (G, 3) int
        Welded faces (see :func:`_welded_faces`).
    normals : (G, 3) float
        Their outward unit normals (object frame).
    min_dihedral_deg
        Threshold on the angle between the two normals (degrees).

    Returns
    -------
    ends : (S, 2) int
        Vertex indices of each sharp edge, smaller index first, sorted lexicographically.
    normal_a, normal_b : (S, 3) float
        The two face normals, in a canonical order per edge (so that collinear pieces of one
        straight edge compare equal).
    dihedral_deg : (S,) float
        Angle between the two normals (degrees), in ``(min_dihedral_deg, 180]``.
    """
    F, fn = faces, normals
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    fi = np.tile(np.arange(len(F)), 3)
    e_sorted = np.sort(e, axis=1)
    order = np.lexsort((e_sorted[:, 1], e_sorted[:, 0]))
    es, fis = e_sorted[order], fi[order]
    same = np.all(es[1:] == es[:-1], axis=1)
    # manifold pairs: entries i, i+1 equal and not part of a run longer than 2
    start = np.nonzero(same)[0]
    run_ok = np.ones(len(start), bool)
    if len(start):
        run_ok &= ~np.isin(start - 1, start) & ~np.isin(start + 1, start)
    start = start[run_ok]
    ea, fa, fb = es[start], fis[start], fis[start + 1]
    cosd = np.clip((fn[fa] * fn[fb]).sum(1), -1, 1)
    dih = np.degrees(np.arccos(cosd))
    sharp = dih > min_dihedral_deg
    ea, fa, fb, dih = ea[sharp], fa[sharp], fb[sharp], dih[sharp]
    na, nb = fn[fa], fn[fb]
    # canonical normal order per edge (so that chains compare equal)
    key_a = na @ np.array([1.0, 1e3, 1e6])
    key_b = nb @ np.array([1.0, 1e3, 1e6])
    swap = key_a > key_b
    na, nb = np.where(swap[:, None], nb, na), np.where(swap[:, None], na, nb)
    return ea, na, nb, dih


def _collinear_chains(
    pos: np.ndarray, ends: np.ndarray, normal_a: np.ndarray, normal_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Group sharp edges into straight chains.

    Two sharp edges that meet at a vertex join one chain when they are collinear
    (``|cos| > 0.9995`` between directions, about 1.8 deg) and have the same two face normals
    (``cos > 0.999`` each, about 2.6 deg); chains are the connected components of that relation.

    Parameters
    ----------
    pos : (W, 3) float
        Welded vertex positions (object frame, m).
    ends : (S, 2) int
        Sharp edges as vertex index pairs (see :func:`_sharp_edges`).
    normal_a, normal_b : (S, 3) float
        Their face normals in canonical order.

    Returns
    -------
    roots : (S,) int64
        Chain label per edge: the smallest edge index of its chain.
    directions : (S, 3) float
        Unit direction of each edge, ``ends[:, 0]`` to ``ends[:, 1]`` (object frame).
    """
    ea, na, nb = ends, normal_a, normal_b
    d = pos[ea[:, 1]] - pos[ea[:, 0]]
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-15)
    n_e = len(ea)
    parent = np.arange(n_e)
    by_vertex: dict[int, list[int]] = {}
    for i, (a, b) in enumerate(ea):
        by_vertex.setdefault(int(a), []).append(i)
        by_vertex.setdefault(int(b), []).append(i)
    for v in sorted(by_vertex):
        lst = by_vertex[v]
        for ii in range(len(lst)):
            for jj in range(ii + 1, len(lst)):
                i, j = lst[ii], lst[jj]
                if (
                    abs(d[i] @ d[j]) > 0.9995
                    and (na[i] @ na[j]) > 0.999
                    and (nb[i] @ nb[j]) > 0.999
                ):
                    _uf_union(parent, i, j)
    roots = np.array([_uf_find(parent, i) for i in range(n_e)], np.int64)
    return roots, d


def _chain_segments(
    pos: np.ndarray,
    ends: np.ndarray,
    directions: np.ndarray,
    normal_a: np.ndarray,
    normal_b: np.ndarray,
    dihedral_deg: np.ndarray,
    roots: np.ndarray,
    min_length: float,
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]]:
    """Merge each chain into one segment, keep the long ones, in a deterministic order.

    A chain's segment runs between its two extreme vertices along the direction of its first
    edge; its end points are ordered so that ``p0 < p1`` lexicographically (rounded to 1e-9 m).

    Parameters
    ----------
    pos : (W, 3) float
        Welded vertex positions (object frame, m).
    ends, directions, normal_a, normal_b, dihedral_deg
        Per sharp edge (S rows), as returned by :func:`_sharp_edges` and
        :func:`_collinear_chains`.
    roots : (S,) int
        Chain label per edge.
    min_length
        Shortest kept segment (m).

    Returns
    -------
    list of ``(p0, p1, normal_a, normal_b, dihedral_deg)``
        ``p0``, ``p1`` (3,) end points (m), the normals (3,) of the chain's first edge and the
        mean dihedral angle (degrees); sorted by decreasing length, then by ``p0``, ``p1``.
    """
    ea, d, na, nb, dih = ends, directions, normal_a, normal_b, dihedral_deg
    segs = []
    for r in np.unique(roots):
        m = np.nonzero(roots == r)[0]
        pts = pos[ea[m].reshape(-1)]
        dr = d[m[0]]
        s = (pts - pts[0]) @ dr
        p0, p1 = pts[np.argmin(s)], pts[np.argmax(s)]
        if np.linalg.norm(p1 - p0) >= min_length:
            if tuple(np.round(p1, 9)) < tuple(np.round(p0, 9)):
                p0, p1 = p1, p0
            segs.append((p0, p1, na[m[0]], nb[m[0]], float(np.mean(dih[m]))))
    segs.sort(key=lambda s: (-np.linalg.norm(s[1] - s[0]), *np.round(s[0], 9), *np.round(s[1], 9)))
    return segs


def _length_classes(lengths: np.ndarray, class_rel_gap: float) -> tuple[np.ndarray, list[str]]:
    """Cluster segment lengths into classes split at relative gaps.

    Parameters
    ----------
    lengths : (E,) float
        Segment lengths (m), E >= 1.
    class_rel_gap
        A new class starts where the sorted lengths grow by more than this fraction.

    Returns
    -------
    length_class : (E,) int64
        Class per segment, 0 for the shortest class.
    names : list of str
        One name per class: ``single``; ``short``/``long``; ``short``/``medium``/``long``;
        ``class<k>`` for four or more.
    """
    L = lengths
    E = len(L)
    o = np.argsort(L, kind="stable")
    cls = np.zeros(E, np.int64)
    c = 0
    for a, b in zip(o[:-1], o[1:], strict=True):
        if L[b] > L[a] * (1 + class_rel_gap):
            c += 1
        cls[b] = c
    n_cls = c + 1
    names = {2: ["short", "long"], 3: ["short", "medium", "long"]}.get(
        n_cls, ["single"] if n_cls == 1 else [f"class{k}" for k in range(n_cls)]
    )
    return cls, names


def _symmetry_orbits(
    p0: np.ndarray, p1: np.ndarray, symmetries: list[np.ndarray] | None
) -> np.ndarray:
    """Label segments that the model's discrete symmetries map onto each other.

    Segment ``j`` is an image of segment ``i`` under ``T`` when the summed end-point distance
    between ``T(i)`` and ``j``, either way round (edges are undirected), is below
    ``2 * tol`` with ``tol = max(1 mm, 2 % of the shortest segment)``; orbits are the connected
    components of that relation over all given symmetries.

    Parameters
    ----------
    p0, p1 : (E, 3) float
        Segment end points (object frame, m), E >= 1.
    symmetries
        (4, 4) transforms ``T_obj_obj`` (object frame, translation in m); None or empty: no
        symmetry, every segment its own orbit.

    Returns
    -------
    (E,) int64
        Orbit label per segment, 0..n_orbits-1, numbered in order of the orbit's first segment.
    """
    P0, P1 = p0, p1
    E = len(P0)
    L = np.linalg.norm(P1 - P0, axis=1)
    parent = np.arange(E)
    tol = max(1e-3, 0.02 * float(L.min()))
    for T in symmetries or []:
        T = np.asarray(T, float)
        q0 = P0 @ T[:3, :3].T + T[:3, 3]
        q1 = P1 @ T[:3, :3].T + T[:3, 3]
        for i in range(E):
            dd = np.minimum(
                np.linalg.norm(P0 - q0[i], axis=1) + np.linalg.norm(P1 - q1[i], axis=1),
                np.linalg.norm(P0 - q1[i], axis=1) + np.linalg.norm(P1 - q0[i], axis=1),
            )
            for j in np.nonzero(dd < 2 * tol)[0]:
                _uf_union(parent, i, int(j))
    roots = np.array([_uf_find(parent, i) for i in range(E)])
    _, sym = np.unique(roots, return_inverse=True)
    return sym.astype(np.int64)


def extract_edges(
    mesh: TexturedMesh,
    symmetries: list[np.ndarray] | None = None,
    *,
    min_dihedral_deg: float = 30.0,
    min_length: float = 0.01,
    class_rel_gap: float = 0.15,
    weld_tol: float = 1e-6,
) -> EdgeFeatures:
    """Extract straight sharp edges (see module docstring for the definitions).

    Parameters
    ----------
    mesh
        Model mesh in the object frame (metres).
    symmetries
        Discrete symmetries as (4, 4) object-frame transforms (translation in m), or None.
    min_dihedral_deg
        A mesh edge is sharp when its two face normals differ by more than this (degrees).
    min_length
        Shortest kept straight segment (m).
    class_rel_gap
        Relative length gap that starts a new length class.
    weld_tol
        Vertices closer than this grid step (m) are welded first (texture seams).

    Returns
    -------
    EdgeFeatures
        E segments (object frame, m), sorted by decreasing length; empty (E = 0) when none.
    """
    params = {"min_dihedral_deg": min_dihedral_deg, "min_length": min_length,
              "class_rel_gap": class_rel_gap}  # fmt: skip
    pos, F, fn = _welded_faces(mesh, weld_tol)
    ea, na, nb, dih = _sharp_edges(F, fn, min_dihedral_deg)
    roots, d = _collinear_chains(pos, ea, na, nb)
    segs = _chain_segments(pos, ea, d, na, nb, dih, roots, min_length)
    if not segs:
        z3 = np.zeros((0, 3))
        zi = np.zeros(0, np.int64)
        return EdgeFeatures(z3, z3, z3, z3, np.zeros(0), zi, zi, [], params)
    P0 = np.array([s[0] for s in segs])
    P1 = np.array([s[1] for s in segs])
    NA = np.array([s[2] for s in segs])
    NB = np.array([s[3] for s in segs])
    DH = np.array([s[4] for s in segs])
    cls, names = _length_classes(np.linalg.norm(P1 - P0, axis=1), class_rel_gap)
    sym = _symmetry_orbits(P0, P1, symmetries)
    return EdgeFeatures(P0, P1, NA, NB, DH, cls, sym, names, params)


def save_edges(path: str | Path, edges: EdgeFeatures) -> None:
    """Write ``edges.json`` (format ``mpgpose.edges/1``), deterministic."""

    def v(a):
        return [float(x) + 0.0 for x in a]

    L = edges.lengths
    doc = {
        "format": FORMAT,
        "length_unit": "m",
        "params": edges.params,
        "length_classes": [
            {
                "id": k,
                "name": edges.class_names[k],
                "mean_length": float(L[edges.length_class == k].mean()),
                "count": int((edges.length_class == k).sum()),
            }  # fmt: skip
            for k in range(len(edges.class_names))
        ],
        "edges": [
            {
                "id": i,
                "p0": v(edges.p0[i]),
                "p1": v(edges.p1[i]),
                "length": float(L[i]),
                "normal_a": v(edges.normal_a[i]),
                "normal_b": v(edges.normal_b[i]),
                "dihedral_deg": float(edges.dihedral_deg[i]),
                "length_class": int(edges.length_class[i]),
                "sym_class": int(edges.sym_class[i]),
            }  # fmt: skip
            for i in range(len(edges))
        ],
    }
    write_text_atomic(path, json.dumps(doc, indent=1) + "\n")


def load_edges(path: str | Path) -> EdgeFeatures:
    """Load and validate ``edges.json``; raise InputError naming the bad field."""
    path = Path(path)
    doc = read_json(path, missing="edge file not found (run `mpgpose teach`)")
    if not isinstance(doc, dict):
        raise InputError("expected a JSON object at top level", file=str(path))
    if doc.get("format") != FORMAT:
        raise InputError(f"expected format {FORMAT!r}", file=str(path), field="format")
    names = [c["name"] for c in doc.get("length_classes", [])]
    rows = doc.get("edges")
    if not isinstance(rows, list):
        raise InputError("missing list", file=str(path), field="edges")
    cols: dict[str, list] = {k: [] for k in ("p0", "p1", "normal_a", "normal_b")}
    scal: dict[str, list] = {k: [] for k in ("dihedral_deg", "length_class", "sym_class")}
    for i, r in enumerate(rows):
        for k in cols:
            a = np.asarray(r.get(k), dtype=float) if r.get(k) is not None else None
            if a is None or a.shape != (3,) or not np.all(np.isfinite(a)):
                raise InputError(
                    "expected 3 finite numbers", file=str(path), field=f"edges[{i}].{k}"
                )
            cols[k].append(a)
        for k in scal:
            if k not in r:
                raise InputError("missing field", file=str(path), field=f"edges[{i}].{k}")
            scal[k].append(r[k])
        if not 0 <= int(r["length_class"]) < max(len(names), 1):
            raise InputError("unknown class", file=str(path), field=f"edges[{i}].length_class")

    def arr(k):
        return np.array(cols[k], float).reshape(-1, 3)

    return EdgeFeatures(
        arr("p0"), arr("p1"), arr("normal_a"), arr("normal_b"),
        np.array(scal["dihedral_deg"], float), np.array(scal["length_class"], np.int64),
        np.array(scal["sym_class"], np.int64), names, doc.get("params", {}),
    )  # fmt: skip
