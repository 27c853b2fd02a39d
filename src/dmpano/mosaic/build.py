"""The 360° panorama from registered frames: strip mosaic (§3.2), rectification of the
unfolded cone (§3.3) and the temporal-median background (§3.4).

Two passes over the frames: the motion pass (which also looks for the closing frame) and
the mosaic pass here, which pastes each frame's central strip into the conic mosaic and
feeds the median background band by band, so memory stays bounded by the panorama's size.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np

from dmpano.geometry import affine_inverse, apply_homography, image_centre
from dmpano.mosaic.closure import Closure
from dmpano.mosaic.cone import ConeGeometry
from dmpano.mosaic.config import MosaicConfig


@dataclass
class MosaicGeometry:
    """Where every frame goes.

    Attributes
    ----------
    width, height : int
        Frame size.
    to_mosaic : ndarray, shape (N, 3, 3)
        ``P_t`` (eq. 19): frame-t pixel -> conic mosaic pixel (frame 0's coordinates).
    gains : ndarray, shape (N,)
        Exposure factor bringing each frame to frame 0's.
    cone : ConeGeometry or None
        The rectification when the circle closed; None for a partial pan.
    focal : float
        Equivalent focal length (px): from the closed turn's length; for a partial pan, the
        caller's estimate (the pairs' pan-induced scale) or ``assumed_hfov_deg``.
    mosaic_origin : (int, int)
        Mosaic coordinate of the conic mosaic image's top-left pixel.
    mosaic_size : (int, int)
        Conic mosaic image width and height.
    closure : Closure or None
    strip_half : ndarray, shape (N,)
        Half width (px) of each frame's strip, blend included.
    """

    width: int
    height: int
    to_mosaic: np.ndarray
    gains: np.ndarray
    cone: ConeGeometry | None
    focal: float
    mosaic_origin: tuple[int, int]
    mosaic_size: tuple[int, int]
    closure: Closure | None
    strip_half: np.ndarray
    residual_before: float = float("nan")
    residual_after: float = float("nan")
    extra: dict = field(default_factory=dict)
    rotations: object = None  #: RotationModel when the panorama is rectified by rotations
    cylinder: object = None  #: its CylinderProjection
    #: (N,) bool, frames kept out of the mosaic and the median (zoomed frames, §5), or None
    excluded: np.ndarray | None = None
    #: (N,) magnification of each frame relative to the base scale (§5), or None (all 1):
    #: ``to_mosaic`` and ``rotations`` place a frame read at base scale
    zoom: np.ndarray | None = None

    @property
    def wraps(self) -> bool:
        if self.cylinder is not None:
            return self.cylinder.wraps
        return self.cone is not None

    @property
    def panorama_size(self) -> tuple[int, int]:
        """(width, height) of the panorama image."""
        if self.cylinder is not None:
            return self.cylinder.width, self.cylinder.height
        if self.cone is not None:
            return self.cone.width, self.cone.height
        return self.mosaic_size

    @property
    def span_deg(self) -> float:
        if self.cylinder is not None:
            return 360.0 if self.cylinder.wraps else math.degrees(self.cylinder.width / self.focal)
        if self.cone is not None:
            return 360.0
        # the pan's extent between the first and the last frame centre, plus one field of view
        c = np.array([image_centre(self.width, self.height)])
        xs = [apply_homography(p, c)[0, 0] for p in self.to_mosaic]
        pan = (max(xs) - min(xs)) / self.focal
        return float(min(360.0, math.degrees(pan + 2 * math.atan(self.width / (2 * self.focal)))))

    def mosaic_to_panorama(self, xy: np.ndarray) -> np.ndarray:
        """Conic mosaic pixels -> panorama pixels (wrapped into [0, width) when it wraps)."""
        xy = np.asarray(xy, dtype=np.float64)
        if self.cone is None:
            return xy - np.asarray(self.mosaic_origin, dtype=np.float64)
        lr = self.cone.mosaic_to_panorama(xy)
        lr[..., 0] = np.mod(lr[..., 0] + 0.5, self.cone.width) - 0.5
        return lr

    def panorama_to_mosaic(self, lr: np.ndarray) -> np.ndarray:
        lr = np.asarray(lr, dtype=np.float64)
        if self.cone is None:
            return lr + np.asarray(self.mosaic_origin, dtype=np.float64)
        return self.cone.panorama_to_mosaic(lr)

    def frame_to_panorama(self, t: int, xy: np.ndarray) -> np.ndarray:
        """Frame-t pixels (N, 2) -> panorama pixels (N, 2)."""
        if self.zoom is not None and self.zoom[t] != 1.0:  # read at base scale (§5)
            c = np.asarray(image_centre(self.width, self.height))
            xy = c + (np.asarray(xy, dtype=np.float64) - c) / self.zoom[t]
        if self.rotations is not None:
            return self.cylinder.to_panorama(self.rotations.frame_to_dirs(t, np.asarray(xy)))
        return self.mosaic_to_panorama(apply_homography(self.to_mosaic[t], np.asarray(xy)))


def _strip_half(to_prev: np.ndarray, config: MosaicConfig) -> np.ndarray:
    """Half width of each frame's strip: half the larger of its pan steps to its neighbours."""
    steps = np.abs(to_prev[:, 0, 2])
    steps[0] = steps[1] if len(steps) > 1 else 0.0
    nxt = np.append(steps[1:], steps[-1])
    return 0.5 * np.maximum(np.maximum(steps, nxt), 2.0) + config.strip_blend + 1.0


def _pan_positions(to_mosaic: np.ndarray, width: int, height: int) -> np.ndarray:
    c = np.array([image_centre(width, height)])
    return np.array([apply_homography(p, c)[0] for p in to_mosaic])


def plan_geometry(
    to_mosaic: np.ndarray,
    to_prev: np.ndarray,
    gains: np.ndarray,
    closure: Closure | None,
    width: int,
    height: int,
    config: MosaicConfig,
    closure_gain: float = 1.0,
    focal: float | None = None,
) -> MosaicGeometry:
    """Everything the mosaic pass needs, from the motions alone (eq. 21-29).

    Parameters
    ----------
    to_mosaic : ndarray (N, 3, 3)
        ``P_t`` of eq. 19.
    to_prev : ndarray (N, 3, 3)
        The pair motions (for the strip widths).
    gains : ndarray (N,)
        Accumulated exposure factors.
    closure : Closure or None
        The head-tail match; None for a pan that does not close.
    closure_gain : float
        Exposure factor that brings frame E (after ``gains``) to frame 0 (1: none).
    focal : float, optional
        Focal length for a partial pan (default: from ``assumed_hfov_deg``); a closing pan
        takes its own from the turn's length.
    """
    cx, _ = image_centre(width, height)
    half = _strip_half(to_prev, config)
    centres = _pan_positions(to_mosaic, width, height)
    direction = 1.0 if centres[-1, 0] >= centres[0, 0] else -1.0
    # the corners of every frame's strip in the mosaic, (4 N, 2)
    corners = np.concatenate(
        [
            apply_homography(
                to_mosaic[t],
                np.array(
                    [[cx - hs, 0], [cx + hs, 0], [cx - hs, height - 1], [cx + hs, height - 1]]
                ),
            )
            for t, hs in enumerate(half)
        ]
    )
    cone = None
    if focal is None:
        focal = config.assumed_focal(width)
    before = after = float("nan")
    gains = np.asarray(gains, dtype=np.float64).copy()
    if closure is not None:
        e = closure.frame
        chain = to_mosaic[e] @ closure.m_e1  # frame 0 pixel -> mosaic one turn later (eq. 23)
        p, q = (cx, 0.0), (cx, height - 1.0)
        p2, q2 = (tuple(apply_homography(chain, np.array([pt]))[0]) for pt in (p, q))
        if direction < 0:  # a leftward pan: the turn runs from P'Q' to PQ, left to right
            p, q, p2, q2 = p2, q2, p, q
        cone = ConeGeometry.from_segments(p, q, p2, q2)
        # rows: extend PQ and P'Q' so that every frame's strip fits (tilt wanders)
        lr = cone.mosaic_to_panorama(corners)
        lo = min(0.0, float(lr[:, 1].min()) - 1.0)
        hi = max(cone.height - 1.0, float(lr[:, 1].max()) + 1.0)
        a, b = (lo + 0.5) / cone.height, (hi + 0.5) / cone.height

        def along(u, v, k):
            return (u[0] + k * (v[0] - u[0]), u[1] + k * (v[1] - u[1]))

        cone = ConeGeometry.from_segments(
            along(cone.p, cone.q, a),
            along(cone.p, cone.q, b),
            along(cone.p2, cone.q2, a),
            along(cone.p2, cone.q2, b),
            height=round(hi - lo + 1),
            ref=(0.5 - a) / (b - a),  # frame 0's centre row on the extended segment
        )
        focal = cone.focal
        # exposure: spread the head-tail mismatch along the turn like the drift
        lam = np.clip((centres[:, 0] - centres[0, 0]) * direction / cone.width, 0.0, None)
        gains = gains * closure_gain**lam
        before, after = _closure_residuals(to_mosaic, closure, cone, width, height, direction)
    # conic mosaic extent: every frame's strip, up to the closing frame when the turn
    # closed (the frames after it see the same turn again: a video of several turns keeps
    # a mosaic of one, and memory does not follow the video's length)
    ext = corners if closure is None else corners[: 4 * (closure.frame + 1)]
    x0, y0 = np.floor(ext.min(axis=0)).astype(int) - 1
    x1, y1 = np.ceil(ext.max(axis=0)).astype(int) + 2
    return MosaicGeometry(
        width=width,
        height=height,
        to_mosaic=to_mosaic,
        gains=gains,
        cone=cone,
        focal=focal,
        mosaic_origin=(int(x0), int(y0)),
        mosaic_size=(int(x1 - x0), int(y1 - y0)),
        closure=closure,
        strip_half=half,
        residual_before=before,
        residual_after=after,
    )


def _closure_residuals(to_mosaic, closure, cone, width, height, direction) -> tuple[float, float]:
    """Head-tail mismatch in pixels, before and after rectification.

    Frame 0's pixels (a grid over its central half) are carried one turn later by the
    chain ``P_E M_E1``. Before: their distance from where a straight, level strip mosaic
    would put them (the same points shifted by one turn along x). After: their distance
    in the rectified panorama from the same points seen in frame 0 (modulo 360°).
    """
    xs = np.linspace(width * 0.25, width * 0.75, 9)
    ys = np.linspace(0, height - 1, 9)
    pts = np.array([[x, y] for x in xs for y in ys])
    late = apply_homography(to_mosaic[closure.frame] @ closure.m_e1, pts)
    shift = np.array([direction * cone.width, 0.0])
    before = float(np.hypot(*(late - pts - shift).T).mean())
    a = cone.mosaic_to_panorama(pts)
    b = cone.mosaic_to_panorama(late)
    d = b - a
    d[:, 0] = np.mod(d[:, 0] + cone.width / 2, cone.width) - cone.width / 2
    return before, float(np.hypot(*d.T).mean())


# ---- the mosaic pass ------------------------------------------------------------------


class _ConeView:
    """Panorama pixels <-> frame pixels through the cone of §3.3 (the paper's rectification):
    panorama -> conic mosaic (eq. 28-29) -> frame t's cylindrical-local coordinates
    (``P_t^-1``) -> its pixels (the strips place columns by arc length, so off-centre columns
    need the pinhole's tangent back, with f from the closure)."""

    def __init__(self, geo: MosaicGeometry, median_frac: float) -> None:
        self.geo = geo
        self.size = geo.panorama_size
        self.half = 0.5 * median_frac * geo.width

    def ranges(self, t: int) -> list[tuple[float, float, int]]:
        geo = self.geo
        w, h = geo.width, geo.height
        cx = (w - 1) / 2.0
        xs = np.linspace(cx - self.half, cx + self.half, 5)
        pts = np.array([[x, y] for x in xs for y in (0, h - 1)])
        mos = apply_homography(geo.to_mosaic[t], pts)
        if geo.cone is None:
            lr = mos - np.asarray(geo.mosaic_origin)
            return [(float(lr[:, 0].min()), float(lr[:, 0].max()), 0)]
        lr = geo.cone.mosaic_to_panorama(mos)
        return _split_turns(float(lr[:, 0].min()), float(lr[:, 0].max()), geo.cone.width)

    def band_data(self, b0: int, b1: int, turn: int) -> np.ndarray:
        ph = self.size[1]
        ll, rr = np.meshgrid(np.arange(b0, b1, dtype=np.float64), np.arange(ph, dtype=np.float64))
        if self.geo.cone is not None:
            ll = ll + turn * self.geo.cone.width
        return self.geo.panorama_to_mosaic(np.stack([ll, rr], axis=-1))

    def frame_map(self, t: int, mos: np.ndarray):
        geo = self.geo
        w, h = geo.width, geo.height
        cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
        f = geo.focal
        inv = affine_inverse(geo.to_mosaic[t])
        c = mos @ inv[:2, :2].T + inv[:2, 2]
        ang = (c[..., 0] - cx) / f
        inside = np.abs(ang) < 1.2
        ang = np.where(inside, ang, 0.0)
        u = f * np.tan(ang)
        v = (c[..., 1] - cy) / np.cos(ang)
        mx, my = u + cx, v + cy
        ok = inside & (np.abs(u) <= self.half) & (my >= 0) & (my <= h - 1) & (mx >= 0)
        ok &= mx <= w - 1
        return mx.astype(np.float32), my.astype(np.float32), ok


class _RotationView:
    """Panorama pixels <-> frame pixels through the cameras' rotations (exact pinhole)."""

    def __init__(self, geo: MosaicGeometry, median_frac: float) -> None:
        self.geo = geo
        self.model = geo.rotations
        self.proj = geo.cylinder
        self.size = (self.proj.width, self.proj.height)
        self.half = 0.5 * median_frac * geo.width

    def centre_column(self, t: int) -> float:
        c = np.array([[(self.geo.width - 1) / 2.0, (self.geo.height - 1) / 2.0]])
        return float(self.proj.to_panorama(self.model.frame_to_dirs(t, c))[0, 0])

    def ranges(self, t: int, half_px: float | None = None) -> list[tuple[float, float, int]]:
        # the frame's region spans about f * atan(half / f) columns either side of its centre
        half = self.half if half_px is None else half_px
        f = self.model.focal
        reach = f * math.atan(half / f) + 2.0
        c = self.centre_column(t)
        if not self.proj.wraps:
            return [(c - reach, c + reach, 0)]
        return _split_turns(c - reach, c + reach, self.proj.width)

    def band_data(self, b0: int, b1: int, turn: int) -> tuple[np.ndarray, np.ndarray]:
        """The directions of panorama columns [b0, b1), kept separable: the horizontal part
        ``(sin yaw, cos yaw)`` per column (2, B) and the height per row (H,)."""
        proj = self.proj
        yaw = proj.yaw0 + np.arange(b0, b1, dtype=np.float64) / proj.focal
        h = (np.arange(self.size[1], dtype=np.float64) - proj.horizon) / proj.focal
        return np.stack([np.sin(yaw), np.cos(yaw)]), h

    def frame_map(self, t: int, dirs: tuple[np.ndarray, np.ndarray], half: float | None = None):
        w, h = self.geo.width, self.geo.height
        sc, rows = dirs
        v = self.model.v[t]
        # camera ray of direction (sin yaw, h, cos yaw): V^T d, an outer sum of a per-column
        # and a per-row part (no (H, B, 3) array)
        cam = [
            (v[0, k] * sc[0] + v[2, k] * sc[1])[None, :].astype(np.float32)
            + (v[1, k] * rows)[:, None].astype(np.float32)
            for k in range(3)
        ]
        front = cam[2] > 1e-6
        z = np.where(front, cam[2], np.float32(1.0))
        k = self.model.k()
        mx = np.float32(k[0, 0]) * cam[0] / z + np.float32(k[0, 2])
        my = np.float32(k[1, 1]) * cam[1] / z + np.float32(k[1, 2])
        lim = self.half if half is None else half
        ok = front & (np.abs(mx - np.float32((w - 1) / 2.0)) <= lim) & (my >= 0) & (my <= h - 1)
        ok &= (mx >= 0) & (mx <= w - 1)
        return mx, my, ok


def _split_turns(lo: float, hi: float, width: int) -> list[tuple[float, float, int]]:
    """Pieces of the column range [lo, hi] within [0, width), with the turn each is in."""
    out = []
    for j in range(math.floor(lo / width), math.floor(hi / width) + 1):
        a, b = max(lo - j * width, 0.0), min(hi - j * width, width - 1.0)
        if a <= b:
            out.append((a, b, j))
    return out


#: frames without a sample after which a median band is finished
_IDLE_FRAMES = 30


class MosaicBuilder:
    """Accumulates the conic strip mosaic, the panorama's strips and the median background
    while frames stream. Feed every frame with :meth:`add` in order, then :meth:`finish`.
    """

    def __init__(self, geo: MosaicGeometry, config: MosaicConfig) -> None:
        self.geo = geo
        self.config = config
        mw, mh = geo.mosaic_size
        self._acc = np.zeros((mh, mw, 3), np.float32)
        self._wsum = np.zeros((mh, mw), np.float32)
        self._cols = np.arange(geo.width, dtype=np.float32) - (geo.width - 1) / 2.0
        view_cls = _RotationView if geo.rotations is not None else _ConeView
        self.view = view_cls(geo, config.median_frac)
        pw, ph = self.view.size
        if geo.rotations is not None:  # strips go straight onto the cylinder
            self._pacc = np.zeros((ph, pw, 3), np.float32)
            self._pw = np.zeros((ph, pw), np.float32)
        self._median = config.background == "median"
        self._bands = [(b0, min(pw, b0 + config.band)) for b0 in range(0, pw, config.band)]
        self._band_cache: dict[tuple[int, int], np.ndarray] = {}
        self._stacks: dict[int, list] = {}
        self._fed: dict[int, int] = {}  # band -> last frame that fed it
        self._done: set[int] = set()
        self._pool: ThreadPoolExecutor | None = None  # computes finished bands' medians
        self._pending: list = []
        self._last_user = self._plan_band_users() if self._median else {}
        self.background = np.zeros((ph, pw, 3), np.uint8) if self._median else None
        self._filled = np.zeros((ph, pw), bool) if self._median else None
        #: background pixels whose every sample was a moving object's (filled around)
        self._object_only = np.zeros((ph, pw), bool) if self._median else None
        #: the first sample of every place some frame saw outside its central part (the
        #: median's): fills the notches a rolled frame's slanted top and bottom edges leave
        #: between the central parts along the panorama's edges (black teeth otherwise)
        outer = self._median and geo.rotations is not None and config.median_frac < 1.0
        self._fallback = np.zeros((ph, pw, 3), np.uint8) if outer else None
        self._fell = np.zeros((ph, pw), bool) if outer else None
        self._full_half = (geo.width - 1) / 2.0

    # -- strips (§3.2) --
    def _strip_weight(self, t: int, c0: int, c1: int) -> np.ndarray:
        """The strip's weight over frame columns ``c0 .. c1 - 1`` (H, c1 - c0) float32."""
        half = self.geo.strip_half[t]
        wcol = np.clip(1.0 - np.abs(self._cols[c0:c1]) / half, 0.0, 1.0)
        return np.ascontiguousarray(
            np.broadcast_to(wcol, (self.geo.height, c1 - c0)), dtype=np.float32
        )

    def _paste_strip(self, t: int, image: np.ndarray) -> None:
        geo = self.geo
        cx = (geo.width - 1) / 2.0
        hs = geo.strip_half[t]
        # only the strip's columns (and a margin for the interpolation) are warped: the
        # weight is 0 outside them, so the sums are those of the whole frame's warp
        c0 = max(0, math.floor(cx - hs) - 2)
        c1 = min(geo.width, math.ceil(cx + hs) + 3)
        pts = np.array(
            [[cx - hs, 0], [cx + hs, 0], [cx - hs, geo.height - 1], [cx + hs, geo.height - 1]]
        )
        box = apply_homography(geo.to_mosaic[t], pts) - np.asarray(geo.mosaic_origin)
        x0, y0 = np.maximum(np.floor(box.min(axis=0)).astype(int) - 1, 0)
        x1 = min(int(np.ceil(box[:, 0].max())) + 2, geo.mosaic_size[0])
        y1 = min(int(np.ceil(box[:, 1].max())) + 2, geo.mosaic_size[1])
        if x1 <= x0 or y1 <= y0:
            return
        ox, oy = geo.mosaic_origin
        shift = np.array([[1.0, 0, -ox - x0], [0, 1.0, -oy - y0], [0, 0, 1.0]])
        crop = np.array([[1.0, 0, c0], [0, 1.0, 0], [0, 0, 1.0]])  # crop px -> frame px
        a = (shift @ geo.to_mosaic[t] @ crop)[:2]
        size = (x1 - x0, y1 - y0)
        border = cv2.BORDER_CONSTANT
        img = cv2.warpAffine(image[:, c0:c1], a, size, flags=cv2.INTER_LINEAR, borderMode=border)
        wgt = cv2.warpAffine(
            self._strip_weight(t, c0, c1), a, size, flags=cv2.INTER_LINEAR, borderMode=border
        )
        gain = np.float32(geo.gains[t])
        self._acc[y0:y1, x0:x1] += img.astype(np.float32) * (wgt * gain)[..., None]
        self._wsum[y0:y1, x0:x1] += wgt

    def _paste_strip_cylinder(self, t: int, image: np.ndarray) -> None:
        """The strip straight onto the cylinder through the frame's rotation."""
        hs = float(self.geo.strip_half[t])
        view = self.view
        for lo, hi, _ in view.ranges(t, hs):
            x0, x1 = max(math.floor(lo), 0), min(math.ceil(hi) + 1, view.size[0])
            if x1 <= x0:
                continue
            dirs = view.band_data(x0, x1, 0)
            mx, my, ok = view.frame_map(t, dirs, half=hs)
            if not ok.any():
                continue
            sample = cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            wcol = np.clip(1.0 - np.abs(mx - (self.geo.width - 1) / 2.0) / hs, 0.0, 1.0)
            wgt = np.where(ok, wcol, 0.0).astype(np.float32)
            gain = np.float32(self.geo.gains[t])
            self._pacc[:, x0:x1] += sample.astype(np.float32) * (wgt * gain)[..., None]
            self._pw[:, x0:x1] += wgt

    # -- median background (§3.4) --
    def _plan_band_users(self) -> dict[int, int]:
        last: dict[int, int] = {}
        for t in range(len(self.geo.to_mosaic)):
            if self._skip(t):
                continue
            for lo, hi, _ in self.view.ranges(t):
                for b, (b0, b1) in enumerate(self._bands):
                    if b0 <= hi and b1 - 1 >= lo:
                        last[b] = t
        return last

    def _band_data(self, b: int, turn: int) -> np.ndarray:
        key = (b, turn)
        if key not in self._band_cache:
            self._band_cache[key] = self.view.band_data(*self._bands[b], turn)
        return self._band_cache[key]

    def _contribute(self, t: int, image: np.ndarray, exclude: np.ndarray | None = None) -> None:
        gain = float(self.geo.gains[t])
        if exclude is not None:
            exclude = exclude.astype(np.uint8)
        outer = self._fallback is not None
        # the whole frame's columns: its central part feeds the median, the rest only the
        # fallback of the places no central part reaches
        # (the cone's view knows no outer part: it maps the central part only)
        wide = {"half": self._full_half} if outer else {}
        ranges = self.view.ranges(t, half_px=self._full_half) if outer else self.view.ranges(t)
        cx = np.float32(self._full_half)  # the frame's centre column, as the map's dtype
        for lo, hi, turn in ranges:
            for b, (b0, b1) in enumerate(self._bands):
                if not (b0 <= hi and b1 - 1 >= lo):
                    continue
                if b in self._done:  # a band reduced to its median takes no more samples
                    if outer:
                        self._fill_only(t, image, exclude, b, turn, gain)
                    continue
                mx, my, inside = self.view.frame_map(t, self._band_data(b, turn), **wide)
                if not inside.any():
                    continue
                # the central part (what frame_map gives without ``half``)
                seen = inside & (np.abs(mx - cx) <= self.view.half) if outer else inside
                clear = inside
                if exclude is not None:  # moving objects (§4) do not feed the background
                    moving = cv2.remap(exclude, mx, my, cv2.INTER_NEAREST, borderValue=0) > 0
                    clear = inside & ~moving
                sample = _sampled(image, mx, my, gain)
                if outer:
                    new = clear & ~self._fell[:, b0:b1]
                    np.copyto(self._fallback[:, b0:b1], sample, where=new[..., None])
                    self._fell[:, b0:b1] |= new
                if not seen.any():
                    continue
                ok = seen if exclude is None else seen & clear
                stack = self._stacks.setdefault(b, [])
                # the object pixels are kept apart: a place every sample of which is a
                # mover is known as such, and filled from around it (_median_band, finish)
                stack.append((sample, ok, None if ok is seen else seen))
                self._fed[b] = t
                if len(stack) >= 2 * self.config.median_stack:
                    del stack[::2]  # keep the stack bounded: thin it evenly

    def _fill_only(self, t, image, exclude, b: int, turn: int, gain: float) -> None:
        """The fallback of a finished band from frame t's outer part: only the rows at its
        top and bottom that no sample has reached yet are mapped."""
        b0, b1 = self._bands[b]
        fell = self._fell[:, b0:b1]
        full = np.flatnonzero(fell.all(axis=1))
        h = fell.shape[0]
        spans = [(0, h)] if not len(full) else [(0, full[0]), (full[-1] + 1, h)]
        sc, rows = self._band_data(b, turn)
        for r0, r1 in spans:
            if r1 <= r0:
                continue
            mx, my, inside = self.view.frame_map(t, (sc, rows[r0:r1]), half=self._full_half)
            if exclude is not None:
                inside &= cv2.remap(exclude, mx, my, cv2.INTER_NEAREST, borderValue=0) == 0
            new = inside & ~fell[r0:r1]
            if not new.any():
                continue
            sample = _sampled(image, mx, my, gain)
            np.copyto(self._fallback[r0:r1, b0:b1], sample, where=new[..., None])
            fell[r0:r1] |= new

    def _finish_band(self, b: int) -> None:
        self._done.add(b)
        items = self._stacks.pop(b, [])
        for key in [k2 for k2 in self._band_cache if k2[0] == b]:
            del self._band_cache[key]
        if not items:
            return
        k = self.config.median_stack
        if len(items) > k:
            keep = np.linspace(0, len(items) - 1, k).round().astype(int)
            items = [items[i] for i in keep]
        # the sort runs on a second thread (NumPy releases the GIL) while the frames go on
        # being sampled; at most two bands wait, so memory stays bounded
        while len(self._pending) >= 2:
            self._pending.pop(0).result()
        if self._pool is None:
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="dmpano-median")
        self._pending.append(self._pool.submit(self._median_band, self._bands[b], items))

    def _median_band(self, band: tuple[int, int], items: list) -> None:
        """The temporal median of one band's samples (§3.4), written into the background."""
        raw = np.stack([s for s, _, _ in items]).astype(np.uint16)  # (K, H, B, 3)
        ok = np.stack([m for _, m, _ in items])  # (K, H, B)
        movers = any(seen is not None for _, _, seen in items)
        med, count = _masked_median(raw.copy() if movers else raw, ok)  # sorts in place
        b0, b1 = band
        filled = count > 0
        if movers:
            # a place every sample of which shows a mover (one that stayed there while the
            # camera looked): neither a hole nor the mover; marked, and filled from the
            # background around it once every band is done (finish)
            seen = np.stack([m if v is None else v for _, m, v in items])
            lost = ~filled & seen.any(axis=0)
            if lost.any():
                med_all, _ = _masked_median(raw, seen)
                med[lost] = med_all[lost]
                filled |= lost
                self._object_only[:, b0:b1] |= lost
        np.copyto(self.background[:, b0:b1], med.astype(np.uint8), where=filled[..., None])
        self._filled[:, b0:b1] |= filled

    def _wait(self) -> None:
        """Every band's median written (errors re-raised); the worker stopped."""
        try:
            while self._pending:
                self._pending.pop(0).result()
        finally:
            self.close()

    def close(self) -> None:
        """Stop the median worker, dropping what it has not done (after an error)."""
        self._pending = []
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def _skip(self, t: int) -> bool:
        return self.geo.excluded is not None and bool(self.geo.excluded[t])

    def add(self, t: int, image: np.ndarray, exclude: np.ndarray | None = None) -> None:
        """Paste frame t's strip and add its samples to the median (nothing for an
        excluded frame).

        ``exclude`` (H, W) bool, optional: frame pixels the median ignores (moving objects).
        """
        if self._skip(t):
            return
        self._paste_strip(t, image)
        if self.geo.rotations is not None:
            self._paste_strip_cylinder(t, image)
        if self._median and self._feeds_median(t):
            self._contribute(t, image, exclude)
            for b, last in list(self._last_user.items()):
                # a band is done after its last frame, or once the pan has left it (a
                # later turn does not reopen it): memory follows the view, not the video
                if last == t or t - self._fed.get(b, t) > _IDLE_FRAMES:
                    self._finish_band(b)
                    del self._last_user[b]

    def _feeds_median(self, t: int) -> bool:
        """Whether frame t feeds the median: frames that barely moved since the last one
        that did (a slow pan, a stop) add time but no view, so they are thinned."""
        step = self.config.median_step_frac * self.geo.width
        where = getattr(self.view, "centre_column", None)
        if step <= 0 or where is None:
            return True
        c = where(t)
        last = getattr(self, "_last_fed_col", None)
        if last is not None:
            d = abs(c - last)
            if self.view.proj.wraps:
                d = min(d, self.view.size[0] - d)
            if d < step:
                return False
        self._last_fed_col = c
        return True

    @property
    def object_only_pixels(self) -> int:
        """Background pixels every sample of which was a moving object's (inpainted)."""
        return 0 if self._object_only is None else int(self._object_only.sum())

    def finish(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return the conic mosaic (uint8), its coverage mask, and the panorama (uint8).

        The panorama is the median background where frames covered it and the strips
        elsewhere (or everywhere with ``background='strips'``).
        """
        try:
            for b in list(self._last_user):
                self._finish_band(b)
        finally:
            self._wait()
        mosaic = _normalise(self._acc, self._wsum)
        cover = self._wsum > 1e-6
        if self.geo.rotations is not None:
            strips = _normalise(self._pacc, self._pw)
        else:
            strips = self.rectify(mosaic)
        if self.background is None:
            return mosaic, cover, strips
        if self._object_only.any():
            # inpainted from the background around (Telea's method): a smooth patch where
            # a mover stood in every view of a place, instead of the mover or a hole
            hole = cv2.dilate(self._object_only.astype(np.uint8), np.ones((3, 3), np.uint8))
            self.background = cv2.inpaint(self.background, hole, 5, cv2.INPAINT_TELEA)
        pano = np.where(self._filled[..., None], self.background, strips)
        if self._fell is not None:
            # where neither the median nor a strip reached: a frame's outer part (the
            # notches between rolled frames' slanted edges)
            bare = self._fell & ~self._filled & ~(self._pw > 1e-6)
            np.copyto(pano, self._fallback, where=bare[..., None])
        return mosaic, cover, pano

    def rectify(self, mosaic: np.ndarray) -> np.ndarray:
        """Re-project the conic mosaic to the panorama (eq. 28-29); identity for a partial."""
        geo = self.geo
        if geo.cone is None:
            return mosaic
        pw, ph = geo.panorama_size
        ll, rr = np.meshgrid(np.arange(pw, dtype=np.float64), np.arange(ph, dtype=np.float64))
        mos = geo.cone.panorama_to_mosaic(np.stack([ll, rr], axis=-1))
        mos -= np.asarray(geo.mosaic_origin)
        mx, my = mos[..., 0].astype(np.float32), mos[..., 1].astype(np.float32)
        return cv2.remap(mosaic, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def _sampled(image: np.ndarray, mx: np.ndarray, my: np.ndarray, gain: float) -> np.ndarray:
    """Frame ``image`` sampled at the panorama's map (bicubic), times the exposure ``gain``."""
    sample = cv2.remap(image, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
    return sample if gain == 1.0 else cv2.convertScaleAbs(sample, alpha=gain)


def _masked_median(vals: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel median of the samples ``vals`` (K, H, B, 3) uint16 where ``ok`` (K, H, B):
    (H, B, 3) and the count (H, B). ``vals`` is sorted in place."""
    # invalid samples sort last (256 and above; a broadcast OR, no boolean gather)
    vals |= (~ok)[..., None].astype(np.uint16) << 8
    vals.sort(axis=0)
    count = ok.sum(axis=0)
    idx = np.maximum(count - 1, 0) // 2
    return np.take_along_axis(vals, idx[None, ..., None].repeat(3, axis=-1), axis=0)[0], count


def _normalise(acc: np.ndarray, wsum: np.ndarray) -> np.ndarray:
    """Weighted sums (H, W, 3) float32 over weights (H, W) -> uint8 image, 0 where unseen.
    ``acc`` is overwritten (the builder's last use of it)."""
    # 1 / w where seen and 0 elsewhere: one multiply, no boolean gather and scatter; in
    # place, then rounded and saturated by OpenCV in one pass (a 10186 x 1228 conic mosaic
    # at 1080p: 0.49 s and a 150 MB temporary before)
    inv = np.divide(1.0, wsum, out=np.zeros_like(wsum), where=wsum > 1e-6)
    np.multiply(acc, inv[..., None], out=acc)
    return cv2.convertScaleAbs(acc)


def build_panorama(
    frames: Iterable,
    geo: MosaicGeometry,
    config: MosaicConfig,
    progress: Callable | None = None,
    exclude: Callable[[int], np.ndarray | None] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run the mosaic pass over ``frames`` (in order; ``.image`` or arrays).

    ``exclude(t)``, optional, gives frame t's pixels (H, W) bool that the median background
    ignores (the moving objects of §4), or None.
    """
    builder = MosaicBuilder(geo, config)
    try:
        for t, frame in enumerate(frames):
            builder.add(t, getattr(frame, "image", frame), None if exclude is None else exclude(t))
            if progress is not None:
                progress(1)
    except BaseException:
        builder.close()  # stop the median worker before the error goes up
        raise
    out = builder.finish()
    geo.extra["object_only_px"] = builder.object_only_pixels
    return out
