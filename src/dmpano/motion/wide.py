"""Wide-baseline start of a pair registration (dmpano's addition: stills taken while turning).

The paper's registration (§2.2) starts every pair from no motion, and its coarsest-level
search reaches about a quarter of the frame each way: enough for video, not for stills
15-40° apart (40-60 % overlap), which it reports as ``no_overlap``. For such a pair this
module measures a start the search cannot reach, cheaply and at a coarse pyramid level:

1. ORB features of both frames, matched (Hamming distance, Lowe's ratio test) and fitted
   with a similarity by RANSAC (``cv2.estimateAffinePartial2D``): translation, rotation
   and scale (a 24° step shrinks the similarity by some 8 %, the pan's own perspective);
2. failing that, the phase correlation of the two frames (a Hann window; the peak's
   response must be strong enough): a translation only.

The start is then handed to the paper's matching as ``init`` (see
:func:`dmpano.motion.pair.register_pair`): warp, re-match from ``init_level`` and fit,
``wide_cycles`` times (eq. 14-18), then the direct refinement as for any pair. Only the
start changes; the motion is the paper's similarity, refined as before.

Coordinates: pixel (x, y) with the origin at the centre of the top-left pixel; pyramid
level l has ``x_l = x_0 / 2**l`` (as :mod:`dmpano.motion.blockmatch`); the seeds are
returned as :class:`~dmpano.geometry.Similarity` in full-resolution centred coordinates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from dmpano.geometry import Similarity, affine_inverse, apply_homography
from dmpano.motion.config import MotionConfig
from dmpano.motion.pair import Prepared, register_pair
from dmpano.motion.result import PairResult, PairStatus

#: Lowe's ratio test: a match is kept when its distance is below this fraction of the
#: second-best match's
RATIO = 0.8
#: RANSAC reprojection threshold, in pixels of the level the features are detected on
RANSAC_PX = 3.0
#: a feature similarity whose scale is outside [1 / MAX_SCALE, MAX_SCALE] is a mismatch
MAX_SCALE = 1.5
#: phase correlation runs on the pyramid level whose longer side fits in this
PHASE_SIDE = 256
#: RANSAC samples of a rotation fit (two matches each: with a third of the matches
#: inliers, the chance that none is all inliers is 1e-16)
ROTATION_SAMPLES = 300


@dataclass(frozen=True)
class WideSeed:
    """A start for the pair's registration.

    Attributes
    ----------
    theta : Similarity
        Motion current -> reference, centred coordinates, full-resolution pixels.
    method : str
        ``"features"`` or ``"phase correlation"``.
    support : float
        RANSAC inliers (features) or the peak's response (phase correlation).
    """

    theta: Similarity
    method: str
    support: float


def _level(frame: Prepared, side: int) -> int:
    """The finest pyramid level whose longer side fits in ``side`` (the coarsest if none)."""
    lv = 0
    while lv + 1 < len(frame.pyr) and max(frame.pyr[lv].shape) > side:
        lv += 1
    return lv


def _to_seed(m_level: np.ndarray, level: int, frame: Prepared) -> Similarity:
    """A motion in pixels of pyramid ``level`` as a full-resolution Similarity."""
    sc = np.diag([2.0**-level, 2.0**-level, 1.0])
    m0 = affine_inverse(sc) @ m_level @ sc  # working level-0 pixels
    return Similarity.from_pixel_matrix(frame.motion_to_full(m0), frame.width, frame.height)


def _features(frame: Prepared, level: int, config: MotionConfig):
    """ORB keypoints (N, 2) float32 and descriptors (N, 32) uint8 of ``frame`` at ``level``
    (cached on the frame: each frame is the current one once and the reference once)."""
    key = ("orb", level, config.wide_features)
    if key not in frame._wide:
        orb = cv2.ORB_create(nfeatures=config.wide_features, fastThreshold=10)
        kps, desc = orb.detectAndCompute(frame.pyr[level], None)
        pts = np.array([k.pt for k in kps], np.float32).reshape(-1, 2)
        frame._wide[key] = (pts, desc)
    return frame._wide[key]


def _similarity_near_centre(hom: np.ndarray, width: int, height: int) -> np.ndarray | None:
    """The similarity (3, 3, pixels) closest, in least squares, to the homography ``hom``
    (current -> reference pixels, a frame ``width x height``) over the central quarter of
    the current frame's columns, where the refinement and the mosaic look (eq. 12's
    centre column), as far as it lands in the reference; over the whole overlap when
    too little of it does. None when the overlap is empty."""
    xs, ys = np.meshgrid(np.linspace(0, width - 1, 33), np.linspace(0, height - 1, 25))
    p = np.column_stack([xs.ravel(), ys.ravel()])
    q = apply_homography(hom, p)
    inside = (q[:, 0] >= 0) & (q[:, 0] <= width - 1) & (q[:, 1] >= 0) & (q[:, 1] <= height - 1)
    near = inside & (np.abs(p[:, 0] - (width - 1) / 2.0) <= width / 8.0)
    use = (
        near
        if near.sum() >= 0.25 * (np.abs(xs.ravel() - (width - 1) / 2.0) <= width / 8).sum()
        else inside
    )
    if use.sum() < 4:
        return None
    x, y = p[use, 0], p[use, 1]
    one, zero = np.ones_like(x), np.zeros_like(x)
    # x' = a x + b y + tx, y' = -b x + a y + ty (eq. 14's form) in (a, b, tx, ty)
    a = np.concatenate([np.column_stack([x, y, one, zero]), np.column_stack([y, -x, zero, one])])
    sol = np.linalg.lstsq(a, np.concatenate([q[use, 0], q[use, 1]]), rcond=None)[0]
    ca, cb, tx, ty = sol
    return np.array([[ca, cb, tx], [-cb, ca, ty], [0.0, 0.0, 1.0]])


def _match(ref: Prepared, cur: Prepared, level: int, config: MotionConfig):
    """Matched ORB points (current (M, 2), reference (M, 2), level pixels), or why not."""
    p_ref, d_ref = _features(ref, level, config)
    p_cur, d_cur = _features(cur, level, config)
    if d_ref is None or d_cur is None or len(p_ref) < 2 or len(p_cur) < 2:
        return None, f"{min(len(p_ref), len(p_cur))} ORB features"
    pairs = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(d_cur, d_ref, k=2)
    good = [m[0] for m in pairs if len(m) == 2 and m[0].distance < RATIO * m[1].distance]
    if len(good) < config.wide_min_inliers:
        return None, f"{len(good)} ORB matches (< {config.wide_min_inliers})"
    src = p_cur[[m.queryIdx for m in good]]
    dst = p_ref[[m.trainIdx for m in good]]
    return (src, dst), ""


def _rotation_homography(
    src: np.ndarray, dst: np.ndarray, focal: float, width: int, height: int
) -> tuple[np.ndarray | None, int]:
    """The homography ``K R K^-1`` (src -> dst pixels, a ``width x height`` level, focal
    length ``focal`` in its pixels) of the camera rotation R that the most matches fit
    (2-match RANSAC samples, :data:`ROTATION_SAMPLES` of them, each fitted by Kabsch's SVD
    on the matches' rays; then refitted twice on the inliers), and its inlier count."""
    c = np.array([(width - 1) / 2.0, (height - 1) / 2.0])

    def rays(p: np.ndarray) -> np.ndarray:
        v = np.column_stack([(p - c) / focal, np.ones(len(p))])
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    def kabsch(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # (..., M, 3) -> (..., 3, 3)
        u, _, vt = np.linalg.svd(np.swapaxes(a, -1, -2) @ b)
        d = np.ones(u.shape[:-1])
        d[..., 2] = np.sign(np.linalg.det(u @ vt))
        return np.swapaxes((u * d[..., None, :]) @ vt, -1, -2)  # R @ a_k ~ b_k

    ra, rb = rays(src), rays(dst)
    # seeded: the same matches give the same start in every run
    pick = np.random.default_rng(0).integers(0, len(ra), (ROTATION_SAMPLES, 2))
    pick = pick[pick[:, 0] != pick[:, 1]]
    rots = kabsch(ra[pick], rb[pick])  # (S, 3, 3)
    err = np.linalg.norm(ra @ np.swapaxes(rots, 1, 2) - rb[None], axis=2) * focal  # (S, M)
    inl = err[int(np.argmax((err < RANSAC_PX).sum(axis=1)))] < RANSAC_PX
    for _ in range(2):
        if inl.sum() < 2:
            return None, int(inl.sum())
        rot = kabsch(ra[inl], rb[inl])
        inl = np.linalg.norm(ra @ rot.T - rb, axis=1) * focal < RANSAC_PX
    k = np.array([[focal, 0.0, c[0]], [0.0, focal, c[1]], [0.0, 0.0, 1.0]])
    hom = k @ rot @ np.linalg.inv(k)
    return hom / hom[2, 2], int(inl.sum())


def feature_seed(
    ref: Prepared,
    cur: Prepared,
    config: MotionConfig,
    max_scale: float = MAX_SCALE,
    focal: float | None = None,
) -> tuple[WideSeed | None, str]:
    """The similarity current -> reference from ORB matches, or None and why (a scale
    outside ``[1 / max_scale, max_scale]`` is taken for a mismatch).

    The matches are fitted by RANSAC with a homography (``cv2.findHomography``): a step of
    20° bends the overlap more than a similarity can follow (a similarity fitted to the
    matches there is off by degrees of roll), so the start is the similarity nearest to
    that homography where the frame's centre column lands. When the homography fails, a
    similarity is fitted to the matches directly (``cv2.estimateAffinePartial2D``).

    With the ``focal`` length known (full-resolution px), the matches are fitted with a
    camera rotation instead: three parameters where a homography has eight, which the
    matches of a sparse scene (a few lines and labels, all on two or three lines of the
    frame) fit in a degenerate way (a return of test-sphere.jpg: its homography's
    similarity had a scale of 1.24 for the true 1.00, the rotation's 1.00).

    Returns
    -------
    (WideSeed or None, str)
        The seed (``support``: RANSAC inliers) and a short account of the attempt.
    """
    lv = _level(ref, config.wide_side)
    got, why = _match(ref, cur, lv, config)
    if got is None:
        return None, why
    src, dst = got
    m_level = None
    h, w = ref.pyr[lv].shape
    if focal is not None:
        f_level = focal * (ref.pyr[0].shape[1] / ref.width) / 2.0**lv
        hom, n = _rotation_homography(src, dst, f_level, w, h)
        how = f"{n} of {len(src)} ORB matches fit one rotation"
    else:
        hom, inl = cv2.findHomography(
            src, dst, cv2.RANSAC, RANSAC_PX, maxIters=2000, confidence=0.995
        )
        n = 0 if inl is None else int(inl.sum())
        how = f"{n} of {len(src)} ORB matches fit one homography"
    if hom is not None and n >= config.wide_min_inliers and np.linalg.det(hom[:2, :2]) > 0:
        m_level = _similarity_near_centre(hom / hom[2, 2], w, h)
    if m_level is None:
        m, inl = cv2.estimateAffinePartial2D(
            src,
            dst,
            method=cv2.RANSAC,
            ransacReprojThreshold=RANSAC_PX,
            maxIters=2000,
            confidence=0.995,
            refineIters=10,
        )
        n = 0 if inl is None else int(inl.sum())
        if m is None or n < config.wide_min_inliers:
            return None, f"{n} of {len(src)} ORB matches agree (< {config.wide_min_inliers})"
        m_level = np.vstack([m, [0.0, 0.0, 1.0]])
        how = f"{n} of {len(src)} ORB matches fit one similarity"
    if not np.all(np.isfinite(m_level)) or math.hypot(m_level[0, 0], m_level[0, 1]) < 1e-6:
        # the fit collapsed (every inlier on one point of a sparse scene): no start
        return None, f"{how}, whose similarity is degenerate"
    seed = _to_seed(m_level, lv, ref)
    if not 1.0 / max_scale <= seed.s <= max_scale:
        return None, f"the ORB matches' similarity has an implausible scale {seed.s:.2f}"
    return WideSeed(seed, "features", float(n)), how


def phase_seed(ref: Prepared, cur: Prepared, config: MotionConfig) -> tuple[WideSeed | None, str]:
    """The translation current -> reference from the phase correlation of a coarse level
    (Hann window), or None and why when the peak's response is below
    ``wide_min_response``."""
    lv = _level(ref, PHASE_SIDE)
    a = ref.as_float(lv)
    b = cur.as_float(lv)
    win = cv2.createHanningWindow(a.shape[::-1], cv2.CV_32F)
    (dx, dy), response = cv2.phaseCorrelate(a, b, win)
    if not response >= config.wide_min_response:
        return None, (f"phase correlation peak {response:.2f} (< {config.wide_min_response:g})")
    # b(x) ~ a(x - d): a current pixel x was at x - d in the reference
    m = np.array([[1.0, 0.0, -dx], [0.0, 1.0, -dy], [0.0, 0.0, 1.0]])
    return WideSeed(_to_seed(m, lv, ref), "phase correlation", float(response)), (
        f"phase correlation peak {response:.2f}"
    )


def register_wide(ref: Prepared, cur: Prepared, config: MotionConfig) -> PairResult:
    """Register a pair the block matching could not start: from the feature seed, else
    from the phase-correlation seed, each refined by the paper's matching
    (:func:`~dmpano.motion.pair.register_pair` with ``init``, ``wide_cycles`` warp and
    re-match cycles).

    Returns
    -------
    PairResult
        The first registered result (its diagnostics' ``start`` names the seed), or a
        ``no_overlap`` result whose reason tells what each start found. Never raises.
    """
    cfg = replace(config, refine_cycles=max(config.refine_cycles, config.wide_cycles))
    notes = []
    for make in (feature_seed, phase_seed):
        seed, note = make(ref, cur, config)
        if seed is None:
            notes.append(note)
            continue
        r = register_pair(ref, cur, cfg, init=seed.theta)
        if r.ok:
            return replace(
                r, diagnostics=r.diagnostics | {"start": seed.method, "start_note": note}
            )
        notes.append(f"{note}, but from there {r.reason}")
    return PairResult(
        theta=Similarity(),
        to_prev=np.eye(3),
        status=PairStatus.NO_OVERLAP,
        reason="wide-baseline start: " + "; ".join(notes),
    )
