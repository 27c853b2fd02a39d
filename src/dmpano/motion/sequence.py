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
    doubtful residual, also gets the wide-baseline start
    (:func:`dmpano.motion.wide.register_wide`); of it and the re-zoomed match, the
    registered one with the smaller residual wins, and when neither registers, the reason
    says what each found."""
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
                return alt
        if config.wide_init and result.residual_sad > config.correction_sad_ratio * typical:
            # still doubtful (low texture, where the blocks can lock on a wrong motion: a
            # lake under sky, 7 px off with 3x the typical residual): the features decide
            alt = register_wide(prev, cur, config)
            if alt.ok and alt.residual_sad < result.residual_sad:
                return alt
        return result
    # no overlap within the search window: re-zooming from no motion (a zoom step too
    # large for the blocks), and the wide-baseline start (a step beyond the coarsest
    # level's search window, stills taken while turning); the smaller residual wins
    tried = []
    if config.rezoom:
        tried.append(_rezoom(prev, cur, result.theta, config, "from the full search"))
    if config.wide_init:
        tried.append(register_wide(prev, cur, config))
    good = [r for r in tried if r.ok]
    if good:
        return min(good, key=lambda r: r.residual_sad)
    reasons = [result.reason] + [r.reason for r in tried[-1:] if config.wide_init]
    return replace(result, reason="; ".join(reasons))


def estimate_motion(
    frames: Iterable,
    config: MotionConfig = MotionConfig(),
    progress: Callable[[int], None] | None = None,
    debug_dir: Path | None = None,
) -> Iterator[FrameMotion]:
    """Register every frame to its predecessor, streaming.

    Parameters
    ----------
    frames : iterable of Frame (``.index``, ``.image``) or of ndarray
        Frames in order; only two are held at a time, so memory stays flat.
    config : MotionConfig
    progress : callable, optional
        Called with 1 after every frame.
    debug_dir : Path, optional
        Where numbered per-pair debug images are written (see :mod:`dmpano.motion.debug`).

    Yields
    ------
    FrameMotion
        One per input frame; the first has status ``FIRST`` and the identity.
    """
    prev: Prepared | None = None
    prev_image = None
    history: deque = deque(maxlen=config.correction_window)
    residuals: deque = deque(maxlen=config.correction_window)
    for n, frame in enumerate(frames):
        index = getattr(frame, "index", n)
        image = getattr(frame, "image", frame)
        cur = prepare(image, config)
        if prev is None:
            result = PairResult(theta=Similarity(), to_prev=np.eye(3), status=PairStatus.FIRST)
        else:
            if cur.grey.shape != prev.grey.shape:
                from dmpano.errors import InputError

                raise InputError(
                    f"frame {index} is {cur.width}x{cur.height} but earlier frames are "
                    f"{prev.width}x{prev.height}; all frames must have one size"
                )
            result = _register(prev, cur, history, residuals, config)
            result = correct(prev, cur, result, history, residuals, config)
            if result.ok:
                history.append(result.theta)
                residuals.append(result.residual_sad)
            if debug_dir is not None:
                from dmpano.motion.debug import write_pair_debug

                write_pair_debug(debug_dir, index, prev_image, image, result)
        yield FrameMotion(index=index, result=result, frame=cur)
        if progress is not None:
            progress(1)
        prev, prev_image = cur, image


def motion_to_json(
    motions: Iterable[FrameMotion], source: dict, config: MotionConfig | None = None
) -> dict:
    """The ``motion.json`` document.

    ``frames[i].to_prev`` maps pixel (x, y, 1) of frame i to the previous frame (the
    identity for the first frame and for pairs that could not be registered; their
    ``status`` and ``reason`` say why).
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
    doc = {"format": "dmpano-motion", "version": 1, "source": source, "frames": out}
    if config is not None:
        doc["config"] = config.to_dict()
    return doc
