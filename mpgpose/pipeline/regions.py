"""Evidence regions of objects in a frame: BOP detections and ground-truth boxes -> pixel masks.

A region tells the estimator where in the image an object may be (``Frame.regions[obj_id]``,
an ``(H, W)`` bool mask); objects without a region use the whole frame.

Detections file (BOP 2019+ "default detections" format, https://bop.felk.cvut.cz/)::

    [{"scene_id": 1, "image_id": 3, "category_id": 2, "score": 0.93,
      "bbox": [x, y, w, h],                       # pixels, top-left corner + size
      "segmentation": {"size": [H, W], "counts": "..."} | [[x1, y1, x2, y2, ...], ...],
      "time": 0.1}, ...]

``category_id`` is the BOP object id. ``segmentation`` is optional: a COCO run-length encoding
(compressed string or uncompressed list of counts, column-major) or a list of polygons; without it
the box is used. Several detections of one object in one image are united.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.jsonfile import read_json


@dataclass(frozen=True)
class Detection:
    """One detection: object ``obj_id`` in image ``(scene_id, im_id)``.

    Attributes
    ----------
    scene_id, im_id, obj_id : int
        BOP ids (``obj_id`` is the file's ``category_id``).
    bbox : tuple of 4 float
        ``(x, y, w, h)`` in pixels.
    score : float
    segmentation : dict, list or None
        COCO RLE dict or polygon list, as in the file.
    """

    scene_id: int
    im_id: int
    obj_id: int
    bbox: tuple
    score: float
    segmentation: object = None


def read_detections(path: str | Path) -> list[Detection]:
    """Read a BOP detections JSON file (a list of detection objects).

    Raises
    ------
    InputError
        Missing file, invalid JSON, not a list, missing or malformed fields (the field is named
        as ``[i].key``).
    """
    path = Path(path)
    data = read_json(path, missing="detections file not found")
    if not isinstance(data, list):
        raise InputError("expected a JSON list of detections", file=str(path))
    out = []
    for i, d in enumerate(data):
        if not isinstance(d, dict):
            raise InputError("expected an object", file=str(path), field=f"[{i}]")
        for key in ("scene_id", "image_id", "category_id", "bbox"):
            if key not in d:
                raise InputError(f"missing {key}", file=str(path), field=f"[{i}].{key}")
        try:
            ids = [int(d[k]) for k in ("scene_id", "image_id", "category_id")]
            bbox = tuple(float(v) for v in d["bbox"])
            score = float(d.get("score", 1.0))
        except (TypeError, ValueError):
            raise InputError("ids, bbox and score must be numbers", file=str(path),
                             field=f"[{i}]") from None  # fmt: skip
        if len(bbox) != 4 or not np.all(np.isfinite(bbox)) or bbox[2] < 0 or bbox[3] < 0:
            raise InputError("bbox must be [x, y, w, h] with w, h >= 0", file=str(path),
                             field=f"[{i}].bbox")  # fmt: skip
        seg = d.get("segmentation")
        if seg is not None and not isinstance(seg, dict | list):
            raise InputError("segmentation must be an RLE object or a list of polygons",
                             file=str(path), field=f"[{i}].segmentation")  # fmt: skip
        out.append(Detection(ids[0], ids[1], ids[2], bbox, score, seg))
    return out


# ---------------------------------------------------------------------- masks
def box_mask(bbox, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool mask of the pixels whose centres lie in ``bbox = (x, y, w, h)``."""
    H, W = shape
    x, y, w, h = (float(v) for v in bbox)
    m = np.zeros((H, W), bool)
    x0, y0 = max(int(np.ceil(x - 0.5)), 0), max(int(np.ceil(y - 0.5)), 0)
    x1, y1 = min(int(np.ceil(x + w - 0.5)), W), min(int(np.ceil(y + h - 0.5)), H)
    if x1 > x0 and y1 > y0:
        m[y0:y1, x0:x1] = True
    return m


def _rle_string_counts(s: str) -> list[int]:
    """Decode COCO's compressed RLE string (pycocotools ``rleFrString``) into run lengths."""
    counts: list[int] = []
    p = 0
    while p < len(s):
        x, k, more = 0, 0, True
        while more:
            c = ord(s[p]) - 48
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            p += 1
            k += 1
            if not more and (c & 0x10):
                x |= -1 << (5 * k)
        if len(counts) > 2:
            x += counts[-2]
        counts.append(x)
    return counts


def rle_decode(rle: dict) -> np.ndarray:
    """(H, W) bool mask of a COCO run-length encoding ``{"size": [H, W], "counts": ...}``.

    ``counts`` alternates runs of 0 and 1 (starting with 0) over the pixels in column-major
    order; it is either a list of integers or COCO's compressed string.
    """
    try:
        H, W = (int(v) for v in rle["size"])
        counts = rle["counts"]
    except (KeyError, TypeError, ValueError):
        raise InputError("RLE needs size [H, W] and counts", field="segmentation") from None
    if isinstance(counts, bytes):
        counts = counts.decode("ascii")
    runs = _rle_string_counts(counts) if isinstance(counts, str) else [int(c) for c in counts]
    runs = np.asarray(runs, np.int64)
    if np.any(runs < 0) or runs.sum() != H * W:
        raise InputError(f"RLE counts sum to {int(runs.sum())}, expected H*W = {H * W}",
                         field="segmentation.counts")  # fmt: skip
    vals = np.arange(runs.size) % 2 == 1
    flat = np.repeat(vals, runs)
    return flat.reshape(W, H).T.copy()


def polygon_mask(polygons: list, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool mask of COCO polygons ``[[x1, y1, x2, y2, ...], ...]`` (filled, even-odd)."""
    import cv2

    m = np.zeros(shape, np.uint8)
    pts = []
    for poly in polygons:
        a = np.asarray(poly, np.float64).reshape(-1, 2)
        if len(a) >= 3:
            pts.append(np.rint(a).astype(np.int32))
    if pts:
        cv2.fillPoly(m, pts, 1)
    return m.astype(bool)


def detection_mask(det: Detection, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool mask of one detection: its segmentation if given, else its box."""
    seg = det.segmentation
    if isinstance(seg, dict):
        m = rle_decode(seg)
        if m.shape != tuple(shape):
            raise InputError(f"RLE size {list(m.shape)} differs from the image's {list(shape)}",
                             field="segmentation.size")  # fmt: skip
        return m
    if isinstance(seg, list) and seg:
        return polygon_mask(seg, shape)
    return box_mask(det.bbox, shape)


def regions_from_detections(
    detections: list[Detection], shape: tuple[int, int], min_score: float = 0.0
) -> dict[int, np.ndarray]:
    """``obj_id -> (H, W) bool`` union of the masks of one image's detections (score >= min)."""
    out: dict[int, np.ndarray] = {}
    for d in detections:
        if d.score < min_score:
            continue
        m = detection_mask(d, shape)
        out[d.obj_id] = out[d.obj_id] | m if d.obj_id in out else m
    return out


def regions_from_gt_info(
    gt_obj_ids: list[int], gt_info: list[dict], shape: tuple[int, int]
) -> dict[int, np.ndarray]:
    """``obj_id -> (H, W) bool`` union of the ``bbox_visib`` boxes of an image's GT instances.

    ``gt_obj_ids[j]`` is the object of ``gt_info[j]`` (same order as ``scene_gt.json``);
    instances with an empty visible box (``w`` or ``h`` <= 0) give no region.
    """
    if len(gt_obj_ids) != len(gt_info):
        raise InputError(f"scene_gt has {len(gt_obj_ids)} instances but scene_gt_info "
                         f"{len(gt_info)}", field="bbox_visib")  # fmt: skip
    out: dict[int, np.ndarray] = {}
    for j, (oid, info) in enumerate(zip(gt_obj_ids, gt_info, strict=True)):
        box = info.get("bbox_visib") if isinstance(info, dict) else None
        if box is None or len(box) != 4:
            raise InputError("missing bbox_visib [x, y, w, h]", field=f"[{j}].bbox_visib")
        if box[2] <= 0 or box[3] <= 0:
            continue
        m = box_mask(box, shape)
        out[oid] = out[oid] | m if oid in out else m
    return out
