"""Travel links proposed by matching two bundles' images (§6 of the paper).

"Currently, traveling between two panoramas is realized by matching the images of the
multi-resolution images in the two mosaics" (§6). Here every image of a bundle (the
panorama, and the images of its zoom levels, §5, ``zoom_spots[].levels[].image``) gives
local features (SIFT by default) whose positions are mapped into the bundle's panorama
and then to view directions (yaw, pitch in degrees; :mod:`dmpano.bundle.yaw`). The
images of two bundles are matched pairwise (nearest neighbours with Lowe's ratio test),
and a RANSAC fit on the cylinder keeps the matches explained by one region seen in both:

    yaw_b = c_b + s * wrap(yaw_a - c_a),   pitch_b = p_b + s * (pitch_a - p_a)

a shift in yaw (taken around the circle, so that the seam at yaw 0 does not matter), a
shift in pitch and one scale ``s`` (the region seen from nearer or farther). Cylinders are
levelled, so there is no rotation. The direction of the matched region in ``a`` (the
densest part of the inliers) is the link's ``yaw_deg``, its direction in ``b`` the
``target_yaw_deg``: arriving in ``b``, the viewer looks where it looked in ``a``.

A link is proposed when enough matches agree (``min_inliers``) and they are a large
enough fraction of all the ratio-test matches (the ``score``, ``min_score``); matches
between unrelated scenes scatter and few agree.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from dmpano.config import param as _f
from dmpano.errors import DmpanoError, check_param

from .yaw import signed_deg, wrap_deg, x_to_yaw, y_to_pitch


@dataclass(frozen=True)
class AutolinkConfig:
    """Parameters of the automatic travel links. The paper gives no numbers; these are
    dmpano's, chosen on the synthetic sweeps of ``tests/test_tour.py``."""

    detector: str = _f("sift", "local features: 'sift' or 'orb'")
    max_features: int = _f(4000, "most features kept per image")
    max_width: int = _f(4096, "images wider than this are reduced first (px)")
    ratio: float = _f(0.8, "Lowe's ratio test: nearest / second-nearest descriptor distance")
    tolerance_deg: float = _f(0.5, "a match agrees with the fitted region within this angle")
    iterations: int = _f(600, "RANSAC hypotheses (pairs of matches)")
    max_scale: float = _f(3.0, "largest size ratio of the region between the two views")
    min_inliers: int = _f(15, "fewest agreeing matches for a link")
    min_score: float = _f(0.25, "least fraction of the ratio-test matches that agree, for a link")
    window_deg: float = _f(45.0, "half-width of the region around the densest inliers")
    zoom_levels: bool = _f(True, "also match the images of the zoom levels (§5)")
    seed: int = _f(0, "seed of the RANSAC sampling")

    def __post_init__(self) -> None:
        check_param(self.detector in ("sift", "orb"), "detector", "'sift' or 'orb'", self.detector)
        for name in ("max_features", "max_width", "iterations", "min_inliers"):
            v = getattr(self, name)
            check_param(isinstance(v, int) and v >= 2, name, "an integer >= 2", v)
        check_param(0 < self.ratio < 1, "ratio", "a number in (0, 1)", self.ratio)
        check_param(self.tolerance_deg > 0, "tolerance_deg", "a number > 0", self.tolerance_deg)
        check_param(self.max_scale >= 1, "max_scale", "a number >= 1", self.max_scale)
        check_param(0 <= self.min_score <= 1, "min_score", "a number in [0, 1]", self.min_score)
        check_param(
            0 < self.window_deg <= 180, "window_deg", "a number in (0, 180]", self.window_deg
        )
        check_param(self.seed >= 0, "seed", "an integer >= 0", self.seed)


@dataclass(frozen=True)
class ImageFeatures:
    """Features of one image of a bundle, positioned on its panorama.

    Attributes
    ----------
    name : str
        ``"panorama"`` or the zoom level's image path.
    dirs : ndarray, shape (N, 2), float64
        (yaw, pitch) of every feature in degrees (:mod:`dmpano.bundle.yaw`).
    descriptors : ndarray, shape (N, D)
        float32 (SIFT) or uint8 (ORB).
    """

    name: str
    dirs: np.ndarray
    descriptors: np.ndarray


@dataclass(frozen=True)
class LinkProposal:
    """The outcome of matching bundle ``a`` against bundle ``b``.

    Attributes
    ----------
    accepted : bool
        Whether the two see a common region (``inliers >= min_inliers`` and
        ``score >= min_score``).
    yaw_deg : float or None
        Direction of the matched region in ``a`` (the link ``a -> b``'s ``yaw_deg``).
    target_yaw_deg : float or None
        Its direction in ``b`` (the link's ``target_yaw_deg``).
    pitch_deg, target_pitch_deg : float or None
        The same region's pitch in ``a`` and ``b``.
    scale : float or None
        Angular size in ``b`` / in ``a``.
    score : float
        Agreeing matches / ratio-test matches, in [0, 1].
    inliers, matches : int
    inliers_by_image : dict
        ``"<image of a> ~ <image of b>"`` -> agreeing matches between those two images.
    reason : str
        Why it was (not) accepted, one line.
    """

    accepted: bool
    yaw_deg: float | None
    target_yaw_deg: float | None
    pitch_deg: float | None
    target_pitch_deg: float | None
    scale: float | None
    score: float
    inliers: int
    matches: int
    inliers_by_image: dict
    reason: str

    def reversed(self) -> LinkProposal:
        """The same match seen from ``b``: the proposal of the link ``b -> a``."""
        return dataclasses.replace(
            self,
            yaw_deg=self.target_yaw_deg,
            target_yaw_deg=self.yaw_deg,
            pitch_deg=self.target_pitch_deg,
            target_pitch_deg=self.pitch_deg,
            scale=None if self.scale is None else 1.0 / self.scale,
            inliers_by_image={
                " ~ ".join(reversed(k.split(" ~ "))): v for k, v in self.inliers_by_image.items()
            },
        )


# ---- features ---------------------------------------------------------------------------


def _detector(config: AutolinkConfig):
    if config.detector == "sift":
        return cv2.SIFT_create(nfeatures=config.max_features), cv2.NORM_L2
    return cv2.ORB_create(nfeatures=config.max_features), cv2.NORM_HAMMING


def _detect(
    image: np.ndarray, config: AutolinkConfig, wrap_pad: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Keypoints (N, 2) in ``image`` pixels and their descriptors.

    Uncovered (black) pixels are masked out, eroded a little so that the border of the
    covered area gives no corner. ``wrap_pad`` columns of the other end are added on each
    side first (a 360° panorama has no left or right border).
    """
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    covered = (image.max(axis=2) if image.ndim == 3 else image) > 0
    h, w = grey.shape
    if wrap_pad:
        pad = min(wrap_pad, w)
        grey = np.concatenate([grey[:, -pad:], grey, grey[:, :pad]], axis=1)
        covered = np.concatenate([covered[:, -pad:], covered, covered[:, :pad]], axis=1)
    else:
        pad = 0
    scale = 1.0
    if grey.shape[1] > config.max_width + 2 * pad:
        scale = config.max_width / w
        size = (round(grey.shape[1] * scale), round(h * scale))
        grey = cv2.resize(grey, size, interpolation=cv2.INTER_AREA)
        covered = cv2.resize(covered.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
    mask = cv2.erode(covered.astype(np.uint8) * 255, np.ones((7, 7), np.uint8))
    det, _ = _detector(config)
    kps, des = det.detectAndCompute(grey, mask)
    if des is None or not kps:
        return np.zeros((0, 2)), np.zeros((0, 1), np.uint8)
    xy = np.array([k.pt for k in kps], dtype=np.float64)
    # cv2 keypoints are in pixel-centre coordinates of the resized image
    xy = (xy + 0.5) / scale - 0.5
    xy[:, 0] -= pad
    keep = (xy[:, 0] >= -0.5) & (xy[:, 0] < w - 0.5)
    return xy[keep], des[keep]


def _zoom_levels(bundle) -> list[tuple[str, list[float], int, int]]:
    """(image, rect_in_panorama, width, height) of every zoom level the manifest lists."""
    out = []
    for spot in bundle.manifest.get("zoom_spots") or []:
        for level in spot.get("levels") or []:
            try:
                name, rect = str(level["image"]), [float(v) for v in level["rect_in_panorama"]]
                w, h = int(level["width"]), int(level["height"])
            except (KeyError, TypeError, ValueError):
                continue
            if len(rect) == 4 and rect[2] > rect[0] and rect[3] > rect[1] and w > 0 and h > 0:
                out.append((name, rect, w, h))
    return out


def panorama_features(
    image: np.ndarray, panorama: Mapping, config: AutolinkConfig = AutolinkConfig()
) -> ImageFeatures:
    """Features of a panorama image, at their (yaw, pitch).

    Parameters
    ----------
    image : ndarray, shape (height, width, 3) or (height, width), uint8
        The panorama (BGR or grey); black pixels count as uncovered.
    panorama : mapping
        Its ``manifest["panorama"]`` section (``width``, ``height``, ``wraps``,
        ``focal_px``, ``horizon_row``).
    config : AutolinkConfig
    """
    pad = 64 if panorama["wraps"] else 0
    xy, des = _detect(image, config, wrap_pad=pad)
    dirs = np.column_stack([x_to_yaw(panorama, xy[:, 0]), y_to_pitch(panorama, xy[:, 1])])
    return ImageFeatures("panorama", dirs.reshape(-1, 2), des)


def bundle_features(bundle, config: AutolinkConfig = AutolinkConfig()) -> list[ImageFeatures]:
    """Features of a bundle's panorama and (``config.zoom_levels``) of its zoom levels.

    A zoom level's pixel ``(u, v)`` is placed in the panorama through its
    ``rect_in_panorama`` ``[x0, y0, x1, y1]``, the outer pixel edges of the level's image
    in panorama pixels (``x1`` may exceed a 360° panorama's width across its seam):
    ``x = x0 + (u + 0.5) (x1 - x0) / width``, likewise for y. A level whose image cannot
    be read is skipped.

    Parameters
    ----------
    bundle : dmpano.bundle.Bundle
    config : AutolinkConfig

    Returns
    -------
    list of ImageFeatures
        The panorama's first.
    """
    from dmpano.io.image import imread

    pano = bundle.manifest["panorama"]
    out = [panorama_features(bundle.panorama_image(), pano, config)]
    if not config.zoom_levels:
        return out
    for name, (x0, y0, x1, y1), w, h in _zoom_levels(bundle):
        try:
            img = imread(bundle.path / name)
        except DmpanoError:  # a missing or unreadable level only loses its matches
            continue
        uv, des = _detect(img, config)
        if not len(uv):
            continue
        sx, sy = img.shape[1] / w, img.shape[0] / h  # in case the file is not w x h
        px = x0 + (uv[:, 0] / sx + 0.5) * (x1 - x0) / w
        py = y0 + (uv[:, 1] / sy + 0.5) * (y1 - y0) / h
        dirs = np.column_stack([x_to_yaw(pano, px), y_to_pitch(pano, py)])
        out.append(ImageFeatures(name, dirs.reshape(-1, 2), des))
    return out


# ---- matching ---------------------------------------------------------------------------


def _ratio_matches(
    a: ImageFeatures, b: ImageFeatures, config: AutolinkConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(ia, ib)`` of the matches passing the ratio test (a's nearest in b)."""
    if len(a.descriptors) < 2 or len(b.descriptors) < 2:
        return np.zeros(0, int), np.zeros(0, int)
    _, norm = _detector(config)
    pairs = cv2.BFMatcher(norm).knnMatch(a.descriptors, b.descriptors, k=2)
    good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < config.ratio * p[1].distance]
    ia = np.array([m.queryIdx for m in good], dtype=int)
    ib = np.array([m.trainIdx for m in good], dtype=int)
    return ia, ib


def _circular_peak(yaw: np.ndarray, wraps: bool, sigma_deg: float = 5.0) -> float:
    """The yaw where the points are densest (Gaussian-smoothed 1° histogram; around the
    circle when the panorama wraps)."""
    from scipy.ndimage import gaussian_filter1d

    lo, hi = (0.0, 360.0) if wraps else (float(yaw.min()) - 1, float(yaw.max()) + 1)
    bins = max(1, math.ceil(hi - lo))
    hist, edges = np.histogram(yaw, bins=bins, range=(lo, lo + bins))
    mode = "wrap" if wraps else "constant"
    smooth = gaussian_filter1d(hist.astype(np.float64), sigma_deg, mode=mode)
    return float(edges[int(np.argmax(smooth))] + 0.5)


def _ransac(
    da: np.ndarray, db: np.ndarray, config: AutolinkConfig
) -> tuple[np.ndarray, tuple[float, ...]]:
    """Inlier mask of the best (shift, scale) model and that model ``(i, s)``.

    ``da``, ``db``: (N, 2) matched (yaw, pitch) in degrees. A hypothesis from matches
    ``i, j``: ``s = |db_j - db_i| / |da_j - da_i|`` (yaw differences taken around the
    circle), prediction ``db_i + s (da - da_i)``.
    """
    n = len(da)
    rng = np.random.default_rng(config.seed)
    i = rng.integers(0, n, config.iterations)
    j = rng.integers(0, n, config.iterations)
    va = np.column_stack([signed_deg(da[j, 0] - da[i, 0]), da[j, 1] - da[i, 1]])
    vb = np.column_stack([signed_deg(db[j, 0] - db[i, 0]), db[j, 1] - db[i, 1]])
    la, lb = np.hypot(*va.T), np.hypot(*vb.T)
    ok = (la > 4 * config.tolerance_deg) & (lb > 4 * config.tolerance_deg)
    s = np.where(ok, lb / np.maximum(la, 1e-9), 1.0)
    ok &= (s >= 1 / config.max_scale) & (s <= config.max_scale)
    # the two displacement vectors must point the same way (no rotation between cylinders)
    cos = np.sum(va * vb, axis=1) / np.maximum(la * lb, 1e-9)
    ok &= cos > math.cos(math.radians(10.0))
    best_count, best = -1, (0, 1.0)
    best_mask = np.zeros(n, bool)
    tol2 = config.tolerance_deg**2
    for chunk in np.array_split(np.flatnonzero(ok), max(1, int(ok.sum()) // 64)):
        if not len(chunk):
            continue
        ii, ss = i[chunk, None], s[chunk, None]
        px = db[ii, 0] + ss * signed_deg(da[None, :, 0] - da[ii, 0])
        py = db[ii, 1] + ss * (da[None, :, 1] - da[ii, 1])
        r2 = signed_deg(px - db[None, :, 0]) ** 2 + (py - db[None, :, 1]) ** 2
        inl = r2 < tol2
        counts = inl.sum(axis=1)
        k = int(np.argmax(counts))
        if counts[k] > best_count:
            best_count, best, best_mask = (
                int(counts[k]),
                (int(chunk[k]), float(s[chunk[k]])),
                inl[k],
            )
    if best_count < 0:
        return best_mask, best
    ib, sb = best
    return best_mask, (int(i[ib]), sb)


def match_features(
    fa: Sequence[ImageFeatures],
    fb: Sequence[ImageFeatures],
    *,
    wraps_a: bool,
    wraps_b: bool,
    config: AutolinkConfig = AutolinkConfig(),
) -> LinkProposal:
    """Match the images of two bundles and fit one common region (see the module docstring).

    Parameters
    ----------
    fa, fb : sequence of ImageFeatures
        :func:`bundle_features` of bundles ``a`` and ``b``.
    wraps_a, wraps_b : bool
        Whether each panorama is a closed 360° cylinder (yaw then wraps at 360).
    config : AutolinkConfig

    Returns
    -------
    LinkProposal
        ``accepted`` False (and the directions None when nothing was fitted) when the two
        do not see a common region; ``reason`` says why.
    """
    da_parts, db_parts, tags = [], [], []
    for a in fa:
        for b in fb:
            ia, ib = _ratio_matches(a, b, config)
            da_parts.append(a.dirs[ia])
            db_parts.append(b.dirs[ib])
            tags.extend([f"{a.name} ~ {b.name}"] * len(ia))
    da = np.concatenate(da_parts) if da_parts else np.zeros((0, 2))
    db = np.concatenate(db_parts) if db_parts else np.zeros((0, 2))
    tags_arr = np.array(tags, dtype=object)
    n = len(da)

    def rejected(reason: str, inliers: int = 0, **dirs) -> LinkProposal:
        fields = dict(
            yaw_deg=None, target_yaw_deg=None, pitch_deg=None, target_pitch_deg=None, scale=None
        )
        fields.update(dirs)
        return LinkProposal(
            accepted=False,
            score=inliers / n if n else 0.0,
            inliers=inliers,
            matches=n,
            inliers_by_image={},
            reason=reason,
            **fields,
        )

    if n < max(2, config.min_inliers):
        return rejected(f"only {n} matches pass the ratio test (need {config.min_inliers})")
    mask, (i0, s0) = _ransac(da, db, config)
    if mask.sum() < 2:
        return rejected("no two matches agree on a common region")
    # the region: the densest inliers in a; refit shift and scale on those within the window
    ya = da[mask, 0]
    c_a = _circular_peak(ya, wraps_a)
    near = np.abs(signed_deg(da[:, 0] - c_a) if wraps_a else da[:, 0] - c_a) <= config.window_deg
    sel = mask & near
    if sel.sum() < 2:
        sel = mask
    off_a = signed_deg(da[sel, 0] - c_a) if wraps_a else da[sel, 0] - c_a
    c_a = float(wrap_deg(c_a + np.median(off_a))) if wraps_a else c_a + float(np.median(off_a))
    xa = signed_deg(da[sel, 0] - c_a) if wraps_a else da[sel, 0] - c_a
    # b's yaw unrolled next to the RANSAC prediction, so that the seam does not matter
    # (predicted from c_a, so that the unrolled values are continuous across the window)
    centre = db[i0, 0] + s0 * (signed_deg(c_a - da[i0, 0]) if wraps_a else c_a - da[i0, 0])
    pred = centre + s0 * xa
    yb = pred + signed_deg(db[sel, 0] - pred)
    m = len(xa)
    a_mat = np.zeros((2 * m, 3))
    a_mat[:m, 0], a_mat[:m, 2] = 1.0, xa
    a_mat[m:, 1], a_mat[m:, 2] = 1.0, da[sel, 1]
    rhs = np.concatenate([yb, db[sel, 1]])
    (c_b, p_off, scale), *_ = np.linalg.lstsq(a_mat, rhs, rcond=None)
    if not (1 / config.max_scale <= scale <= config.max_scale):
        # too few or too clustered matches to measure the scale: keep RANSAC's
        scale = s0
        c_b = float(np.median(yb - s0 * xa))
        p_off = float(np.median(db[sel, 1] - s0 * da[sel, 1]))
    c_b = float(wrap_deg(c_b)) if wraps_b else float(c_b)
    p_a = float(np.median(da[sel, 1]))
    inliers = int(mask.sum())
    score = inliers / n
    counts: dict[str, int] = {}
    for tag in tags_arr[mask]:
        counts[tag] = counts.get(tag, 0) + 1
    ok = inliers >= config.min_inliers and score >= config.min_score
    if ok:
        reason = f"{inliers} of {n} matches agree (score {score:.2f})"
    elif inliers < config.min_inliers:
        reason = f"only {inliers} of {n} matches agree (need {config.min_inliers})"
    else:
        reason = f"{inliers} of {n} matches agree: score {score:.2f} < {config.min_score}"
    return LinkProposal(
        accepted=ok,
        yaw_deg=float(c_a),
        target_yaw_deg=c_b,
        pitch_deg=p_a,
        target_pitch_deg=float(p_off + scale * p_a),
        scale=float(scale),
        score=float(score),
        inliers=inliers,
        matches=n,
        inliers_by_image=counts,
        reason=reason,
    )


def match_bundles(a, b, config: AutolinkConfig = AutolinkConfig()) -> LinkProposal:
    """Propose the travel link ``a -> b`` by matching the two bundles' images.

    Parameters
    ----------
    a, b : dmpano.bundle.Bundle or str or os.PathLike
        The bundles (folders are opened).
    config : AutolinkConfig

    Returns
    -------
    LinkProposal
        Its ``yaw_deg`` is the direction of the common region in ``a``, ``target_yaw_deg``
        the direction in ``b``; ``reversed()`` gives the link ``b -> a``.
    """
    from .bundle import Bundle

    a = a if isinstance(a, Bundle) else Bundle.open(a)
    b = b if isinstance(b, Bundle) else Bundle.open(b)
    return match_features(
        bundle_features(a, config),
        bundle_features(b, config),
        wraps_a=a.wraps,
        wraps_b=b.wraps,
        config=config,
    )


def propose_links(
    bundles: Mapping[str, object],
    config: AutolinkConfig = AutolinkConfig(),
    progress: Callable[[str, str], None] | None = None,
) -> dict[tuple[str, str], LinkProposal]:
    """Match every pair of bundles once; the proposals of both directions.

    Parameters
    ----------
    bundles : mapping of id -> Bundle
    config : AutolinkConfig
    progress : callable(id_a, id_b), optional
        Called before each pair is matched.

    Returns
    -------
    dict
        ``(from, to)`` -> :class:`LinkProposal`, for every ordered pair of distinct ids
        (accepted or not).
    """
    feats = {k: bundle_features(b, config) for k, b in bundles.items()}
    ids = list(bundles)
    out: dict[tuple[str, str], LinkProposal] = {}
    for n, ka in enumerate(ids):
        for kb in ids[n + 1 :]:
            if progress is not None:
                progress(ka, kb)
            p = match_features(
                feats[ka],
                feats[kb],
                wraps_a=bundles[ka].wraps,
                wraps_b=bundles[kb].wraps,
                config=config,
            )
            out[(ka, kb)] = p
            out[(kb, ka)] = p.reversed()
    return out
