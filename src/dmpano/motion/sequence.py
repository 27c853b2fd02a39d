"""Motion of a whole sequence: streaming pair registration with match correction (§3.1, Fig. 5)."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np

from dmpano.geometry import Similarity
from dmpano.motion.config import MotionConfig
from dmpano.motion.pair import Prepared, prepare, register_pair
from dmpano.motion.result import FrameMotion, PairResult, PairStatus
from dmpano.motion.wide import register_wide


def _average(thetas: Iterable[Similarity]) -> Similarity:
    v = np.mean([t.as_tuple() for t in thetas], axis=0)
    return Similarity(*map(float, v))


def _jump(a: Similarity, b: Similarity) -> float:
    return float(np.hypot(a.tu - b.tu, a.tv - b.tv))


def correct(
    ref: Prepared,
    cur: Prepared,
    result: PairResult,
    history: deque,
    residuals: deque,
    config: MotionConfig,
) -> PairResult:
    """Match correction (§3.4, Fig. 5): a motion far from the average of the previous few,
    with a large frame difference, is re-matched starting from that average."""
    if not config.correction or len(history) < 2:
        return result
    avg = _average(history)
    if result.ok:
        typical = float(np.median(residuals)) if residuals else result.residual_sad
        suspect = (
            _jump(result.theta, avg) > config.correction_jump * ref.width
            and result.residual_sad > config.correction_sad_ratio * typical
        )
        if not suspect:
            return result
    elif result.status is not PairStatus.NO_OVERLAP:
        return result
    alt = register_pair(ref, cur, config, init=avg)
    if alt.ok and (not result.ok or alt.residual_sad < result.residual_sad):
        return PairResult(
            theta=alt.theta,
            to_prev=alt.to_prev,
            status=alt.status,
            confidence=alt.confidence,
            residual_sad=alt.residual_sad,
            gain=alt.gain,
            corrected=True,
            diagnostics=alt.diagnostics | {"before_correction": result},
        )
    return result


def _zooming(theta: Similarity, config: MotionConfig) -> bool:
    return abs(math.log(theta.s)) > math.log(config.rezoom_min_scale)


def _rezoom(prev: Prepared, cur: Prepared, start: Similarity, config: MotionConfig, why: str):
    """Re-zooming (§5, Fig. 8): warp the current frame by ``start`` (its scale above all),
    re-match and fit, ``rezoom_cycles`` times. Blocks of two frames a scale step of 1.1
    apart do not match as they are, so a full search alone under-estimates the scale or
    finds no motion at all; each warp brings the blocks' scales closer."""
    alt = register_pair(prev, cur, replace(config, refine_cycles=config.rezoom_cycles), init=start)
    return replace(alt, diagnostics=alt.diagnostics | {"rezoom": why})


def _register(
    prev: Prepared, cur: Prepared, history: deque, residuals: deque, config: MotionConfig
) -> PairResult:
    """Register a pair, from the previous motion when ``predict`` is on; a result that looks
    doubtful (not registered, or a residual well above the recent ones) is redone with the
    full search of §2.2, so an abrupt change of motion costs one more registration.

    With ``rezoom`` (§5): while a zoom goes on (the previous pair zoomed) the pair starts
    from the previous motion by re-zooming; a full-search result that zooms, or that
    failed to find an overlap, is re-zoomed from itself (or from no motion). A pan that
    does not zoom takes none of these paths.

    With ``wide_init``: a pair the full search finds no overlap for, or registers with a
    doubtful residual (after re-zooming, when it zoomed), also gets the wide-baseline start
    (:func:`dmpano.motion.wide.register_wide`), and one without overlap a start from the
    previous pair's motion; of these and the re-zoomed match, the registered one with the
    smallest residual wins, and when none registers, the reason says what each found."""
    typical = float(np.median(residuals)) if residuals else float("inf")
    if config.rezoom and history and _zooming(history[-1], config):
        guess = _rezoom(prev, cur, history[-1], config, "predicted")
        if guess.ok and guess.residual_sad <= config.correction_sad_ratio * typical:
            return guess
    if config.predict and history and residuals:
        guess = register_pair(prev, cur, config, init=history[-1])
        if guess.ok and guess.residual_sad <= config.correction_sad_ratio * typical:
            return guess
    result = register_pair(prev, cur, config)
    if result.status is not PairStatus.NO_OVERLAP:
        if config.rezoom and result.ok and _zooming(result.theta, config):
            alt = _rezoom(prev, cur, result.theta, config, "from the full search")
            if alt.ok and alt.residual_sad < result.residual_sad:
                result = alt
        if config.wide_init and result.residual_sad > config.correction_sad_ratio * typical:
            # still doubtful (low texture, where the blocks can lock on a wrong motion: a
            # lake under sky, 7 px off with 3x the typical residual; a fast step over
            # test-sphere's gradients read as a zoom of 1.06 and re-zoomed, 20 px off with
            # twice the typical residual): the features decide
            alt = register_wide(prev, cur, config)
            if alt.ok and alt.residual_sad < result.residual_sad:
                return alt
        return result
    # no overlap within the search window: re-zooming from no motion (a zoom step too
    # large for the blocks), and the wide-baseline start (a step beyond the coarsest
    # level's search window, stills taken while turning); the smaller residual wins
    tried = []
    if config.wide_init and history:
        # and from the previous pair's motion: a frame of a few lines on smooth gradients
        # (test-sphere) had too few textured blocks for the full search at a 6 px step,
        # and the features' similarity, of scale 0.82, was 22 px off; from the previous
        # motion, 0.8 px
        tried.append(register_pair(prev, cur, config, init=history[-1]))
    if config.rezoom:
        tried.append(_rezoom(prev, cur, result.theta, config, "from the full search"))
    if config.wide_init:
        tried.append(register_wide(prev, cur, config))
    good = [r for r in tried if r.ok]
    if good:
        return min(good, key=lambda r: r.residual_sad)
    reasons = [result.reason] + [r.reason for r in tried[-1:] if config.wide_init]
    return replace(result, reason="; ".join(reasons))


def _scaled(theta: Similarity, k: float) -> Similarity:
    """``theta`` as if the camera moved ``k`` times as far (translation and roll times k,
    scale to the power k): a motion over one gap read over another."""
    return Similarity(theta.tu * k, theta.tv * k, theta.alpha * k, theta.s**k)


def _reach(theta: Similarity, width: int) -> float:
    """How far (px) a motion moves the frame's content: the translation, and what the roll
    and the scale add at the frame's side."""
    return math.hypot(theta.tu, theta.tv) + (abs(theta.alpha) + abs(math.log(theta.s))) * width / 2


#: input frames after a pair that zoomed during which every frame is registered: a zoom's
#: hold (the camera still, magnified) is part of the zoom, whose frames §5 all measures
_ZOOM_CALM_FRAMES = 30


def _zooms(result: PairResult, config: MotionConfig) -> bool:
    """Whether a registered pair changes scale by more than a quarter of the re-zooming
    threshold (a pan's own perspective changes it by far less)."""
    return result.ok and abs(math.log(result.theta.s)) > 0.25 * math.log(config.rezoom_min_scale)


def _next_gap(result: PairResult, gap: int, width: int, config: MotionConfig) -> int:
    """How many input frames on the next registered frame is (the frame stride).

    The pair just registered moved ``_reach / gap`` px a frame; the next frame registered
    is the one about ``stride_frac`` widths on, at most ``max_stride`` frames. A pair
    that did not register or was corrected goes back to every frame: a doubtful stretch
    is where the detail is needed (as is a zoom: see the caller).
    """
    if config.stride_frac <= 0 or not result.ok or result.corrected:
        return 1
    per_frame = _reach(result.theta, width) / gap
    room = config.stride_frac * width / max(per_frame, 1e-6)
    return int(min(max(1, math.floor(room)), config.max_stride))


def estimate_motion(
    frames: Iterable,
    config: MotionConfig = MotionConfig(),
    progress: Callable[[int], None] | None = None,
    debug_dir: Path | None = None,
) -> Iterator[FrameMotion]:
    """Register the frames in order, each to the frame registered before it, streaming.

    With the frame stride (``config.stride_frac`` > 0) a frame is registered only when the
    camera has moved about ``stride_frac`` of the frame width since the last one (judged
    from the last pair's motion, at most ``max_stride`` frames on): a slow pan costs what
    its turn does, not what its frame count does. The frames in between are not prepared
    and yield nothing (the next registered frame lists them as ``skipped``); the last
    frame of the stream is always registered. When a pair over a gap fails, is corrected,
    or has a residual well above the recent pairs of its gap, the frames of that gap are
    registered one by one instead (they are held until then).

    Parameters
    ----------
    frames : iterable of Frame (``.index``, ``.image``) or of ndarray
        Frames in order; only two (and, with the frame stride, those of one stride) are held
        at a time, so memory stays flat.
    config : MotionConfig
    progress : callable, optional
        Called with the number of input frames dealt with after every registered one.
    debug_dir : Path, optional
        Where numbered per-pair debug images are written (see :mod:`dmpano.motion.debug`).

    Yields
    ------
    FrameMotion
        One per registered frame: its input ``index`` and its motion to the frame
        registered before it; the first has status ``FIRST`` and the identity.
    """
    prev: Prepared | None = None
    prev_image = None
    prev_n = 0  # stream position of ``prev``
    history: deque = deque(maxlen=config.correction_window)  # motions per input frame
    # (gap, residual) of the recent pairs: a pair's residual grows with its gap (the
    # similarity's error at the frame's sides), so a pair is judged against its own gap's
    residuals: deque = deque(maxlen=config.correction_window)
    gap_next = 1
    zoomed_at = -_ZOOM_CALM_FRAMES  # stream position of the last pair that zoomed
    held: list = []  # (stream position, frame) skipped since ``prev``
    stream = iter(enumerate(frames))
    todo: list = []
    while True:
        if todo:
            n, frame = todo.pop(0)
        else:
            item = next(stream, None)
            if item is None:
                if not held:
                    return
                # the stream's last frame is always registered (the rest of its gap stays
                # held, for the one-by-one fallback)
                (n, frame), held = held[-1], held[:-1]
            else:
                n, frame = item
                if prev is not None and n - prev_n < gap_next:
                    held.append((n, frame))
                    continue
        index = getattr(frame, "index", n)
        image = getattr(frame, "image", frame)
        cur = prepare(image, config)
        gap = n - prev_n
        if prev is None:
            result = PairResult(theta=Similarity(), to_prev=np.eye(3), status=PairStatus.FIRST)
        else:
            if cur.grey.shape != prev.grey.shape:
                from dmpano.errors import InputError

                raise InputError(
                    f"frame {index} is {cur.width}x{cur.height} but earlier frames are "
                    f"{prev.width}x{prev.height}; all frames must have one size"
                )
            seen = deque((_scaled(t, gap) for t in history), maxlen=history.maxlen)
            sads = deque(r for g, r in residuals if g == gap)
            result = _register(prev, cur, seen, sads, config)
            result = correct(prev, cur, result, seen, sads, config)
            typical = float(np.median(sads)) if sads else float("inf")
            doubtful = result.residual_sad > config.correction_sad_ratio * typical
            if gap > 1 and (
                not result.ok or result.corrected or doubtful or _zooms(result, config)
            ):
                # a pair over a gap that needed help, whose residual is well above the
                # recent ones, or that zooms (every frame of a zoom is registered, §5):
                # the gap's frames one by one instead
                todo = [*held, (n, frame), *todo]
                held, gap_next = [], 1
                continue
            if result.ok:
                history.append(_scaled(result.theta, 1.0 / gap))
                residuals.append((gap, result.residual_sad))
            if debug_dir is not None:
                from dmpano.motion.debug import write_pair_debug

                write_pair_debug(debug_dir, index, prev_image, image, result)
        skipped = tuple(getattr(f, "index", k) for k, f in held)
        held = []
        if prev is not None and _zooms(result, config):
            zoomed_at = n
        gap_next = 1
        if prev is not None and n - zoomed_at >= _ZOOM_CALM_FRAMES:
            gap_next = _next_gap(result, gap, cur.width, config)
        yield FrameMotion(index, result, frame=cur, image=image, skipped=skipped)
        if progress is not None:
            progress(max(gap, 1))
        prev, prev_image, prev_n = cur, image, n


def motion_to_json(
    motions: Iterable[FrameMotion], source: dict, config: MotionConfig | None = None
) -> dict:
    """The ``motion.json`` document.

    ``frames[i].to_prev`` maps pixel (x, y, 1) of frame i to the previous entry's frame
    (the identity for the first frame and for pairs that could not be registered; their
    ``status`` and ``reason`` say why). The entries are the registered frames: with the
    frame stride, ``skipped`` lists the input frames between an entry and the one before
    it that were not registered.
    """
    out = []
    for fm in motions:
        r = fm.result
        tu, tv, alpha, s = r.theta.as_tuple()
        out.append(
            {
                "index": int(fm.index),
                "to_prev": [[float(x) for x in row] for row in np.asarray(r.to_prev)],
                "params": {"tu": tu, "tv": tv, "alpha": alpha, "s": s},
                "confidence": float(r.confidence),
                "residual_sad": float(r.residual_sad),
                "corrected": bool(r.corrected),
                "gain": float(r.gain),
                "status": r.status.value,
                "reason": r.reason,
            }
        )
        if fm.skipped:
            out[-1]["skipped"] = [int(i) for i in fm.skipped]
    doc = {"format": "dmpano-motion", "version": 1, "source": source, "frames": out}
    if config is not None:
        doc["config"] = config.to_dict()
    return doc
