"""Registration of one frame pair: §2.2 matching and fitting inside the §3.1 outer loop."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from dmpano.errors import check_param
from dmpano.geometry import Similarity, affine_inverse, centring
from dmpano.motion.blockmatch import Grid, build_pyramid, coarsest_level, match_hierarchy
from dmpano.motion.config import MotionConfig
from dmpano.motion.refine import BandModel, band_model, refine_direct, x_energy
from dmpano.motion.result import PairResult, PairStatus
from dmpano.motion.robust import block_aperture, block_gradient, confidence, robust_similarity


@dataclass
class Prepared:
    """A frame ready for matching, as reference or as current; built once per frame.

    A frame larger than the working size (:func:`working_size`) is matched shrunk: ``grey``
    and ``pyr`` are then at the working resolution, while :attr:`width` and
    :attr:`height` stay the frame's own, the pixels every motion in and out of
    :func:`register_pair`, :func:`refine_motion` and :func:`residual` is expressed in.

    Attributes
    ----------
    grey : ndarray, shape (h, w), uint8
        The grey frame at the working resolution (``h, w`` = ``H, W`` when not shrunk).
    pyr : list of ndarray, uint8
        Gaussian pyramid, level 0 = ``grey``.
    full_size : (int, int) or None
        ``(W, H)`` of the frame as read; None when it is ``grey``'s size.
    """

    grey: np.ndarray
    pyr: list[np.ndarray]
    full_size: tuple[int, int] | None = None
    _grad: dict = field(default_factory=dict)
    _aperture: dict = field(default_factory=dict)
    _bands: dict = field(default_factory=dict)
    _floats: dict = field(default_factory=dict)
    _wide: dict = field(default_factory=dict)  #: dmpano.motion.wide's features

    @property
    def width(self) -> int:
        """Width W of the frame as read (full-resolution pixels)."""
        return self.grey.shape[1] if self.full_size is None else self.full_size[0]

    @property
    def height(self) -> int:
        """Height H of the frame as read (full-resolution pixels)."""
        return self.grey.shape[0] if self.full_size is None else self.full_size[1]

    @property
    def shrunk(self) -> bool:
        """Whether the frame is matched at a working resolution below its own."""
        return self.full_size is not None and self.full_size != self.grey.shape[::-1]

    @property
    def to_full(self) -> np.ndarray:
        """3x3 float64 matrix taking a working pixel (x, y, 1) to a full-resolution one.

        With ``kx = W / w`` and ``ky = H / h`` (INTER_AREA's sampling, pixel centres at
        integers): ``x = kx * x_w + (kx - 1) / 2``, i.e. ``u = kx * u_w`` in centred
        coordinates (the image centres coincide).
        """
        h, w = self.grey.shape
        kx, ky = self.width / w, self.height / h
        return np.array([[kx, 0.0, (kx - 1) / 2], [0.0, ky, (ky - 1) / 2], [0.0, 0.0, 1.0]])

    def motion_to_work(self, m_pix: np.ndarray) -> np.ndarray:
        """A full-resolution pixel motion (3, 3) in working pixels (the same if not shrunk)."""
        if not self.shrunk:
            return np.asarray(m_pix, np.float64)
        t = self.to_full
        return affine_inverse(t) @ np.asarray(m_pix, np.float64) @ t

    def motion_to_full(self, m_pix: np.ndarray) -> np.ndarray:
        """A working pixel motion (3, 3) in full-resolution pixels (the same if not shrunk)."""
        if not self.shrunk:
            return np.asarray(m_pix, np.float64)
        t = self.to_full
        return t @ np.asarray(m_pix, np.float64) @ affine_inverse(t)

    def mask_to_work(self, mask: np.ndarray | None) -> np.ndarray | None:
        """A full-resolution (H, W) bool mask at the working resolution (h, w): a working
        pixel is set when at least a quarter of its area is."""
        if mask is None or not self.shrunk:
            return mask
        check_param(
            np.shape(mask) == (self.height, self.width),
            "exclude",
            f"a bool mask of the frame's size ({self.height}, {self.width})",
            np.shape(mask),
        )
        h, w = self.grey.shape
        frac = cv2.resize(np.asarray(mask, np.float32), (w, h), interpolation=cv2.INTER_AREA)
        return frac >= 0.25

    def block_grad(self, grid: Grid, level: int) -> np.ndarray:
        """Mean gradient of every block of ``grid`` on pyramid ``level`` (cached)."""
        key = (level, grid)
        if key not in self._grad:
            self._grad[key] = block_gradient(self.pyr[level], grid.block, grid.ny, grid.nx)
        return self._grad[key]

    def block_aperture(self, grid: Grid, level: int) -> np.ndarray:
        """Every block's :func:`~dmpano.motion.robust.block_aperture` (B, 2, 2), cached."""
        key = (level, grid)
        if key not in self._aperture:
            self._aperture[key] = block_aperture(self.pyr[level], grid.block, grid.ny, grid.nx)
        return self._aperture[key]

    def band(self, level: int, config: MotionConfig) -> BandModel:
        """The direct refinement's centre band on ``level`` (cached): widened
        ``direct_wide_factor`` times when the narrow one has next to no x gradient (a
        smooth gradient crossed by a horizontal line measures the pan by noise alone)."""
        if level not in self._bands:
            frac, sigma = config.direct_band_frac, config.direct_sigma_frac
            model = band_model(self.pyr[level], level, frac, sigma)
            k = config.direct_wide_factor
            if k > 1.0 and x_energy(model) < config.direct_min_x_energy:
                model = band_model(self.pyr[level], level, min(1.0, k * frac), k * sigma)
            self._bands[level] = model
        return self._bands[level]

    def as_float(self, level: int) -> np.ndarray:
        """Level ``level`` as float32 (cached)."""
        if level not in self._floats:
            self._floats[level] = self.pyr[level].astype(np.float32)
        return self._floats[level]


def to_grey(image: np.ndarray) -> np.ndarray:
    """Grey uint8 (H, W) of a BGR (H, W, 3) or grey (H, W) uint8 image."""
    if image.ndim == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return image


def working_size(width: int, height: int, max_side: int, whole: bool = False) -> tuple[int, int]:
    """The size ``(w, h)`` a ``width x height`` frame is worked at: its own, or shrunk
    (aspect kept, INTER_AREA) so that its longer side is at most ``max_side`` (0: never
    shrunk); with ``whole``, by the smallest whole factor that does it.

    The one place that decides a working resolution: :func:`prepare` registers frames
    at ``MotionConfig.work_max_side`` by a whole factor (a 1600 x 900 frame at 800 x 450,
    a 6000 x 4000 still at 1200 x 800: the cost of a frame of that size, the block
    matching's search windows, thresholds and the similarity's keystone error in the
    pixels the method is tuned for, and INTER_AREA's fast path), and the build reads its
    frames at ``BuildConfig.frame_max_side`` (:func:`dmpano.pipeline.run_pipeline`).
    """
    if max_side <= 0 or max(width, height) <= max_side:
        return width, height
    k = max(width, height) / max_side
    if whole:
        k = math.ceil(k)
        return max(1, width // k), max(1, height // k)
    return max(1, round(width / k)), max(1, round(height / k))


def prepare(image: np.ndarray, config: MotionConfig = MotionConfig()) -> Prepared:
    """Grey conversion, working resolution and pyramid of one frame.

    Parameters
    ----------
    image : ndarray, shape (H, W, 3) BGR or (H, W), uint8
        The frame as read. A frame larger than :func:`working_size` is shrunk with
        INTER_AREA; the :class:`Prepared` remembers its full size, and every motion in
        and out of this module stays in full-resolution pixels.
    """
    check_param(
        isinstance(image, np.ndarray) and image.dtype == np.uint8 and image.ndim in (2, 3),
        "image",
        "a uint8 array of shape (H, W) or (H, W, 3)",
        getattr(image, "shape", type(image)),
    )
    grey = to_grey(image)
    full = grey.shape[::-1]
    size = working_size(*full, config.work_max_side, whole=True)
    if size != full:
        grey = cv2.resize(grey, size, interpolation=cv2.INTER_AREA)
    grey = np.ascontiguousarray(grey)
    h, w = grey.shape
    levels = 1 + max(
        coarsest_level(w, h, config.block_size, config.coarse_size_factor),
        config.refine_start_level,
        config.direct_level,
    )
    return Prepared(
        grey=grey, pyr=build_pyramid(grey, levels), full_size=None if size == full else full
    )


def prepare_like(grey: np.ndarray, like: Prepared, config: MotionConfig) -> Prepared:
    """A grey image at ``like``'s working resolution (h, w) uint8, prepared as a frame of
    ``like``'s full size (an image warped at the working resolution: motions in and out
    stay in full-resolution pixels); :func:`prepare` of it when ``like`` is not shrunk."""
    if not like.shrunk:
        return prepare(grey, config)
    check_param(
        grey.shape == like.grey.shape,
        "grey",
        f"an image of the working size {like.grey.shape}",
        grey.shape,
    )
    grey = np.ascontiguousarray(grey)
    return Prepared(grey=grey, pyr=build_pyramid(grey, len(like.pyr)), full_size=like.full_size)


def _level_matrix(m_pix: np.ndarray, level: int) -> np.ndarray:
    """A level-0 pixel motion expressed in pixels of ``level`` (x_l = x_0 / 2**l)."""
    s = 2.0**-level
    sc = np.diag([s, s, 1.0])
    return sc @ m_pix @ affine_inverse(sc)


def _warp(
    img: np.ndarray, m_pix: np.ndarray, level: int = 0, border=cv2.BORDER_REFLECT_101, value=0
):
    """``dst(x) = img(M^-1 x)``: the current frame brought onto the reference."""
    h, w = img.shape[:2]
    return cv2.warpAffine(
        img,
        _level_matrix(m_pix, level)[:2],
        (w, h),
        flags=cv2.INTER_LINEAR,
        borderMode=border,
        borderValue=value,
    )


def residual(
    ref: Prepared, cur: Prepared, m_pix: np.ndarray, level: int = 1
) -> tuple[float, float, float]:
    """Mean absolute grey difference over the overlap, the overlap fraction and the gain
    (mean reference / mean warped current).

    ``m_pix`` (3, 3) maps current pixels to reference pixels (full resolution). Computed at
    working pyramid ``level`` (half the working resolution by default) after warping the
    current frame.
    """
    return _residual(ref, cur, ref.motion_to_work(m_pix), level)


def _residual(
    ref: Prepared, cur: Prepared, m_pix: np.ndarray, level: int = 1
) -> tuple[float, float, float]:
    """:func:`residual` of a motion in working pixels."""
    level = min(level, len(ref.pyr) - 1)
    warped = _warp(cur.as_float(level), m_pix, level, cv2.BORDER_CONSTANT, -1e9)
    valid = (warped > -1.0).view(np.uint8)
    n = cv2.countNonZero(valid)
    if n == 0:
        return float("inf"), 0.0, 1.0
    # masked means in OpenCV: no copies of the overlap (a millisecond a pair at 384x288)
    gain = cv2.mean(ref.pyr[level], valid)[0] / max(cv2.mean(warped, valid)[0], 1e-3)
    mad = cv2.mean(cv2.absdiff(warped, ref.as_float(level)), valid)[0]
    return mad, n / valid.size, gain


#: with an exclusion mask, a block is dropped when more than this fraction of it is
#: excluded (the direct refinement ignores the excluded pixels themselves)
EXCLUDE_BLOCK_FRAC = 0.5
#: a block whose aperture weighs an image axis at most this much lies on an edge along
#: that axis (within about 18°): its match may run to the search window's edge there
EDGE_AXIS_WEIGHT = 0.1
#: a pair with fewer textured blocks than this fraction of the grid at the finest
#: matched level is matched one level finer (with the aperture on)
FINER_TEXTURED_FRAC = 0.25


def _identity_result(status: PairStatus, reason: str, **kw) -> PairResult:
    return PairResult(theta=Similarity(), to_prev=np.eye(3), status=status, reason=reason, **kw)


def register_pair(
    ref: Prepared | np.ndarray,
    cur: Prepared | np.ndarray,
    config: MotionConfig = MotionConfig(),
    init: Similarity | None = None,
    exclude: np.ndarray | None = None,
) -> PairResult:
    """Register the current frame to the reference frame.

    Steps: hierarchical block matching from the coarsest level (§2.2 steps 1-2; skipped
    when ``init`` is given, as in match correction), confidence (eq. 8) and robust fit
    (eq. 9-11); then ``refine_cycles`` times: warp the current frame (eq. 14), re-match
    from ``refine_start_level``, weight with the centre-column Gaussian (eq. 15), fit and
    accumulate (eq. 16-18); finally, if enabled, the direct refinement on the centre band.

    A frame larger than the working size is registered at the working resolution
    (:func:`prepare`); ``init``, ``exclude`` and the result are all in the frame's own
    (full-resolution) pixels.

    Parameters
    ----------
    ref, cur : Prepared or ndarray (H, W[, 3]) uint8
        The reference (previous) and current frame, of equal size.
    config : MotionConfig
    init : Similarity, optional
        Initial motion current -> reference (centred coordinates, full-resolution pixels).
    exclude : ndarray, shape (H, W), bool, optional
        Reference pixels to ignore (moving objects): blocks mostly on them get no weight,
        and the direct refinement gives the pixels themselves none.

    Returns
    -------
    PairResult
        ``to_prev`` and ``theta`` in full-resolution pixels. Never raises for an
        unregistrable pair: the status says why.
    """
    ref = ref if isinstance(ref, Prepared) else prepare(ref, config)
    cur = cur if isinstance(cur, Prepared) else prepare(cur, config)
    check_param(
        ref.grey.shape == cur.grey.shape and (ref.width, ref.height) == (cur.width, cur.height),
        "cur",
        f"a frame of the reference's size {ref.width}x{ref.height}",
        f"{cur.width}x{cur.height}",
    )
    if not ref.shrunk:
        return _register_work(ref, cur, config, init, exclude)
    h, w = ref.grey.shape
    if init is not None:
        m = ref.motion_to_work(init.pixel_matrix(ref.width, ref.height))
        init = Similarity.from_pixel_matrix(m, w, h)
    result = _register_work(ref, cur, config, init, ref.mask_to_work(exclude))
    return _result_to_full(result, ref)


def _result_to_full(result: PairResult, frame: Prepared) -> PairResult:
    """A PairResult of working pixels in the full-resolution pixels of ``frame``."""
    if not result.ok:
        return result
    m = frame.motion_to_full(result.to_prev)
    return replace(
        result,
        theta=Similarity.from_pixel_matrix(m, frame.width, frame.height),
        to_prev=m,
        diagnostics=_diagnostics_to_full(result.diagnostics, frame),
    )


def _theta_to_full(theta: Similarity, frame: Prepared) -> Similarity:
    h, w = frame.grey.shape
    m = frame.motion_to_full(theta.pixel_matrix(w, h))
    return Similarity.from_pixel_matrix(m, frame.width, frame.height)


def _band_info_to_full(info: dict, k: np.ndarray) -> dict:
    """:func:`~dmpano.motion.refine.band_information` of working pixels in full-resolution
    ones: points scale by ``k = (kx, ky)``, the displacement tensor by ``1 / (ki kj)``."""
    return {"points": info["points"] * k, "weights": info["weights"] / np.outer(k, k)}


def _diagnostics_to_full(diag: dict, frame: Prepared) -> dict:
    """Block centres, displacements, fitted motions and band information of a working-
    resolution registration, in full-resolution pixels (for the debug images, the report
    and the rotation model)."""
    k = np.diag(frame.to_full)[:2]
    out = dict(diag)
    if "centres" in diag:  # centred coordinates: u = kx u_w
        out["centres"] = diag["centres"] * k
    if "block" in diag:
        out["block"] = diag["block"] * float(k.mean())
    for key in ("initial",):
        if key in diag:
            out[key] = {
                **diag[key],
                "disp": diag[key]["disp"] * k,
                "theta": _theta_to_full(diag[key]["theta"], frame),
            }
    if "cycles" in diag:
        out["cycles"] = [
            {**c, "disp": c["disp"] * k, "theta": _theta_to_full(c["theta"], frame)}
            for c in diag["cycles"]
        ]
    if "band_info" in diag:
        out["band_info"] = _band_info_to_full(diag["band_info"], k)
    out["working_size"] = frame.grey.shape[::-1]
    return out


def _register_work(
    ref: Prepared,
    cur: Prepared,
    config: MotionConfig,
    init: Similarity | None,
    exclude: np.ndarray | None,
) -> PairResult:
    """:func:`register_pair` at the working resolution: every motion in working pixels."""
    h, w = ref.grey.shape
    b = config.block_size
    lm = min(config.match_finest_level, len(ref.pyr) - 1)
    unit = 2.0**lm  # level-0 pixels per pixel of the finest matched level
    grid = Grid.for_image(ref.pyr[lm].shape, b)
    grad = ref.block_grad(grid, lm)
    textured = grad >= config.min_gradient
    if lm > 0 and config.aperture and textured.sum() < FINER_TEXTURED_FRAC * grid.count:
        # texture too thin for the coarser level's blocks (grid lines, wires, a horizon
        # on a smooth field: a line a pixel wide loses half its gradient per octave); the
        # pair is matched one level finer, where it still shows
        lm -= 1
        unit = 2.0**lm
        grid = Grid.for_image(ref.pyr[lm].shape, b)
        grad = ref.block_grad(grid, lm)
        textured = grad >= config.min_gradient
    if grad.max() < config.min_gradient or textured.sum() < min(config.min_blocks, grid.count):
        return _identity_result(
            PairStatus.LOW_TEXTURE,
            f"only {int(textured.sum())} of {grid.count} blocks have texture "
            f"(mean gradient >= {config.min_gradient:g})",
        )
    # the current frame too: a blank one (a lens cap, a flash) "registered" with the
    # identity and a huge residual, since the reference's blocks all match a flat field
    cur_textured = int((cur.block_grad(grid, lm) >= config.min_gradient).sum())
    if cur_textured < min(config.min_blocks, grid.count):
        return _identity_result(
            PairStatus.LOW_TEXTURE,
            f"the current frame has only {cur_textured} of {grid.count} blocks with texture "
            f"(mean gradient >= {config.min_gradient:g})",
        )
    keep = np.ones(grid.count, bool)
    if exclude is not None:
        side = int(b * unit)
        ex = exclude[: grid.ny * side, : grid.nx * side].reshape(grid.ny, side, grid.nx, side)
        keep = ~(ex.mean(axis=(1, 3)) > EXCLUDE_BLOCK_FRAC).ravel()
    cent = centring(w, h)
    cinv = affine_inverse(cent)
    cref = grid.centres() * unit + cent[:2, 2]  # block centres, level-0 centred coordinates
    sigma = config.centre_sigma_frac * w
    texture_w = keep & textured
    aperture = ref.block_aperture(grid, lm) if config.aperture else None

    def textured_at(level: int, level_grid: Grid) -> np.ndarray:
        return ref.block_grad(level_grid, level) >= config.min_gradient

    diag: dict = {"block": b * unit, "centres": cref, "cycles": []}

    def fit_blocks(match, m_prev, centre: bool):
        """Eq. 8 weights (``centre``: times eq. 15's h) and the robust fit of one pass."""
        disp = match.disp * unit
        minv = affine_inverse(m_prev)
        src = (cref + disp) @ minv[:2, :2].T + minv[:2, 2]  # u_i in the current frame
        half = b * unit / 2.0
        inside = (np.abs(src[:, 0]) <= (w - 1) / 2.0 - half) & (
            np.abs(src[:, 1]) <= (h - 1) / 2.0 - half
        )
        valid, ap = match.valid, aperture
        if aperture is not None:
            # a minimum on the window's edge along a straight edge's own direction (a
            # vertical edge's y) leaves that component unmeasured: it is dropped from
            # the block's aperture, the rest of the match kept
            open_x = match.edge_x & (aperture[:, 0, 0] <= EDGE_AXIS_WEIGHT)
            open_y = match.edge_y & (aperture[:, 1, 1] <= EDGE_AXIS_WEIGHT)
            valid = match.inside & (~match.edge_x | open_x) & (~match.edge_y | open_y)
            valid &= ~(open_x & open_y)
            ap = aperture.copy()
            ap[open_x, 0, :] = ap[open_x, :, 0] = 0.0
            ap[open_y, 1, :] = ap[open_y, :, 1] = 0.0
        w0 = confidence(match.sad, grad, b, config.kappa) * (valid & inside & texture_w)
        if centre:
            w0 = w0 * np.exp(-0.5 * (src[:, 0] / sigma) ** 2)  # eq. 15, h at u_i
        f = robust_similarity(
            cref, cref + disp, w0, config.epsilon, config.max_iter, config.hard_reject, ap
        )
        return f, disp

    eye = np.eye(3)
    fit = None
    if init is None:
        lvl = coarsest_level(w, h, b, config.coarse_size_factor)
        shape = ref.pyr[lvl].shape
        rad = (
            max(1, round(config.coarse_search_frac * shape[1] / 2)),
            max(1, round(config.coarse_search_frac * shape[0] / 2)),
        )
        _, match = match_hierarchy(
            ref.pyr,
            cur.pyr,
            b,
            lvl,
            rad,
            config.fine_radius,
            config.subpixel,
            finest_level=lm,
            textured=textured_at if config.inherit_textured else None,
        )
        fit, disp = fit_blocks(match, eye, centre=False)
        if fit is None:
            return _identity_result(PairStatus.NO_OVERLAP, "no block match agrees with any motion")
        m = fit.theta.matrix()
        diag["initial"] = {"disp": disp, "weights": fit.weights, "theta": fit.theta}
        cycles = config.refine_cycles
        start = max(config.refine_start_level, lm)
    else:
        m = init.matrix()
        cycles = max(1, config.refine_cycles)
        # a start from a known motion: the re-match begins where the remaining displacement
        # is detectable (§3.1), here init_level
        start = max(min(config.init_level, len(ref.pyr) - 1), lm)
    for cycle in range(cycles):
        warped = _warp(cur.grey, cinv @ m @ cent)
        wpyr = build_pyramid(warped, start + 1)
        _, match = match_hierarchy(
            ref.pyr,
            wpyr,
            b,
            start,
            (config.fine_radius, config.fine_radius),
            config.fine_radius,
            config.subpixel,
            finest_level=lm,
            textured=textured_at if config.inherit_textured else None,
        )
        # a start from a known motion is still the pair's initial match (eq. 8 weights);
        # only the re-match cycles after it favour the centre column (eq. 15)
        step, disp = fit_blocks(match, m, centre=init is None or cycle > 0)
        if step is None:
            break
        fit = step
        m = step.theta.matrix() @ m  # eq. 16-18
        diag["cycles"].append({"disp": disp, "weights": step.weights, "theta": step.theta})
    if fit is None:
        return _identity_result(PairStatus.NO_OVERLAP, "no block match agrees with any motion")
    live = fit.weights > 0
    inliers = live & (fit.residuals < max(2.0, 2.0 * fit.rho))
    m_pix = cinv @ m @ cent
    if config.direct_refine:
        # the block fit's information on scale and rotation, in the increment's parameters
        # (p0, p1), which change (a, b) by (-p0, p1) to first order. Translation is left to
        # the band: the blocks' keystone error makes their translation information a lie
        # (bench: a full prior costs synthetic accuracy, none leaves a sky band unsteady)
        prior = np.zeros((4, 4))
        flip = np.array([-1.0, 1.0])
        prior[:2, :2] = fit.info[:2, :2] * np.outer(flip, flip) * config.direct_prior
        band_info: dict = {}
        good = inliers | (~textured & keep)
        m_pix = _direct(ref, cur, m_pix, good, grid, unit, config, prior, band_info, exclude)
        if band_info:
            diag["band_info"] = band_info
    mad, overlap, _ = _residual(ref, cur, m_pix)
    # the exposure ratio at the working resolution: at half of it the ratio came out
    # biased by about +0.1 % a pair on a real pan (winter.mp4: 0.19 % at level 1, 0.007 %
    # at level 0, same pairs), which 600 frames of an open pan compound into 1.8x
    gain = _residual(ref, cur, m_pix, level=0)[2]
    if overlap < config.min_overlap_frac:
        return _identity_result(
            PairStatus.NO_OVERLAP,
            f"the frames overlap by {100 * overlap:.0f}% (< {100 * config.min_overlap_frac:.0f}%)",
            residual_sad=mad,
        )
    if inliers.sum() < max(
        min(config.min_blocks, grid.count), config.min_inlier_frac * texture_w.sum()
    ):
        return _identity_result(
            PairStatus.NO_OVERLAP,
            f"only {int(inliers.sum())} of {int(texture_w.sum())} textured blocks "
            "follow one motion",
            residual_sad=mad,
        )
    diag["inliers"] = inliers
    return PairResult(
        theta=Similarity.from_pixel_matrix(m_pix, w, h),
        to_prev=m_pix,
        status=PairStatus.OK,
        confidence=float(fit.weights.sum() / max(1, grid.count)),
        residual_sad=mad,
        gain=gain,
        diagnostics=diag,
    )


def _direct(
    ref: Prepared,
    cur: Prepared,
    m_pix: np.ndarray,
    good: np.ndarray,
    grid: Grid,
    unit: float,
    config: MotionConfig,
    prior: np.ndarray | None = None,
    info_out: dict | None = None,
    exclude: np.ndarray | None = None,
) -> np.ndarray:
    """Direct refinement on ``direct_levels`` levels, coarse to fine, ending at ``direct_level``.

    ``good`` flags the reference blocks that may pull on the motion (inliers of the robust
    fit, and untextured ones that carry no signal anyway); ``exclude`` (H, W) bool, the
    reference pixels that may not (moving objects).
    """
    top = min(config.direct_level + config.direct_levels - 1, len(ref.pyr) - 1)
    side = int(grid.block * unit)
    blockmask = good.reshape(grid.ny, grid.nx).astype(np.float32)
    full = np.ones(ref.grey.shape, np.float32)
    full[: grid.ny * side, : grid.nx * side] = cv2.resize(
        blockmask, (grid.nx * side, grid.ny * side), interpolation=cv2.INTER_NEAREST
    )
    if exclude is not None:
        full[exclude] = 0.0
    prior = prior if config.direct_prior > 0 else None
    return _refine_levels(ref, cur, m_pix, top, config, full, prior, info_out)[0]


def _refine_levels(
    ref: Prepared,
    cur: Prepared,
    m_pix: np.ndarray,
    top: int,
    config: MotionConfig,
    mask: np.ndarray | None = None,
    prior: np.ndarray | None = None,
    info_out: dict | None = None,
) -> tuple[np.ndarray, float]:
    """The direct refinement from level ``top`` down to ``direct_level``.

    ``mask`` (level-0 size, float32) weights the reference's pixels; it is resized per
    level. Returns the refined level-0 motion and the last band residual (grey levels);
    ``info_out`` gets the finest level's :func:`~dmpano.motion.refine.band_information`.
    """
    mad = float("nan")
    for lv in range(top, config.direct_level - 1, -1):
        level_mask = mask
        if mask is not None and lv > 0:
            hl, wl = ref.pyr[lv].shape
            level_mask = cv2.resize(mask, (wl, hl), interpolation=cv2.INTER_NEAREST)
        m_new, mad = refine_direct(
            cur.band(lv, config),
            ref.as_float(lv),
            m_pix,
            level_mask,
            config.direct_iters_for(ref.grey.shape[1]),
            config.direct_rho_min,
            prior,
            info_out if lv == config.direct_level else None,
        )
        if np.all(np.isfinite(m_new)):
            m_pix = m_new
    return m_pix, mad


def refine_motion(
    ref: Prepared,
    cur: Prepared,
    m_pix: np.ndarray,
    config: MotionConfig = MotionConfig(),
    info_out: dict | None = None,
    exclude: np.ndarray | None = None,
    *,
    exclude_work: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    """Refine a predicted motion (current -> reference, pixels) by the direct centre-band
    refinement alone, with no block matching: for pairs whose motion is already known to a
    pixel or two (long-range links of the mosaic), so it starts one level higher.

    ``m_pix``, the result and ``info_out`` are in full-resolution pixels (the refinement
    itself runs at the working resolution, see :func:`prepare`); ``exclude`` (H, W) bool,
    optional: reference pixels to ignore (moving objects); ``exclude_work``: the same at
    the working resolution (h, w), for a caller that warped there.

    Returns
    -------
    (ndarray (3, 3), float)
        The refined motion and the band's mean absolute residual (grey levels).
    """
    top = min(config.direct_level + config.direct_levels, len(ref.pyr) - 1)
    exclude = ref.mask_to_work(exclude) if exclude_work is None else exclude_work
    mask = None if exclude is None else (~np.asarray(exclude, bool)).astype(np.float32)
    info: dict | None = None if info_out is None else {}
    m, mad = _refine_levels(ref, cur, ref.motion_to_work(m_pix), top, config, mask, info_out=info)
    if info_out is not None and info:
        info_out.update(_band_info_to_full(info, np.diag(ref.to_full)[:2]) if ref.shrunk else info)
    return ref.motion_to_full(m), mad
