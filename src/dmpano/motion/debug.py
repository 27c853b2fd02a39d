"""Numbered debug images of the motion stage (``--debug DIR``).

For each written pair ``NNNNN``: ``NNNNN_1_pair.jpg`` (reference | current),
``NNNNN_2_flow.jpg`` (block motion vectors over the reference, inliers green, rejected
red), ``NNNNN_3_diff_initial.jpg`` and ``NNNNN_4_diff_final.jpg`` (absolute difference of
the reference and the warped current frame after the initial match and after refinement).
Pairs are written every ``EVERY`` frames and whenever a pair failed or was corrected.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from dmpano.geometry import centring
from dmpano.motion.result import PairResult

EVERY = 10


def _bgr(img: np.ndarray) -> np.ndarray:
    return img if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)


def _diff(ref: np.ndarray, cur: np.ndarray, m_pix: np.ndarray) -> np.ndarray:
    h, w = ref.shape[:2]
    warped = cv2.warpAffine(cur, m_pix[:2], (w, h), flags=cv2.INTER_LINEAR)
    d = cv2.absdiff(_bgr(ref), _bgr(warped))
    return cv2.convertScaleAbs(d, alpha=3.0)


def write_pair_debug(
    out: Path, index: int, ref: np.ndarray, cur: np.ndarray, result: PairResult
) -> None:
    """Write the debug images of one pair (see the module docstring)."""
    if index % EVERY and result.ok and not result.corrected:
        return
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"{index:05d}"
    ref, cur = _bgr(ref), _bgr(cur)
    cv2.imwrite(str(out / f"{stem}_1_pair.jpg"), np.hstack([ref, cur]))
    d = result.diagnostics
    h, w = ref.shape[:2]
    flow = ref.copy()
    if "centres" in d:
        c = d["centres"] - centring(w, h)[:2, 2]
        last = d["cycles"][-1] if d.get("cycles") else d.get("initial")
        first = d.get("initial") or last
        if first is not None:
            for (x, y), (dx, dy), wt in zip(c, first["disp"], first["weights"], strict=True):
                colour = (0, 200, 0) if wt > 0.05 else (0, 0, 255)
                cv2.arrowedLine(
                    flow, (int(x), int(y)), (int(x + dx), int(y + dy)), colour, 1, tipLength=0.3
                )
        initial = d.get("initial", {}).get("theta")
        if initial is not None:
            cv2.imwrite(
                str(out / f"{stem}_3_diff_initial.jpg"),
                _diff(ref, cur, initial.pixel_matrix(w, h)),
            )
    cv2.imwrite(str(out / f"{stem}_2_flow.jpg"), flow)
    cv2.imwrite(str(out / f"{stem}_4_diff_final.jpg"), _diff(ref, cur, result.to_prev))
