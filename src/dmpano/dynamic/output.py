"""The objects' part of a bundle: sprites under ``objects/<id>/`` and the manifest section
(the format agreed in ``docs/bundle.md``)."""

from __future__ import annotations

import cv2
import numpy as np

from dmpano.dynamic.stage import ObjectsResult

DYNAMIC_MOSAIC = "dynamic_mosaic.jpg"


#: the manifest's contours: simplified within this many pixels, coordinates to 0.01 px
OUTLINE_TOLERANCE_PX = 0.25


def _floats(a) -> list[float]:
    return [float(x) for x in np.asarray(a, np.float64).ravel()]


def _outline(contour: np.ndarray) -> list[list[float]]:
    """A contour ((N, 2) float, frame pixels) for the manifest: the DP snake's points lie a
    pixel or less apart (322 on a runner of 480x848), so the polygon within
    ``OUTLINE_TOLERANCE_PX`` of it (Douglas-Peucker, ``cv2.approxPolyDP``), at least a
    triangle, rounded to 0.01 px. A build's manifest was 18.6 MB on a clip with 83
    tracks, and writing and checking it took longer than the mosaic."""
    pts = np.asarray(contour, np.float32).reshape(-1, 1, 2)
    simple = cv2.approxPolyDP(pts, OUTLINE_TOLERANCE_PX, True).reshape(-1, 2)
    if len(simple) < 3:
        simple = pts.reshape(-1, 2)
    return [[round(float(x), 2), round(float(y), 2)] for x, y in simple]


def write_objects(writer, result: ObjectsResult, dynamic: np.ndarray | None, quality: int = 92):
    """Write the tracks' sprites and the dynamic mosaic into an open BundleWriter.

    Returns
    -------
    dict
        The manifest's ``objects`` section: ``{"tracks": [...], "dynamic_mosaic": name or
        None}``.
    """
    tracks = []
    for tid, tr in enumerate(result.tracks, start=1):
        entries = []
        for o in tr:
            name = f"objects/{tid}/{o.index:05d}.png"
            dest = writer.path / "objects" / str(tid) / f"{o.index:05d}.png"
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.write_bytes(o.sprite_png)
            entries.append(
                {
                    "index": int(o.index),
                    "contour": _outline(o.contour),
                    "bbox": o.bbox,
                    "sprite": name,
                    "sprite_origin": [float(o.region.x0), float(o.region.y0)],
                    "panorama_xy": _floats(o.panorama_xy),
                    "panorama_bbox": _floats(o.panorama_bbox),
                }
            )
        tracks.append({"id": tid, "frames": entries})
    name = None
    if dynamic is not None and tracks:
        writer.write_image(DYNAMIC_MOSAIC, dynamic, quality=quality)
        name = DYNAMIC_MOSAIC
    return {"tracks": tracks, "dynamic_mosaic": name}
