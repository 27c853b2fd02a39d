"""The focal length an open pan's own perspective gives, read from feature matches over
whole frames (dmpano's addition; the paper measures it only by closing the turn, §3.3).

A closed turn measures the focal length by its length. An open pan has only its
perspective, and the motion stage's similarities carry almost none of it: a similarity's
pan-induced scale ``f / sqrt(f**2 + Tu**2)`` differs from 1 by ``Tu**2 / (2 f**2)``, some
1e-4 for a long lens, below what a compressed frame's scale can be measured to (a lens's
breathing, the exposure, a slight zoom all move it more). What does carry the focal length
is the keystone over the whole frame: a rotation moves a point at the frame's edge
``1 + x**2 / f**2`` times as far as one at its centre, which no similarity can mimic.

So frames a third to two thirds of a frame apart (the long links) are matched with ORB
features, the matches RANSAC's homography keeps, and for a focal length ``f`` every pair's
best rotation is fitted to the matches' rays (Kabsch's SVD, twice trimmed); the cost is
the matches' trimmed RMS reprojection error in pixels. That cost, profiled over ``f``
from a quarter of the frame width to 40 widths, has a sharp minimum on a wide lens
(synthetic pans, f = the width: within 5 % of it over +-3 %) and a long flat valley on a
long lens (``../shared/data/videos/winter.mp4``: anything from about 4200 px up fits
within 5 %, where the similarities' scale said 1500-2000 px). The reading gives the best
focal length and the range within :data:`TOLERANCE` of its cost, unbounded above when the
valley reaches the profile's end.

Pixel convention: (x, y) with the origin at the centre of the top-left pixel; camera rays
``(x - cx, y - cy, f)`` with ``cx = (W - 1) / 2``, ``cy = (H - 1) / 2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

#: the range within which the focal length is read: its cost within this fraction of the
#: best (5 %: on synthetic pans one step of the profile, on a long lens a factor of 7)
TOLERANCE = 0.05
#: the profile's samples (log-spaced: 23 % apart) and its ends, in frame widths
PROFILE_SAMPLES = 25
PROFILE_RANGE = (0.25, 40.0)
#: fewest frame pairs, and fewest RANSAC inliers a pair, for a reading
MIN_PAIRS = 5
MIN_INLIERS = 30
#: ORB features a frame; RANSAC threshold in pixels of the matched frames; the inliers a
#: pair keeps at most, drawn evenly (the profile's time goes with them). On winter.mp4,
#: sample-cut and five synthetic pans, 1500 features, 400 matches and 25 samples against
#: 2000, all and 41: matching 1.8 s against 2.2 s, the profiles 1.0 s against 1.6 s for
#: the seven; the synthetic focal errors -0.64 to -0.12 % against -0.49 to -0.13 %
FEATURES = 1500
MAX_MATCHES = 400
RANSAC_PX = 2.0
#: frames are matched shrunk to this longer side at most (the keystone is a frame-sized
#: pattern: a 100° pan at 1920x1080, read at 1600x900 and matched at 800x450, gave 1600.7
#: px for a true 1600)
MATCH_SIDE = 960
#: the matches' residuals kept by the cost (the worst tenth are left out)
KEEP_FRACTION = 0.9
#: a reading's uncertainty: its formal standard error times SIGMA_FACTOR, at least
#: SIGMA_FLOOR of the focal length and RANGE_SHARE of half its range. Synthetic drifting
#: pans at 384x288 (20 pairs): errors of 0.03-0.73 % against formal errors of 0.12-0.23 %
#: and half-ranges of 3-4 %; at 192x144 an error of 0.9 % and a half-range of 17 %
SIGMA_FACTOR = 3.0
SIGMA_FLOOR = 0.005
RANGE_SHARE = 0.25


@dataclass(frozen=True)
class FocalReading:
    """The focal length the frames' perspective gives.

    Attributes
    ----------
    focal : float
        The best focal length, pixels of the frames as given; when the range is unbounded
        above, its short end.
    low, high : float
        The range whose cost is within :data:`TOLERANCE` of the best; ``high`` is
        ``inf`` when the cost is still that low at the profile's long end (a long lens,
        or a scene that moves without perspective).
    pairs : int
        Frame pairs the reading used.
    rms_px : float
        The trimmed RMS reprojection error at ``focal``.
    sigma : float
        The uncertainty of ``focal`` (px): see :data:`SIGMA_FACTOR`; 0 when the range is
        open above (``focal`` is then a bound, not a measurement).
    """

    focal: float
    low: float
    high: float
    pairs: int
    rms_px: float
    sigma: float = 0.0

    def describe(self) -> str:
        """A short account for the manifest's ``focal_source``."""
        if math.isinf(self.high):
            return (
                f"the frames' perspective over {self.pairs} frame pairs: {self.low:.0f} px "
                "or longer (a long lens: the span is at most what that gives)"
            )
        return (
            f"the frames' perspective over {self.pairs} frame pairs: {self.focal:.0f} ± "
            f"{self.sigma:.0f} px (within 5 % of its fit: {self.low:.0f}-{self.high:.0f} px)"
        )


def _rays(p: np.ndarray, f: float, c: np.ndarray) -> np.ndarray:
    v = np.column_stack([(p - c) / f, np.ones(len(p))])
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _pair_residuals(a: np.ndarray, b: np.ndarray, f: float, c: np.ndarray) -> np.ndarray:
    """Pixel residuals (M,) of the best rotation taking the rays of ``b`` onto those of
    ``a`` (matched points (M, 2) of two frames), trimmed twice of gross outliers."""
    ra, rb = _rays(a, f, c), _rays(b, f, c)
    keep = np.ones(len(a), bool)
    r = np.zeros(len(a))
    for _ in range(3):
        u, _, vt = np.linalg.svd(rb[keep].T @ ra[keep])
        d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
        rot = (u @ d @ vt).T  # rot @ rb ~ ra
        r = np.linalg.norm(rb @ rot.T - ra, axis=1) * f  # chord ~ angle, in pixels
        keep = r < max(3.0 * float(np.median(r)), 0.5)
    return r


def reprojection_cost(pairs: list, f: float, c: np.ndarray) -> float:
    """The matches' trimmed RMS reprojection error (px) at focal length ``f``: each pair's
    best rotation (:func:`_pair_residuals`), the worst tenth of the residuals left out.

    Parameters
    ----------
    pairs : list of (ndarray (M, 2), ndarray (M, 2))
        Matched points (reference, current) as :func:`match_pair` gives them.
    f : float
        Focal length (px).
    c : ndarray, shape (2,)
        Principal point (px), the frame's centre.
    """
    return math.sqrt(_trimmed(pairs, f, c).mean())


def _trimmed(pairs: list, f: float, c: np.ndarray) -> np.ndarray:
    """The squared residuals (px^2) the cost keeps, the worst tenth left out."""
    r2 = np.sort(np.concatenate([_pair_residuals(a, b, f, c) for a, b in pairs]) ** 2)
    return r2[: max(1, int(KEEP_FRACTION * len(r2)))]


def _formal_sigma(pairs: list, f: float, c: np.ndarray) -> float:
    """The least-squares standard error of ``log f`` at the best ``f``: the sum of squares
    ``S(log f)``'s curvature (central differences) against the residuals' variance (each
    residual a distance, two observations). Matches are not independent (a frame's
    features share its compression and its model error), so this is a floor."""
    d = 0.02
    r2 = _trimmed(pairs, f, c)
    s0, n = float(r2.sum()), len(r2)
    sm, sp = (_trimmed(pairs, f * math.exp(k * d), c).sum() for k in (-1, 1))
    curv = (sp - 2.0 * s0 + sm) / d**2
    var_obs = s0 / max(2 * n - 1, 1)
    return math.sqrt(2.0 * var_obs / curv) if curv > 0 else math.inf


def match_pair(
    ref: np.ndarray, cur: np.ndarray, features: dict, i: int, j: int
) -> tuple[np.ndarray, np.ndarray] | None:
    """ORB matches of grey frames ``cur`` (position ``i``) and ``ref`` (position ``j``)
    that one RANSAC homography keeps: (points of ``ref`` (M, 2), points of ``cur`` (M, 2))
    in their pixels, or None when fewer than :data:`MIN_INLIERS` agree. ``features`` caches
    each frame's keypoints by position."""
    for pos, img in ((i, cur), (j, ref)):
        if pos not in features:
            kps, desc = cv2.ORB_create(nfeatures=FEATURES).detectAndCompute(img, None)
            features[pos] = (np.array([k.pt for k in kps], np.float64).reshape(-1, 2), desc)
    (pc, dc), (pr, dr) = features[i], features[j]
    if dc is None or dr is None or len(pc) < MIN_INLIERS or len(pr) < MIN_INLIERS:
        return None
    m = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(dc, dr)
    if len(m) < MIN_INLIERS:
        return None
    b = pc[[x.queryIdx for x in m]]
    a = pr[[x.trainIdx for x in m]]
    hom, inl = cv2.findHomography(b, a, cv2.RANSAC, RANSAC_PX)
    if hom is None or inl is None or int(inl.sum()) < MIN_INLIERS:
        return None
    keep = np.flatnonzero(inl.ravel())
    keep = keep[np.linspace(0, len(keep) - 1, min(MAX_MATCHES, len(keep))).astype(int)]
    return a[keep], b[keep]


def read_focal(matches: list, width: int, height: int) -> FocalReading | None:
    """The focal length whose rotations best explain the matches.

    Parameters
    ----------
    matches : list of (ndarray (M, 2), ndarray (M, 2))
        Each frame pair's matched points (reference, current), pixels of frames
        ``width x height`` (see :func:`match_pair`).
    width, height : int

    Returns
    -------
    FocalReading or None
        None when fewer than :data:`MIN_PAIRS` pairs, or when the cost is flat down to
        the profile's short end too (the frames say nothing of the focal length: a camera
        that moves as much as it turns, or movers everywhere).
    """
    if len(matches) < MIN_PAIRS:
        return None
    # imported on first use: a closed turn never reads its perspective, and the CLI's
    # start-up should not pay for SciPy's optimisers
    from scipy.optimize import minimize_scalar

    c = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
    fs = np.geomspace(PROFILE_RANGE[0] * width, PROFILE_RANGE[1] * width, PROFILE_SAMPLES)
    cost = np.array([reprojection_cost(matches, f, c) for f in fs])
    k = int(np.argmin(cost))
    lo_k, hi_k = max(k - 1, 0), min(k + 1, len(fs) - 1)
    best = minimize_scalar(
        lambda lf: reprojection_cost(matches, math.exp(lf), c),
        bounds=(math.log(fs[lo_k]), math.log(fs[hi_k])),
        method="bounded",
        options={"xatol": 1e-4},
    )
    f, rms = math.exp(best.x), float(best.fun)
    if cost[k] < rms:
        f, rms = float(fs[k]), float(cost[k])
    else:  # the refined minimum joins the samples: a sharp one may lie below them all
        at = int(np.searchsorted(fs, f))
        fs, cost = np.insert(fs, at, f), np.insert(cost, at, rms)
    bar = (1.0 + TOLERANCE) * rms
    near = np.flatnonzero(cost <= bar)
    if near[0] == 0:
        return None
    # the range's ends between the profile's samples, by interpolating log f linearly

    def cross(u: int, v: int) -> float:  # samples u (above the bar) and v (below it)
        t = (cost[u] - bar) / max(cost[u] - cost[v], 1e-12)
        return float(math.exp(math.log(fs[u]) + t * (math.log(fs[v]) - math.log(fs[u]))))

    low = min(cross(near[0] - 1, near[0]), f)
    if near[-1] < len(fs) - 1:
        high = max(cross(near[-1] + 1, near[-1]), f)
        formal = SIGMA_FACTOR * _formal_sigma(matches, f, c)
        sigma = max(f * min(max(formal, SIGMA_FLOOR), 1.0), RANGE_SHARE * (high - low) / 2)
        return FocalReading(f, low, high, len(matches), rms, sigma)
    # a valley open to the long end: its best point is wherever the noise put it (on
    # winter.mp4 anywhere from 6500 px to the profile's end); its short end is what the
    # frames do say, the widest field of view they allow, and an upper bound on the span
    return FocalReading(
        focal=low,
        low=low,
        high=math.inf,
        pairs=len(matches),
        rms_px=reprojection_cost(matches, low, c),
    )
