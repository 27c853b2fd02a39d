"""The objects' part of a bundle: sprites under ``objects/<id>/`` and the manifest section
(the format agreed in ``docs/bundle.md``)."""

from __future__ import annotations

import numpy as np

from dmpano.dynamic.stage import ObjectsResult

DYNAMIC_MOSAIC = "dynamic_mosaic.jpg"


def _floats(a) -> list[float]:
    return [float(x) for x in np.asarray(a, np.float64).ravel()]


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
                    "contour": [_floats(p) for p in o.contour],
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
