"""Head-tail closure (§3.3, §3.3.1): find the frame that returns to the first view.

While the frames stream past, every frame whose accumulated pan exceeds a few frame
widths is compared cheaply with frame 0 at 1/8 resolution (phase correlation, then the
mean absolute difference at the found shift); the best few are kept. Each of them is then
matched against frame 0 with the same pyramid matching as the pairs, after histogram
specification of the candidate to frame 0 (illumination changes between head and tail);
the smallest difference wins and gives ``M_E1`` of eq. 22. The paper's videos make one
turn; of several, the first return closes (see :class:`ClosureSearch`).

A hand-held turn drifts: the returning frame may sit a third of a frame higher than frame
0 and be rolled several degrees against it, beyond the pyramid's search from no motion.
So the full match starts from what appearance alone measures, ORB features matched with
RANSAC (:func:`dmpano.motion.wide.feature_seed`: rotation-invariant, any overlap), and a
match whose scale is implausible for two
frames of one focal length is refused. Once a focal length is known,
:func:`refine_on_rotation` reads the match as a camera rotation: frame 0 is warped by that
rotation's homography and the small remainder registered again, which removes the
keystone a similarity cannot model at such offsets (1.4 px -> 0.03 px on the central band
of a 4° tilt offset).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import cv2
import numpy as np

from dmpano.geometry import Similarity
from dmpano.motion import MotionConfig, register_pair
from dmpano.motion.pair import Prepared, prepare, prepare_like, refine_motion, to_grey
from dmpano.motion.wide import feature_seed

_THUMB = 8  # thumbnail reduction factor


def match_histogram(src: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Histogram specification of ``src`` to ``ref``, per channel (uint8 images, same depth)."""
    if src.ndim == 2:
        return _match_channel(src, ref)
    return np.dstack([_match_channel(src[..., c], ref[..., c]) for c in range(src.shape[2])])


def _match_channel(src: np.ndarray, ref: np.ndarray) -> np.ndarray:
    hs = np.bincount(src.ravel(), minlength=256).cumsum() / src.size
    hr = np.bincount(ref.ravel(), minlength=256).cumsum() / ref.size
    lut = np.searchsorted(hr, hs, side="left").clip(0, 255).astype(np.uint8)
    return lut[src]


def _thumb(image: np.ndarray) -> np.ndarray:
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    h, w = grey.shape
    t = cv2.resize(grey, (max(8, w // _THUMB), max(8, h // _THUMB)), interpolation=cv2.INTER_AREA)
    t = t.astype(np.float32)
    return (t - t.mean()) / max(float(t.std()), 1.0)


@dataclass(frozen=True)
class Closure:
    """The closing match.

    Attributes
    ----------
    frame : int
        Position (0-based, in the selected sequence) of the frame E that returns to frame 0.
    m_e1 : ndarray, shape (3, 3)
        Pixel motion frame 0 -> frame E (eq. 22).
    residual_sad : float
        Mean absolute grey difference of the match (after histogram specification).
    candidates : tuple of (int, float)
        Every fully matched candidate with its residual, best first.
    image : ndarray
        Frame E as read (before histogram specification).
    homography : ndarray, shape (3, 3), or None
        Pixel homography frame 0 -> frame E of the match read as a camera rotation (see
        :func:`refine_on_rotation`); None until refined, or when the refinement failed.
    """

    frame: int
    m_e1: np.ndarray
    residual_sad: float
    candidates: tuple
    image: np.ndarray
    homography: np.ndarray | None = None


class ClosureSearch:
    """Streaming search for the closing frame (bounded memory: a few candidate frames).

    The first turn's return wins: a video of several turns closes on the frame that
    returns to frame 0 the first time (later turns match frame 0 just as well and would
    multiply the focal length the closure measures). Once the pan has moved one frame
    width past the best thumbnail match so far, that return is over; its candidates are
    matched in full. A return that fails raises the bar: only a better thumbnail match is
    tried again. One that passes ends the search, unless a focal length is known
    (``focal_hint``): then the search goes on to ``max_turn_off`` past a turn, and every
    return that passed is kept, best first (:attr:`alternatives`: a scene that repeats
    along the pan, a grid every 45°, passes an eighth of a turn early too; the cameras'
    solve refutes such a loop by its length, and the next is tried).

    Parameters
    ----------
    first : ndarray, shape (H, W) or (H, W, 3), uint8
        Frame 0 as read.
    width : int
        Frame width W (px).
    min_widths : float
        Frames are candidates once the pan has covered this many frame widths.
    keep : int
        Candidates kept (and matched in full) per return.
    config : MotionConfig
        The pyramid matching used for the full match.
    max_residual : callable () -> float
        The largest full-match residual (mean absolute grey difference) that passes; called
        when a return is matched, so that it can follow the pairs seen so far.
    max_log_scale : float
        A match whose scale ``s`` has ``|log s|`` above this fails: frames 0 and E have one
        focal length, and the keystone of a return offset by a third of the frame in tilt
        changes the fitted scale by 5 % at most (measured on drifting sweeps).
    focal_hint : callable () -> float or None, optional
        A focal length (px) measured so far; a match that the pan so far over 2 pi does
        not read as a rotation (pairs that failed to register falsify that pan) is read
        with it, then with 0.8 and 1.25 times the pan's.
    max_turn_off : float
        With a focal length known (``focal_hint``), a frame whose pan so far is more than
        this fraction from a turn, ``2 pi f``, is a return only if none nearer a turn
        matches: it waits, and is matched once all frames are offered (a grid every 45°
        matches frame 0 a quarter of a turn early). The pan, the pairs' shifts summed,
        reads a turn 0-8 % long on drifting sweeps, the links' focal length 1-7 % short.

    Attributes
    ----------
    closure : Closure or None
        The closing match, once :meth:`resolve` has been called.
    alternatives : tuple of Closure
        The other returns that passed, best (smallest residual) first.
    """

    def __init__(
        self,
        first: np.ndarray,
        width: int,
        min_widths: float,
        keep: int,
        config: MotionConfig,
        max_residual: Callable[[], float],
        max_log_scale: float = 0.08,
        focal_hint: Callable[[], float | None] | None = None,
        max_turn_off: float = 0.15,
    ) -> None:
        self.first = first
        self._first = prepare(first, config)  # frame 0 as the features' current frame
        self.max_log_scale = max_log_scale
        self.focal_hint = focal_hint
        self._thumb0 = _thumb(first)
        self._window = cv2.createHanningWindow(self._thumb0.shape[::-1], cv2.CV_32F)
        self.width = width
        self.min_pan = min_widths * width
        self.keep = keep
        self.config = config
        self.max_residual = max_residual
        self.max_turn_off = max_turn_off
        self._heap: list = []  # (-score, position, |pan|, image)
        self._later: list = []  # the same, for frames far from a turn (see max_turn_off)
        self._tried: set[int] = set()  # positions matched in full
        self._hint: float | None = None  # the last focal length focal_hint gave
        self._hint_at = -math.inf  # the pan at which it was asked
        self._best: tuple[float, float] | None = None  # (score, |pan|) of the best thumbnail
        self._bar = np.inf  # thumbnails must beat this to be tried after a failed return
        self._passed: list[Closure] = []  # the returns that passed so far
        self._done = False  # no frame offered from now on can be the return
        self.closure: Closure | None = None
        self.alternatives: tuple[Closure, ...] = ()

    def _thumb_score(self, image: np.ndarray) -> float:
        """Mean absolute difference to frame 0's thumbnail at the phase-correlation shift."""
        t = _thumb(image)
        (dx, dy), _ = cv2.phaseCorrelate(self._thumb0, t, self._window)
        h, w = t.shape
        score = np.inf
        for sign in (1.0, -1.0):  # the peak's sign convention does not matter: try both
            m = np.float32([[1, 0, sign * dx], [0, 1, sign * dy]])
            warped = cv2.warpAffine(t, m, (w, h), borderValue=np.nan, flags=cv2.INTER_LINEAR)
            valid = np.isfinite(warped)
            if valid.mean() >= 0.4:
                score = min(score, float(np.abs(warped[valid] - self._thumb0[valid]).mean()))
        return score

    def _focal(self, pan: float, fresh: bool = False) -> float | None:
        """The focal length known at a pan of ``pan`` px: ``focal_hint`` asked again when
        ``fresh`` or once the pan has moved a tenth of a frame since (it reads every long
        link), the last answer kept when it has none (its links disagree for a while)."""
        if self.focal_hint is not None and (fresh or pan - self._hint_at > 0.1 * self.width):
            self._hint_at = pan
            self._hint = self.focal_hint() or self._hint
        return self._hint

    def _near_turn(self, pan: float, focal: float | None) -> bool:
        """Whether a pan of ``pan`` px is within ``max_turn_off`` of a turn at ``focal``."""
        return focal is None or abs(pan / (2 * math.pi * focal) - 1) <= self.max_turn_off

    def offer(self, position: int, image: np.ndarray, pan_px: float) -> None:
        """Consider a frame whose centre lies ``pan_px`` from frame 0's along the pan (the
        pairs' shifts summed, each in its own frame's pixels: a chain of similarities
        drifts in scale, 25 % over a drifting turn)."""
        pan = abs(pan_px)
        if self._done or pan < self.min_pan:
            return
        focal = self._focal(pan)
        if (
            self._passed
            and focal is not None
            and pan > 2 * math.pi * focal * (1 + self.max_turn_off)
        ):
            self._finish(match_rest=True)  # past the first turn's return, which has passed
            return
        score = self._thumb_score(image)
        if not np.isfinite(score):
            return
        item = (-score, position, pan, image)
        if not self._near_turn(pan, focal):
            _push(self._later, item, self.keep)
            return
        _push(self._heap, item, self.keep)
        if score < self._bar and (self._best is None or score < self._best[0]):
            self._best = (score, pan)
        if self._best is not None and pan - self._best[1] > self.width:
            self._settle(self._best, pan)

    def _settle(self, best: tuple[float, float], pan: float) -> None:
        """Match the candidates of the return around ``best`` in full (those that the
        links measured since place off a turn wait: see ``max_turn_off``), and keep a
        match that passes."""
        near = [it for it in self._heap if abs(it[2] - best[1]) <= self.width]
        self._heap = [it for it in self._heap if abs(it[2] - best[1]) > self.width]
        heapq.heapify(self._heap)
        self._best = None
        focal = self._focal(pan, fresh=True)
        now = [it for it in near if self._near_turn(it[2], focal)]
        for it in near:
            if not self._near_turn(it[2], focal):
                _push(self._later, it, self.keep)
        if not now:
            return
        found = self._match(now, self.max_residual())
        if found is None:
            self._bar = best[0]
            return
        self._passed.append(found)
        self._later = []  # a return nearer a turn passed
        if focal is None:
            self._finish(match_rest=False)  # no turn to go on to: the first return is final

    def _finish(self, match_rest: bool) -> None:
        """End the search; with ``match_rest``, first match what is kept in full: the
        frames of a return still open, and those far from a turn if none passed."""
        if match_rest:
            for pool, always in ((self._heap, True), (self._later, False)):
                items = [it for it in pool if it[1] not in self._tried]
                if items and (always or not self._passed):
                    found = self._match(items, self.max_residual())
                    if found is not None:
                        self._passed.append(found)
        self._done = True
        self._heap, self._later = [], []

    def _match(self, items: list, max_residual: float) -> Closure | None:
        tried = []
        hint = None if self.focal_hint is None else self.focal_hint()
        for _, position, pan, image in sorted(items, key=lambda it: -it[0]):
            self._tried.add(position)
            # if E closes the turn, the pan so far is about one turn, 2 pi f; pairs that
            # failed to register (a blank stretch) falsify it: the links' focal length,
            # then a quarter either way
            guess = pan / (2 * math.pi)
            focals = [guess] + [hint] * (hint is not None) + [0.8 * guess, 1.25 * guess]
            found = self.verify(position, image, focals, math.inf)
            if found is not None:
                tried.append((found.residual_sad, position, found))
        tried.sort(key=lambda it: it[0])
        if not tried or tried[0][0] > max_residual:
            return None
        return replace(tried[0][2], candidates=tuple((p, s) for s, p, _ in tried))

    def verify(
        self,
        position: int,
        image: np.ndarray,
        focals: list[float],
        max_residual: float | None = None,
    ) -> Closure | None:
        """Frame ``position`` (``image`` as read) matched in full against frame 0
        (:func:`match_return`, the rotation read with the first of ``focals`` that gives
        one); None unless it passes (its residual at most ``max_residual``, by default
        ``max_residual()``)."""
        found = match_return(
            self.first, image, position, focals, self.config, self.max_log_scale, self._first
        )
        limit = self.max_residual() if max_residual is None else max_residual
        return found if found is not None and found.residual_sad <= limit else None

    def resolve(self) -> Closure | None:
        """The closing match, or None when no candidate passed: the pan never closed the
        circle. Call once the frames have all been offered."""
        if not self._done:
            self._finish(match_rest=True)
        passed = sorted(self._passed, key=lambda c: c.residual_sad)
        self.closure = passed[0] if passed else None
        self.alternatives = tuple(passed[1:])
        return self.closure


def _push(heap: list, item: tuple, keep: int) -> None:
    """``item`` (-score, ...) into ``heap``, which keeps the ``keep`` best scores."""
    if len(heap) < keep:
        heapq.heappush(heap, item)
    elif item[0] > heap[0][0]:
        heapq.heapreplace(heap, item)


def match_return(
    first: np.ndarray,
    image: np.ndarray,
    position: int,
    focals: list[float],
    config: MotionConfig = MotionConfig(),
    max_log_scale: float = 0.08,
    first_prepared=None,
) -> Closure | None:
    """Frame 0 matched against a returning frame, and the match read as a rotation.

    The pyramid match (after histogram specification, §3.3) starts from the features'
    estimate (a drifted tilt puts the return far outside its search from no motion), else
    from no motion; a match of implausible scale fails. It is then read as a rotation
    (:func:`refine_on_rotation`) with the first of ``focals`` that gives one; so is the
    features' estimate itself, and the reading with the smaller residual is kept (on a
    return 12° higher than frame 0 and rolled 6°, the similarity's match from a right
    start settled 20-50 px off in half the frames, residual 4-8 grey levels for 1.7).

    Parameters
    ----------
    first, image : ndarray, shape (H, W[, 3]), uint8
        Frame 0 and the returning frame, as read.
    position : int
        The returning frame's position.
    focals : list of float
        Focal lengths (px) to read the rotation with, in order.
    first_prepared : Prepared, optional
        Frame 0 prepared for matching (saves preparing it again).

    Returns
    -------
    Closure or None
        None when neither the similarity nor the rotation registers.
    """
    h, w = first.shape[:2]
    spec = match_histogram(image, first)
    ref0 = first_prepared if first_prepared is not None else prepare(first, config)
    # the features fitted with a rotation at the first focal length (a homography's eight
    # parameters fit a sparse scene's matches in a degenerate way)
    start, _ = feature_seed(prepare(spec, config), ref0, config, focal=focals[0])
    init = None if start is None else start.theta
    r = register_pair(spec, first, config, init=init)  # frame 0 pixel -> frame E pixel
    starts = []
    if r.ok and _plausible(r.theta, max_log_scale):
        starts.append(Closure(position, r.to_prev, r.residual_sad, (), image))
    if init is not None and _plausible(init, max_log_scale):
        # a keystone too strong for the similarity (a sparse or repetitive scene a third
        # of a frame apart in tilt): the rotation from the features may still hold
        starts.append(Closure(position, init.pixel_matrix(w, h), math.inf, (), image))
    best = None
    for found in starts:
        read = found
        for f in focals:
            read = refine_on_rotation(found, first, f, config)
            if read.homography is not None:
                break
        if read.homography is None and not math.isfinite(read.residual_sad):
            continue
        # a rotation read before a similarity alone, then the smaller residual
        key = (read.homography is None, read.residual_sad)
        if best is None or key < (best.homography is None, best.residual_sad):
            best = read
    return best


def _plausible(theta: Similarity, max_log_scale: float) -> bool:
    return bool(np.isfinite(theta.s) and theta.s > 0 and abs(math.log(theta.s)) <= max_log_scale)


_INVERSE_LINEAR = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP


def _onto_first(
    grey0: np.ndarray, grey_e: np.ndarray, m: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frame E warped onto frame 0 by ``m`` (frame 0 px -> frame E px), its histogram
    specified to frame 0's over the pixels both see (§3.3's illumination correction, on
    the overlap alone: a return a third of a frame higher sees another mix of sky and
    ground, and a whole-frame specification would distort it), that overlap, and the
    warped frame before the specification (for the exposure ratio)."""
    h, w = grey0.shape
    back = cv2.warpPerspective(grey_e, m, (w, h), flags=_INVERSE_LINEAR)
    ones = np.full(grey_e.shape, 255, np.uint8)
    inside = cv2.warpPerspective(ones, m, (w, h), flags=_INVERSE_LINEAR)
    cover = inside == 255
    mask = cover.view(np.uint8)
    count = cv2.countNonZero(mask)
    if count < 64:
        return back, cover, back
    # OpenCV's histograms and table lookup: the same counts as NumPy's masked bincount
    # and fancy indexing, at a fifth of their cost (the remeasure rounds call this 700
    # times a turn)
    hs = cv2.calcHist([back], [0], mask, [256], [0, 256]).ravel().astype(float).cumsum() / count
    hr = cv2.calcHist([grey0], [0], mask, [256], [0, 256]).ravel().astype(float).cumsum() / count
    lut = np.searchsorted(hr, hs, side="left").clip(0, 255).astype(np.uint8)
    return cv2.LUT(back, lut), cover, back


def _overlap_residual(grey0: np.ndarray, back: np.ndarray, cover: np.ndarray) -> float:
    """Mean absolute grey difference over the overlap (inf when under a tenth of frame 0)."""
    if cover.mean() < 0.1:
        return float("inf")
    return float(np.abs(back[cover].astype(np.float32) - grey0[cover]).mean())


def refine_on_rotation(
    closure: Closure,
    first: np.ndarray,
    focal: float,
    config: MotionConfig = MotionConfig(),
    iterations: int = 4,
) -> Closure:
    """The closing match read as a camera rotation: ``closure`` with its ``homography``.

    A similarity fitted between frames a third of a frame apart in tilt absorbs their
    keystone into its scale and rotation (a 1 % scale error, 1.4 px on the central band).
    Here the rotation nearest the match (:func:`dmpano.mosaic.rotations.pair_rotation`,
    at ``focal``) gives a homography ``K R K^-1``; frame 0 warped by it is registered to
    frame E again, and the remaining similarity, now small and so nearly exact, corrects
    it. Repeated until the correction stops changing.

    Parameters
    ----------
    closure : Closure
    first : ndarray, shape (H, W[, 3]), uint8
        Frame 0 as read.
    focal : float
        Focal length (px) the rotation is read with.

    Returns
    -------
    Closure
        With ``homography`` (frame 0 pixel -> frame E pixel) and the residual of its last
        registration set, or unchanged when the refinement does not converge (the caller
        keeps the similarity ``m_e1``).
    """
    from dmpano.mosaic.rotations import pair_rotation

    h, w = first.shape[:2]
    k = np.array([[focal, 0.0, (w - 1) / 2.0], [0.0, focal, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
    kinv = np.linalg.inv(k)
    m = closure.m_e1 if closure.homography is None else closure.homography
    best = None
    grey0, grey_e = to_grey(first), to_grey(closure.image)
    for _ in range(iterations):
        hr = k @ pair_rotation(m, focal, w, h) @ kinv
        back, cover, _ = _onto_first(grey0, grey_e, hr)
        # frame E brought back onto frame 0 by the rotation; what it does not cover is
        # excluded from the registration (a reference pixel there has no content)
        r = register_pair(back, grey0, config, init=Similarity(), exclude=~cover)
        # the remainder of a rotation read from a match a few pixels off (the features')
        # still holds a scale of 1-2 % (a drifting return, focal 2 % short: x1.016)
        if not r.ok or not _plausible(r.theta, 0.03):
            break
        m = hr @ r.to_prev  # frame 0 -> warped E (the remainder) -> frame E
        sad = _overlap_residual(grey0, *_onto_first(grey0, grey_e, m)[:2])
        step = abs(r.theta.tu) + abs(r.theta.tv) + abs(r.theta.alpha) * w + abs(r.theta.s - 1) * w
        if best is not None and sad > best[1] * 1.05:
            break  # getting worse: keep the best so far
        best = (m, sad)
        if step < 0.02:
            break
    if best is None:
        return closure
    return replace(closure, homography=best[0] / best[0][2, 2], residual_sad=best[1])


def remeasure_on_rotation(
    frames,
    links: list[tuple[int, int]],
    predict,
    config: MotionConfig = MotionConfig(),
    exclude: Callable[[int], np.ndarray | None] | None = None,
    gains: dict[tuple[int, int], float] | None = None,
) -> dict[tuple[int, int], np.ndarray]:
    """Long links (and consecutive pairs) measured again as rotations, from the cameras
    solved so far.

    Each link (frame ``i`` -> frame ``j``, a third to two thirds of a frame apart) was
    measured as a similarity starting from the chain's prediction: at a drifted tilt its
    keystone biases the fit, and on a drifting turn the links' bias is what is left of the
    cameras' error (0.4 px of spread with exact links against 1.1 px with the measured
    ones, on a drifting sweep). Here frame ``j`` is warped onto frame ``i`` by the solved
    cameras' homography and the small remainder registered (as for the closing match in
    :func:`refine_on_rotation`).

    Parameters
    ----------
    frames : iterable of Frame
        The sequence once more, in order (positions 0, 1, ...).
    links : list of (i, j)
        With ``j < i`` (``j = i - 1``: a pair).
    predict : callable (i, j) -> ndarray (3, 3)
        The solved cameras' homography frame ``i`` pixel -> frame ``j`` pixel.
    exclude : callable (t) -> ndarray (H, W) bool or None, optional
        Frame t's pixels to ignore (moving objects, §4): a walker in a tenth of the frame
        would pull a pair's refinement by a pixel.

    gains : dict, optional
        Filled with ``(i, j) -> mean(frame j) / mean(frame i)`` over the pixels both see
        through the cameras' homography (moving objects left out): the exposure ratio of
        every link and pair, measured where the frames truly overlap (the similarities'
        own ratio, read through their keystone, drifted 8 % over a drifting turn).

    Returns
    -------
    dict (i, j) -> ndarray (3, 3)
        The links measured again (those whose remainder did not register are left out).
    """
    back_to: dict[int, list[int]] = {}
    for i, j in links:
        back_to.setdefault(i, []).append(j)
    oldest = {i: min(js) for i, js in back_to.items()}
    # pos -> (the frame as prepared, its objects at the working resolution): frames larger
    # than the working size are warped and refined there (a 1600-pixel frame warped at full
    # size and shrunk again cost 10 ms a link)
    window: dict[int, tuple[Prepared, np.ndarray | None]] = {}
    out: dict[tuple[int, int], np.ndarray] = {}
    for pos, frame in enumerate(frames):
        cur = prepare(to_grey(getattr(frame, "image", frame)), config)
        mask = None if exclude is None else cur.mask_to_work(exclude(pos))  # once a frame
        window[pos] = (cur, mask)
        for j in back_to.get(pos, []):
            if j in window:
                ref, mask_j = window[j]
                m, ratio = _remeasure(cur, ref, predict(pos, j), config, mask, mask_j)
                if m is not None:
                    out[(pos, j)] = m
                if gains is not None and ratio is not None:
                    gains[(pos, j)] = ratio
        # keep only the frames a later link reaches back to
        keep = min((oldest[i] for i in back_to if i > pos), default=pos + 1)
        for k in [k for k in window if k < keep]:
            del window[k]
        if pos >= max(back_to, default=-1):
            break
    return out


def _remeasure(
    cur: Prepared,
    ref: Prepared,
    hom: np.ndarray,
    config: MotionConfig,
    mask_i: np.ndarray | None = None,
    mask_j: np.ndarray | None = None,
) -> tuple[np.ndarray | None, float | None]:
    """The homography frame i px -> frame j px, ``hom`` corrected by the direct refinement
    of frame i (``cur``) against frame j (``ref``) warped back onto it (the remainder is a
    pixel or so: no block matching, as for the long links), at the working resolution;
    the objects' pixels ``mask_i``, ``mask_j`` (working size, bool) left out; None when
    the refinement fails or the remainder is large. Then the exposure ratio mean(frame j)
    / mean(frame i) over the pixels both see through ``hom`` and no object covers (None
    when they overlap on under a tenth of the frame)."""
    hom_w = cur.motion_to_work(hom)
    back, cover, raw = _onto_first(cur.grey, ref.grey, hom_w)
    if cover.mean() < 0.1:
        return None, None
    ignore = ~cover
    if mask_i is not None:
        ignore |= mask_i
    if mask_j is not None:
        h, w = cur.grey.shape
        moved = cv2.warpPerspective(mask_j.astype(np.uint8), hom_w, (w, h), flags=_INVERSE_LINEAR)
        ignore |= moved > 0
    ratio = _mean_ratio(raw, cur.grey, ~ignore)
    m, mad = refine_motion(
        prepare_like(back, cur, config), cur, np.eye(3), config, exclude_work=ignore
    )
    if not np.isfinite(mad) or not np.all(np.isfinite(m)):
        return None, ratio
    theta = Similarity.from_pixel_matrix(m, cur.width, cur.height)
    if not _plausible(theta, 0.01):
        return None, ratio
    w = cur.width
    if abs(theta.tu) + abs(theta.tv) + abs(theta.alpha) * w > 0.05 * w:
        return None, None  # the prediction was far off: not a small remainder
    m = hom @ m
    return m / m[2, 2], ratio


def _mean_ratio(a: np.ndarray, b: np.ndarray, where: np.ndarray) -> float | None:
    """mean(a) / mean(b) over the pixels ``where`` (bool; None when b is black there)."""
    mask = where.view(np.uint8)
    den = cv2.mean(b, mask)[0]
    return None if den < 1.0 else cv2.mean(a, mask)[0] / den


def overlap_gain(grey_i: np.ndarray, grey_j: np.ndarray, hom: np.ndarray) -> float | None:
    """mean(frame j) / mean(frame i) over the pixels of frame i that ``hom`` (frame i px ->
    frame j px, the frames' own size) brings inside frame j (None when they overlap on
    under a tenth of frame i, or frame i is black there)."""
    _, cover, raw = _onto_first(grey_i, grey_j, hom)
    return None if cover.mean() < 0.1 else _mean_ratio(raw, grey_i, cover)
