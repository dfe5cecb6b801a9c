"""Descriptor matching with Lowe's ratio test, optionally aware of where taught features sit.

Neighbours are found exhaustively (exact) or with OpenCV FLANN's randomized KD-trees
(:class:`FlannIndex`, approximate, several times faster on thousands of taught descriptors).

A taught model can hold several descriptors of one physical point (seen from different angles);
a plain ratio test would then reject exactly the best matches. With ``train_positions`` the
second-best neighbour is the best one lying more than ``same_point_radius`` from the best
neighbour's position.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Matches:
    """Accepted matches: ``query[i]`` <-> ``train[i]``, with L2 distance and ratio (N,) each."""

    query: np.ndarray
    train: np.ndarray
    distance: np.ndarray
    ratio: np.ndarray

    def __len__(self) -> int:
        return len(self.query)


def _sq_dists(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a.astype(np.float64)
    b = b.astype(np.float64)
    d = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T
    return np.maximum(d, 0.0)


class FlannIndex:
    """Approximate k-nearest-neighbour search over fixed train descriptors (OpenCV FLANN,
    randomized KD-trees; Muja & Lowe 2009).

    Built once per descriptor set and reused for every query. FLANN draws the trees from
    OpenCV's global RNG, so two builds in one process differ unless seeded: the build seeds it
    (``cv2.setRNGSeed(seed)``) first, which makes the matches reproducible in any process.
    Pickles without the OpenCV index (rebuilt, identically, on first use).

    Parameters
    ----------
    train_desc : (T, D)
        Train descriptors (already RootSIFT-normalized for :func:`match_sift`).
    trees : int
        Randomized KD-trees.
    checks : int
        Leaves visited per query: more = closer to exact, slower.
    seed : int
        OpenCV RNG seed for the build.
    """

    def __init__(self, train_desc: np.ndarray, trees: int = 4, checks: int = 128, seed: int = 0):
        self.train = np.ascontiguousarray(train_desc, dtype=np.float32)
        self.trees, self.checks, self.seed = int(trees), int(checks), int(seed)
        self._index = None

    def __len__(self) -> int:
        return len(self.train)

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_index": None}

    def knn(self, query_desc: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Indices ``(Q,k)`` and L2 distances ``(Q,k)`` of the ``k`` nearest, nearest first."""
        import cv2

        if self._index is None:
            cv2.setRNGSeed(self.seed)
            self._index = cv2.flann_Index(self.train, {"algorithm": 1, "trees": self.trees})
        q = np.ascontiguousarray(query_desc, dtype=np.float32)
        idx, d2 = self._index.knnSearch(q, k, params={"checks": self.checks})
        return idx.astype(np.int64), np.sqrt(np.maximum(d2.astype(np.float64), 0.0))


def _exact_knn(query_desc: np.ndarray, train_desc: np.ndarray, k: int):
    """Indices and L2 distances ``(Q,k)`` of the ``k`` nearest train descriptors (brute force)."""
    d2 = _sq_dists(query_desc, train_desc)
    nn = np.argpartition(d2, k - 1, axis=1)[:, :k]
    dn = np.take_along_axis(d2, nn, 1)
    o = np.argsort(dn, axis=1, kind="stable")
    return np.take_along_axis(nn, o, 1), np.sqrt(np.take_along_axis(dn, o, 1))


def ratio_match(
    query_desc: np.ndarray,
    train_desc: np.ndarray | FlannIndex,
    ratio: float = 0.8,
    *,
    train_positions: np.ndarray | None = None,
    same_point_radius: float = 0.003,
    train_groups: np.ndarray | None = None,
    k: int = 8,
    chunk: int = 2048,
) -> Matches:
    """Match each query descriptor to its nearest train descriptor, keep those passing the ratio.

    Parameters
    ----------
    query_desc
        (Q, D) descriptors (e.g. from a frame).
    train_desc
        (T, D) descriptors (e.g. taught features), searched exhaustively, or a
        :class:`FlannIndex` over them (approximate neighbours).
    ratio
        Accept when ``d1 < ratio * d2`` (L2 distances).
    train_positions
        Optional (T, 3) positions (object frame, metres) of the train descriptors; when given,
        ``d2`` is the distance to the nearest train descriptor farther than
        ``same_point_radius`` (metres) from the best one (among the ``k`` nearest).
    train_groups
        Optional (T,) symmetry-group labels: neighbours in the best one's group never count as
        the second best (symmetric copies of one feature are one hypothesis set, not rivals).
    """
    Q, T = len(query_desc), len(train_desc)
    empty = Matches(np.zeros(0, int), np.zeros(0, int), np.zeros(0), np.zeros(0))
    if Q == 0 or T < 2:
        return empty
    k = min(k, T)
    qi_all, ti_all, d_all, r_all = [], [], [], []
    for s in range(0, Q, chunk):
        if isinstance(train_desc, FlannIndex):
            nn, dn = train_desc.knn(query_desc[s : s + chunk], k)
        else:
            nn, dn = _exact_knn(query_desc[s : s + chunk], train_desc, k)
        best = nn[:, 0]
        if train_positions is None:
            second = dn[:, 1]
        else:
            P = np.asarray(train_positions, float)
            far = np.linalg.norm(P[nn] - P[best][:, None, :], axis=2) > same_point_radius
            if train_groups is not None:
                g = np.asarray(train_groups)
                far &= g[nn] != g[best][:, None]
            far[:, 0] = False
            has = far.any(1)
            j = np.argmax(far, axis=1)
            second = np.where(has, dn[np.arange(len(nn)), j], np.inf)
        r = dn[:, 0] / np.maximum(second, 1e-12)
        ok = r < ratio
        qi_all.append(np.nonzero(ok)[0] + s)
        ti_all.append(best[ok])
        d_all.append(dn[ok, 0])
        r_all.append(r[ok])
    return Matches(np.concatenate(qi_all), np.concatenate(ti_all), np.concatenate(d_all),
                   np.concatenate(r_all))  # fmt: skip


def match_sift(
    query_desc: np.ndarray,
    taught_desc: np.ndarray | FlannIndex,
    taught_positions: np.ndarray | None = None,
    ratio: float = 0.7,
    same_point_radius: float = 0.003,
    taught_groups: np.ndarray | None = None,
) -> Matches:
    """Match frame SIFT descriptors to taught ones: RootSIFT + position-aware ratio test.

    ``taught_desc``: the raw taught descriptors (exhaustive search) or a :class:`FlannIndex`
    built by :func:`sift_index` (approximate). The default ratio 0.7 is what the acceptance
    test of taught features uses (docs/models.md). ``taught_groups`` (symmetry groups) keeps
    symmetric copies from being each other's rivals.
    """
    from .sift import root_sift

    train = taught_desc if isinstance(taught_desc, FlannIndex) else root_sift(taught_desc)
    return ratio_match(
        root_sift(query_desc), train, ratio,
        train_positions=taught_positions, same_point_radius=same_point_radius,
        train_groups=taught_groups,
    )  # fmt: skip


def sift_index(taught_desc: np.ndarray, trees: int = 4, checks: int = 128) -> FlannIndex:
    """A :class:`FlannIndex` over RootSIFT-normalized taught descriptors, for :func:`match_sift`."""
    from .sift import root_sift

    return FlannIndex(root_sift(taught_desc), trees=trees, checks=checks)
