"""Numbered debug images of the motion stage (``--debug DIR``).

For each written pair ``NNNNN``: ``NNNNN_1_pair.jpg`` (reference | current),
``NNNNN_2_flow.jpg`` (block motion vectors over the reference, inliers green, rejected
red), ``NNNNN_3_diff_initial.jpg`` and ``NNNNN_4_diff_final.jpg`` (absolute difference of
the reference and the warped current frame after the initial match and after refinement).
Pairs are written every ``EVERY`` frames and whenever a pair failed or was corrected.

The drawing functions (:func:`draw_block_vectors`, :func:`diff_image`,
:func:`initial_motion`) are shared with the build report (:mod:`dmpano.report`).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from dmpano.geometry import centring
from dmpano.io.image import imwrite
from dmpano.motion.result import PairResult

EVERY = 10


def to_bgr(img: np.ndarray) -> np.ndarray:
    """A 3-channel BGR view of a grey (H, W) or BGR (H, W, 3) uint8 image."""
    return img if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)


def diff_image(ref: np.ndarray, cur: np.ndarray, m_pix: np.ndarray) -> np.ndarray:
    """|reference - current warped onto it|, times 3 (BGR uint8, the reference's size).

    ``m_pix`` (3, 3) maps current-frame pixels to reference pixels.
    """
    h, w = ref.shape[:2]
    warped = cv2.warpAffine(cur, np.asarray(m_pix, np.float64)[:2], (w, h), flags=cv2.INTER_LINEAR)
    d = cv2.absdiff(to_bgr(ref), to_bgr(warped))
    return cv2.convertScaleAbs(d, alpha=3.0)


def initial_motion(result: PairResult, width: int, height: int) -> np.ndarray | None:
    """Pixel motion (3, 3) of the initial block match before refinement, or None."""
    initial = result.diagnostics.get("initial", {}).get("theta")
    return None if initial is None else initial.pixel_matrix(width, height)


def draw_block_vectors(
    image: np.ndarray,
    result: PairResult,
    frame_size: tuple[int, int] | None = None,
    thickness: int = 1,
) -> np.ndarray:
    """The block motion vectors of ``result`` drawn over a copy of ``image`` (BGR).

    ``image`` is the reference frame, possibly resized from its original ``frame_size``
    (width, height; default: ``image``'s own), vector positions and lengths scaled alike.
    The initial match's vectors are drawn (else the last re-match's): green where the
    robust fit kept the block, red where it rejected it.
    Nothing is drawn when the pair has no block matches (e.g. low texture).
    """
    out = to_bgr(image).copy()
    d = result.diagnostics
    if "centres" not in d:
        return out
    w0, h0 = frame_size or (out.shape[1], out.shape[0])
    scale = out.shape[1] / w0
    c = d["centres"] - centring(w0, h0)[:2, 2]
    last = d["cycles"][-1] if d.get("cycles") else d.get("initial")
    first = d.get("initial") or last
    if first is None:
        return out
    for (x, y), (dx, dy), wt in zip(c, first["disp"], first["weights"], strict=True):
        colour = (0, 200, 0) if wt > 0.05 else (0, 0, 255)
        p0 = (round(float(x) * scale), round(float(y) * scale))
        p1 = (round(float(x + dx) * scale), round(float(y + dy) * scale))
        cv2.arrowedLine(out, p0, p1, colour, thickness, tipLength=0.3)
    return out


def write_pair_debug(
    out: Path, index: int, ref: np.ndarray, cur: np.ndarray, result: PairResult
) -> None:
    """Write the debug images of one pair (see the module docstring)."""
    if index % EVERY and result.ok and not result.corrected:
        return
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"{index:05d}"
    ref, cur = to_bgr(ref), to_bgr(cur)
    # dmpano's imwrite takes any folder name (cv2.imwrite crashes on non-UTF-8 ones)
    imwrite(out / f"{stem}_1_pair.jpg", np.hstack([ref, cur]))
    h, w = ref.shape[:2]
    initial = initial_motion(result, w, h)
    if initial is not None:
        imwrite(out / f"{stem}_3_diff_initial.jpg", diff_image(ref, cur, initial))
    imwrite(out / f"{stem}_2_flow.jpg", draw_block_vectors(ref, result))
    imwrite(out / f"{stem}_4_diff_final.jpg", diff_image(ref, cur, result.to_prev))
