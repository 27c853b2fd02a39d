"""Cameras of the frames that the frame stride did not register, for the manifest.

With the frame stride (:attr:`dmpano.motion.config.MotionConfig.stride_frac`) a slow pan
is registered every few frames, and the build (cameras, mosaic, objects) runs on those.
The manifest still lists every input frame ("one entry per input frame, in input
order"): a frame left out gets the camera between its registered neighbours, so a
reader that plays the video back (the low bit-rate coding, the viewer) has a camera for
every frame.

* ``to_prev`` splits the registered pair's motion ``M`` (frame b -> frame a, ``g`` steps
  apart) into ``g`` equal steps ``M^(1/g)`` (the principal matrix root), so that the
  manifest's chain of ``to_prev`` still multiplies out to the registered motion; frame b
  keeps ``M`` itself as ``to_registered``, with ``registered_to`` = a.
* ``rotation``: spherical linear interpolation (:class:`scipy.spatial.transform.Slerp`).
* ``to_mosaic``: the two homographies, each normalised to ``[2, 2] = 1``, interpolated
  linearly (they differ by a few pixels of pan over a gap).
* ``exposure`` and ``zoom_scale``: geometric interpolation.

An interpolated frame never enters the panorama (``in_panorama`` false, ``status``
"interpolated").
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
from scipy.spatial.transform import Rotation, Slerp

from dmpano.bundle.manifest import INTERPOLATED
from dmpano.geometry import Similarity


def _root(m: np.ndarray, g: int) -> np.ndarray:
    """The ``g``-th root of a 3x3 pixel motion: ``r`` with ``r^g = m``.

    A similarity ``[s R(a), t]`` (what registration gives) has the closed form
    ``[s^(1/g) R(a/g), c]`` with ``(I + B + ... + B^(g-1)) c = t``; anything else goes
    through the principal matrix root (:func:`scipy.linalg.fractional_matrix_power`,
    about a millisecond a call).
    """
    m = m / m[2, 2]
    a = m[:2, :2]
    similar = not m[2, :2].any() and np.allclose([a[0, 0], a[0, 1]], [a[1, 1], -a[1, 0]])
    if not similar:
        r = np.real(scipy.linalg.fractional_matrix_power(m, 1.0 / g))
        return r / r[2, 2]
    scale, angle = math.hypot(a[0, 0], a[1, 0]), math.atan2(a[1, 0], a[0, 0])
    k, c, sn = scale ** (1.0 / g), math.cos(angle / g), math.sin(angle / g)
    b = k * np.array([[c, -sn], [sn, c]])
    powers = np.eye(2)
    total = np.zeros((2, 2))
    for _ in range(g):
        total += powers
        powers = powers @ b
    out = np.eye(3)
    out[:2, :2] = b
    out[:2, 2] = np.linalg.solve(total, m[:2, 2])
    return out


def _mat(m: np.ndarray) -> list[list[float]]:
    return [[float(x) for x in row] for row in m]


def frames_between(
    entries: list[dict], skipped: list[tuple[int, ...]], width: int, height: int
) -> list[dict]:
    """The manifest's frames with the frames the stride skipped put back in.

    Parameters
    ----------
    entries : list of dict
        The registered frames' manifest entries, in order (``index``, ``to_prev`` to the
        entry before, ``to_mosaic``, optional ``rotation``, ``exposure``, ``zoom_scale``).
    skipped : list of tuple of int
        For each entry, the input frame indices between the entry before it and it that
        were not registered (empty for the first and for consecutive frames).
    width, height : int
        Frame size (px), for the interpolated motions' parameters.

    Returns
    -------
    list of dict
        Every frame in input order; the registered ones after a gap get ``to_prev`` (to
        the interpolated frame before them), ``registered_to`` and ``to_registered``.
    """
    out: list[dict] = []
    # the motion document's own record of a stride ("skipped") is said by the entries here
    entries = [{key: v for key, v in e.items() if key != "skipped"} for e in entries]
    for k, (entry, gap) in enumerate(zip(entries, skipped, strict=True)):
        if k == 0 or not gap:
            out.append(entry)
            continue
        a, b = entries[k - 1], entry
        g = len(gap) + 1
        measured = np.asarray(b["to_prev"], np.float64)
        step = _root(measured, g)
        params = Similarity.from_pixel_matrix(step, width, height)
        tu, tv, alpha, s = params.as_tuple()
        span = float(b["index"] - a["index"])
        fracs = [(i - a["index"]) / span for i in gap]
        pa, pb = (None if e["to_mosaic"] is None else np.asarray(e["to_mosaic"]) for e in (a, b))
        rot = None
        if "rotation" in a and "rotation" in b:
            rot = Slerp([0.0, 1.0], Rotation.from_matrix([a["rotation"], b["rotation"]]))
        for i, f in zip(gap, fracs, strict=True):
            frame = {
                "index": int(i),
                "to_prev": _mat(step),
                "params": {"tu": tu, "tv": tv, "alpha": alpha, "s": s},
                "confidence": 0.0,
                "residual_sad": 0.0,
                "corrected": False,
                "status": INTERPOLATED,
                "reason": f"frame stride: camera between frames {a['index']} and {b['index']}",
                "to_mosaic": None
                if pa is None or pb is None
                else _mat((1 - f) * pa / pa[2, 2] + f * pb / pb[2, 2]),
                "in_panorama": False,
            }
            if rot is not None:
                frame["rotation"] = _mat(rot([f]).as_matrix()[0])
            for key in ("exposure", "zoom_scale"):
                if key in a or key in b:
                    va, vb = float(a.get(key, 1.0)), float(b.get(key, 1.0))
                    frame[key] = va ** (1 - f) * vb**f
            out.append(frame)
        out.append(
            {
                **b,
                "to_prev": _mat(step),
                "registered_to": a["index"],
                "to_registered": _mat(measured),
            }
        )
    return out
