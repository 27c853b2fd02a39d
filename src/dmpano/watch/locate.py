"""Placing the frames of a new video in a bundle's panorama (full-view surveillance and
change detection, uses of the DMP the paper names in §1 and §7 without a method).

The bundle's cameras are rotations about one centre seen through one cylinder
(:mod:`dmpano.mosaic.rotations`), so a new frame from the same spot is fully described
by its camera: a rotation ``V`` (camera rays -> the panorama's levelled world rays) and
a focal length in the new video's own pixels (its zoom). The panorama predicts what that
camera sees (:func:`dmpano.mosaic.rotations.frame_map`); a frame is placed by
registering it against that prediction:

1. **Found** (the first frame, and after a cut or a lost track): ORB features of the frame
   matched with ORB features of the whole panorama, fitted with a similarity by RANSAC,
   then the camera fitted to the inlier rays (:func:`find`). The panorama is searched
   twice, as it is and turned half a turn, so that a frame across the seam is found.
2. **Tracked** (every other frame): the background rendered through the predicted camera
   (the last one, turned on at the last angular velocity), the frame registered against
   it by the paper's pair registration (§2.2, with its robust fit: the moving objects of
   the new video do not pull it), the similarity read as a change of camera, and once
   more from that camera (:func:`track`): the second registration meets a residual
   motion of a fraction of a pixel, where a similarity and a rotation agree.
3. **Another day's light**: when grey levels do not register, both are done on the local
   contrast of the images (:func:`normalised`), and such a placement is accepted only
   when the structure fits there clearly better than beside it (:func:`structure_fit`).

Exposure (the frame's values over the panorama's) is measured on the registered
background by the median of ratios. Pixel (x, y) with the origin at the centre of the
top-left pixel; camera x right, y down, z forward.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from dmpano.geometry import Similarity
from dmpano.mosaic.rotations import CylinderProjection, PanoramaSampler, frame_map, procrustes
from dmpano.motion.config import MotionConfig
from dmpano.motion.pair import prepare, register_pair, to_grey

#: Lowe's ratio test of the global search
RATIO = 0.8
#: the global search's RANSAC threshold, panorama pixels
RANSAC_PX = 4.0


@dataclass(frozen=True)
class Camera:
    """Where one frame of the new video looks.

    Attributes
    ----------
    rotation : ndarray, shape (3, 3)
        Camera rays -> the panorama's levelled world rays.
    focal : float
        Focal length in the new video's pixels.
    """

    rotation: np.ndarray
    focal: float

    def angles_deg(self) -> tuple[float, float, float]:
        """(yaw, pitch, roll) in degrees: yaw of the optical axis about the vertical (0 at
        the panorama's ``yaw0``, positive to the right), pitch up positive, roll of the
        image clockwise positive."""
        z = self.rotation[:, 2]
        yaw = math.degrees(math.atan2(z[0], z[2]))
        pitch = math.degrees(math.atan2(-z[1], math.hypot(z[0], z[2])))
        x = self.rotation[:, 0]
        # the camera's x axis against the horizontal direction perpendicular to the axis
        right = np.array([z[2], 0.0, -z[0]])
        right /= max(np.linalg.norm(right), 1e-12)
        down = np.cross(z, right)
        roll = math.degrees(math.atan2(float(x @ down), float(x @ right)))
        return yaw, pitch, roll


@dataclass(frozen=True)
class View:
    """The panorama seen through one camera.

    Attributes
    ----------
    image : ndarray, shape (h, w, 3), uint8
    valid : ndarray, shape (h, w), bool
        Pixels on the panorama's trusted part (:attr:`Reference.trusted`).
    mx, my : ndarray, shape (h, w), float32
        Each pixel's panorama coordinates (:func:`dmpano.mosaic.rotations.frame_map`).
    """

    image: np.ndarray
    valid: np.ndarray
    mx: np.ndarray
    my: np.ndarray


@dataclass
class Reference:
    """A bundle's panorama as the reference frames are placed in.

    Attributes
    ----------
    image : ndarray, shape (H, W, 3), uint8
        The background panorama (BGR).
    cylinder : CylinderProjection
    focal : float
        The bundle's focal length, in the bundle's frame pixels (= panorama pixels per
        radian).
    frame_size : (int, int)
        The bundle's frame size (W, H).
    """

    image: np.ndarray
    cylinder: CylinderProjection
    focal: float
    frame_size: tuple[int, int]
    _features: dict = field(default_factory=dict)
    _trusted: np.ndarray | None = None
    _samplers: tuple | None = None
    #: the bundle's zoom spots: (id, [(scale, rect_in_panorama), ...]) widest level first
    zoom_spots: tuple = ()

    #: panorama pixels this close to the edge of what the build covered are not compared
    #: (its last rows and columns are blended from few frames, often only one)
    RIM_PX = 6

    @property
    def trusted(self) -> np.ndarray:
        """(H, W) uint8, 255 on the panorama's covered pixels at least :attr:`RIM_PX` from
        its uncovered ones (the seam of a full turn is not an edge)."""
        if self._trusted is None:
            covered = (self.image.max(axis=2) > 0).astype(np.uint8)
            r = self.RIM_PX
            if self.cylinder.wraps:
                pad = cv2.copyMakeBorder(covered, r, r, r, r, cv2.BORDER_WRAP)
                pad[:r], pad[-r:] = 0, 0
            else:
                pad = cv2.copyMakeBorder(covered, r, r, r, r, cv2.BORDER_CONSTANT, value=0)
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
            self._trusted = cv2.erode(pad, kernel)[r:-r, r:-r] * 255
        return self._trusted

    @classmethod
    def from_bundle(cls, bundle) -> Reference:
        from dmpano.errors import InputError

        m = bundle.manifest
        proj = m["panorama"].get("projection") or {}
        if proj.get("kind") != "rotations":
            raise InputError(
                f"{bundle.path}: its frames reach the panorama through the paper's conic "
                "mosaic (--rectify cone), not through camera rotations; build it again "
                "without --rectify cone to watch against it"
            )
        f = float(proj["focal_px"])
        pano = bundle.panorama_image()
        cyl = CylinderProjection(
            focal=f,
            width=int(pano.shape[1]),
            height=int(pano.shape[0]),
            horizon=float(proj["horizon_row"]),
            yaw0=float(proj["yaw0_rad"]),
            wraps=bool(proj["wraps"]),
        )
        src = m["source"]
        spots = tuple(
            (
                int(z["id"]),
                [
                    (float(lv["scale"]), [float(v) for v in lv["rect_in_panorama"]])
                    for lv in z["levels"]
                ],
            )
            for z in m.get("zoom_spots") or []
        )
        return cls(pano, cyl, f, (int(src["width"]), int(src["height"])), zoom_spots=spots)

    def zoom_of(self, camera: Camera, width: int) -> float:
        """A camera's magnification against the panorama's base scale, for a frame
        ``width`` pixels wide (the bundle's focal scaled to that width)."""
        return camera.focal / (self.focal * width / self.frame_size[0])

    def zoom_level(self, camera: Camera, width: int, height: int) -> tuple[int, int] | None:
        """``(spot id, level)``: the bundle's zoom level the camera's view falls in, the one
        whose scale is nearest its zoom among the levels holding its centre; None for a
        frame at about base scale (zoom < 1.2) or over no zoom spot."""
        zoom = self.zoom_of(camera, width)
        if zoom < 1.2 or not self.zoom_spots:
            return None
        centre = np.array([[(width - 1) / 2.0, (height - 1) / 2.0]])
        d = rays_of(centre, camera.focal, width, height) @ camera.rotation.T
        x, y = self.cylinder.to_panorama(d)[0]
        best, err = None, math.inf
        for spot, levels in self.zoom_spots:
            for k, (scale, (x0, y0, x1, y1)) in enumerate(levels):
                xs = (x, x - self.cylinder.width, x + self.cylinder.width)
                if not (y0 <= y <= y1 and any(x0 <= v <= x1 for v in xs)):
                    continue
                e = abs(math.log(zoom / scale))
                if e < err:
                    best, err = (spot, k), e
        return best

    def render(self, camera: Camera, width: int, height: int) -> View:
        """What ``camera`` sees of the panorama (a frame ``width`` x ``height``)."""
        if self._samplers is None:
            self._samplers = (
                PanoramaSampler(self.image, self.cylinder),
                PanoramaSampler(self.trusted, self.cylinder),
            )
        mx, my = frame_map(self.cylinder, camera.rotation, camera.focal, width, height)
        img = self._samplers[0].sample(mx, my)
        valid = self._samplers[1].sample(mx, my) > 127
        valid &= (my >= 0) & (my <= self.cylinder.height - 1)
        if not self.cylinder.wraps:
            valid &= (mx >= 0) & (mx <= self.cylinder.width - 1)
        return View(img, valid, mx, my)

    def dirs(self, xy: np.ndarray) -> np.ndarray:
        """Panorama pixels (..., 2) -> unit world directions (..., 3)."""
        d = self.cylinder.dirs(xy)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def features(self, count: int, light: bool = False) -> list:
        """ORB keypoints and descriptors of the panorama (of its :func:`normalised` local
        contrast with ``light``), as it is and turned half a turn (a full turn only):
        ``[(shift, points (N, 2), descriptors (N, 32)), ...]``, computed once."""
        if light not in self._features:
            grey = to_grey(self.image)
            mask = cv2.erode((grey > 0).astype(np.uint8), np.ones((9, 9), np.uint8)) * 255
            if light:
                grey = normalised(grey, floor=4.0)
            shifts = [0, self.cylinder.width // 2] if self.cylinder.wraps else [0]
            orb = cv2.ORB_create(nfeatures=count, fastThreshold=10)
            out = []
            for s in shifts:
                img, msk = np.roll(grey, -s, axis=1), np.roll(mask, -s, axis=1)
                kps, desc = orb.detectAndCompute(img, msk)
                pts = np.array([k.pt for k in kps], np.float64).reshape(-1, 2)
                out.append((s, pts, desc))
            self._features[light] = out
        return self._features[light]


def rays_of(xy: np.ndarray, focal: float, width: int, height: int) -> np.ndarray:
    """Frame pixels (N, 2) -> unit camera rays (N, 3) of a pinhole of ``focal``."""
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    r = np.column_stack([(xy[:, 0] - cx) / focal, (xy[:, 1] - cy) / focal, np.ones(len(xy))])
    return r / np.linalg.norm(r, axis=1, keepdims=True)


def fit_camera(
    xy: np.ndarray, dirs: np.ndarray, focal0: float, width: int, height: int
) -> tuple[Camera, float]:
    """The camera (rotation and focal) that sees the world directions ``dirs`` (N, 3) at
    the frame pixels ``xy`` (N, 2), from a focal near ``focal0``; and the RMS
    reprojection error (px).

    The rotation for a given focal is Kabsch's; the focal is the one minimising the
    reprojection error, found by SciPy's bounded scalar search within a factor 1.25.
    """
    from scipy.optimize import minimize_scalar

    def solve(logf: float) -> tuple[np.ndarray, float]:
        f = focal0 * math.exp(logf)
        v = procrustes(rays_of(xy, f, width, height), dirs)
        cam = dirs @ v  # V^T d
        z = np.maximum(cam[:, 2], 1e-6)
        cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
        px = np.column_stack([f * cam[:, 0] / z + cx, f * cam[:, 1] / z + cy])
        return v, float(np.sqrt(np.mean(np.sum((px - xy) ** 2, axis=1))))

    res = minimize_scalar(
        lambda s: solve(s)[1], bounds=(-0.22, 0.22), method="bounded", options={"xatol": 1e-5}
    )
    v, err = solve(float(res.x))
    return Camera(v, focal0 * math.exp(float(res.x))), err


@dataclass(frozen=True)
class Found:
    """The outcome of placing one frame.

    Attributes
    ----------
    camera : Camera or None
        None when the frame could not be placed; ``reason`` says why.
    gain : float
        The frame's exposure over the panorama's.
    residual : float
        Mean absolute grey-level difference between the frame and the panorama seen
        through ``camera`` (after the gain), over the pixels both have.
    method : str
        ``"found"`` (global search) or ``"tracked"``.
    reason : str
    """

    camera: Camera | None
    gain: float = 1.0
    residual: float = float("nan")
    method: str = ""
    reason: str = ""
    #: registered on local contrast (:func:`normalised`), not on grey levels
    normalised: bool = False
    #: the background seen through ``camera`` at the size of the frame placed, when the
    #: placing drew it (a track does): who checks the placement at that size need not
    #: draw it again
    view: View | None = None

    @property
    def ok(self) -> bool:
        return self.camera is not None


def find(
    ref: Reference,
    frame: np.ndarray,
    config: MotionConfig = MotionConfig(),
    features: int = 6000,
    min_inliers: int = 20,
    normalise: bool = True,
) -> Found:
    """Place ``frame`` (H, W, 3) uint8 anywhere in the panorama: ORB features matched
    against the whole panorama's, a RANSAC similarity, the camera fitted to the inliers,
    then tracking steps from it (:func:`track`) for full precision. With ``normalise``,
    when that fails, the same on the local contrast of both (:func:`normalised`: another
    day's light)."""
    found = Found(None, method="found", reason="")
    for light in (False, True) if normalise else (False,):
        start = _orb_start(ref, frame, features, min_inliers, light)
        if isinstance(start, str):
            found = Found(None, method="found", reason=start)
            continue
        for norm in (light, True) if normalise and not light else (light,):
            out = track(ref, frame, start, config, passes=3, normalise=norm)
            if out.ok:
                return replace(out, method="found")
            found = Found(None, out.gain, method="found", reason=out.reason)
    return found


def _orb_start(
    ref: Reference, frame: np.ndarray, features: int, min_inliers: int, light: bool
) -> Camera | str:
    """The camera of ``frame`` from ORB matches with the panorama, or why not."""
    h, w = frame.shape[:2]
    grey = to_grey(frame)
    # detect at about the panorama's scale (the zoom is unknown: its own scale space
    # covers the rest)
    shrink = max(1, round(w / ref.frame_size[0]))
    small = cv2.resize(grey, (w // shrink, h // shrink), interpolation=cv2.INTER_AREA)
    if light:
        small = normalised(small, floor=4.0)
    orb = cv2.ORB_create(nfeatures=1500, fastThreshold=10)
    kps, desc = orb.detectAndCompute(small, None)
    if desc is None or len(kps) < min_inliers:
        return f"low texture ({len(kps)} ORB features)"
    p_frame = (np.array([k.pt for k in kps], np.float64) + 0.5) * shrink - 0.5
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
    best = None
    for shift, p_pano, d_pano in ref.features(features, light):
        if d_pano is None or len(p_pano) < 2:
            continue
        pairs = matcher.knnMatch(desc, d_pano, k=2)
        good = [m[0] for m in pairs if len(m) == 2 and m[0].distance < RATIO * m[1].distance]
        if len(good) < min_inliers:
            continue
        src = p_frame[[m.queryIdx for m in good]]
        dst = p_pano[[m.trainIdx for m in good]]
        sim, inl = cv2.estimateAffinePartial2D(
            src, dst, method=cv2.RANSAC, ransacReprojThreshold=RANSAC_PX, maxIters=3000
        )
        n = 0 if inl is None else int(inl.sum())
        if sim is not None and n >= min_inliers and (best is None or n > best[0]):
            keep = inl.ravel() > 0
            dst = dst[keep].copy()
            dst[:, 0] = np.mod(dst[:, 0] + shift, ref.cylinder.width)
            best = (n, sim, src[keep], dst)
    if best is None:
        return "no part of the panorama matches the frame"
    n, sim, src, dst = best
    scale = math.hypot(sim[0, 0], sim[1, 0])  # panorama px per frame px
    cam, _ = fit_camera(src, ref.dirs(dst), ref.focal / max(scale, 1e-6), w, h)
    return cam


def exposure(frame_grey: np.ndarray, back_grey: np.ndarray, valid: np.ndarray) -> float:
    """The frame's exposure over the background's: the median of their ratios over
    ``valid`` pixels neither dark nor bright (movers are a minority, so they do not move
    the median)."""
    # every fourth pixel each way: the median of some thousands of ratios is as good
    sub = valid[::4, ::4]
    a = frame_grey[::4, ::4][sub].astype(np.float32)
    b = back_grey[::4, ::4][sub].astype(np.float32)
    use = (b > 20) & (b < 235) & (a > 5) & (a < 250)
    if use.sum() < 50:
        return 1.0
    return float(np.median(a[use] / b[use]))


def _update(cam: Camera, to_prev: np.ndarray, width: int, height: int) -> Camera:
    """The camera of a frame whose pixels sit at ``to_prev`` (3, 3, frame -> background
    pixels) in the background rendered through ``cam``."""
    xs, ys = np.meshgrid(np.linspace(0, width - 1, 7), np.linspace(0, height - 1, 5))
    p = np.column_stack([xs.ravel(), ys.ravel()])
    q = p @ to_prev[:2, :2].T + to_prev[:2, 2]
    dirs = rays_of(q, cam.focal, width, height) @ cam.rotation.T
    scale = math.sqrt(abs(np.linalg.det(to_prev[:2, :2])))
    f = cam.focal / max(scale, 1e-6)
    return Camera(procrustes(rays_of(p, f, width, height), dirs), f)


def normalised(grey: np.ndarray, sigma: float = 6.0, floor: float = 12.0) -> np.ndarray:
    """Local contrast normalisation of a grey image (H, W) uint8 -> uint8: each pixel's
    difference from its neighbourhood's mean over the neighbourhood's spread (Gaussian
    ``sigma`` px) plus ``floor`` grey levels, as ``128 + 32 z``. Another day's light (a
    low sun, haze, frost) changes the brightness and contrast of a place region by
    region; this keeps its structure. The floor keeps flat regions (sky) flat rather than
    their noise and coding blocks raised to texture."""
    g = grey.astype(np.float32)
    mean = cv2.GaussianBlur(g, (0, 0), sigma)
    d = g - mean
    spread = np.sqrt(cv2.GaussianBlur(d * d, (0, 0), sigma)) + floor
    return cv2.convertScaleAbs(d / spread, alpha=32.0, beta=128.0)


def track(
    ref: Reference,
    frame: np.ndarray,
    predicted: Camera,
    config: MotionConfig = MotionConfig(),
    passes: int = 2,
    settled_px: float = 0.25,
    search: bool = True,
    normalise: bool = False,
) -> Found:
    """Place ``frame`` (H, W, 3) uint8 near the ``predicted`` camera: register it against
    the background seen from there (§2.2) and read the similarity as a change of camera;
    again from that camera, up to ``passes`` times, until a pass moves the frame's
    corners by less than ``settled_px``. With ``search`` the first registration searches
    from the coarsest pyramid level (the §2.2 hierarchy: a prediction off by tens of
    pixels); without, it starts from the prediction (the last motion continued).

    Of the cameras met on the way (the prediction when not searching, each pass's) the
    one whose view differs least from the frame is kept (:func:`_mismatch`): under
    another day's light a pass can move a settled camera by several pixels (the block
    matches of frost, fog and low sun scatter), and a frame then jumps off the path
    its neighbours follow (up to 8 px on the real winter/sample-cut pair, against
    2 px with the choice).

    Returns
    -------
    Found
        ``camera`` None when a registration fails (the status's reason is kept);
        ``residual`` is not measured here (nan).
    """
    h, w = frame.shape[:2]
    grey = to_grey(frame)
    src = normalised(grey) if normalise else grey
    cur = prepare(src, config)
    cam = predicted
    met: list[tuple[Camera, View, np.ndarray, float]] = []  # camera, view, its grey, gain
    corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], np.float64)
    settled = False
    for k in range(passes + 1):
        view = ref.render(cam, w, h)
        bgrey = to_grey(view.image)
        g = exposure(grey, bgrey, view.valid)
        if k > 0 or not search:
            met.append((cam, view, bgrey, g))
        if settled or k == passes:
            cam, view, _, g = min(
                met, key=lambda m: _mismatch(src, m[2], m[1].valid, m[3], normalise)
            )
            break
        # the background brought to the frame's exposure (uncovered pixels stay dark)
        adj = normalised(bgrey) if normalise else cv2.convertScaleAbs(bgrey, alpha=g)
        init = None if k == 0 and search else Similarity()
        # the rows the build never saw (a frame tilted above or below the turn) are not
        # part of the match
        result = register_pair(prepare(adj, config), cur, config, init=init, exclude=~view.valid)
        if not result.ok:
            return Found(None, g, method="tracked", reason=result.reason or str(result.status))
        cam = _update(cam, result.to_prev, w, h)
        moved = corners @ result.to_prev[:2, :2].T + result.to_prev[:2, 2] - corners
        settled = float(np.abs(moved).max()) < settled_px
    return Found(cam, g, float("nan"), "tracked", normalised=normalise, view=view)


def _mismatch(
    frame: np.ndarray, view_grey: np.ndarray, valid: np.ndarray, gain: float, normalise: bool
) -> float:
    """Mean absolute difference over ``valid`` (H, W) bool of a frame (H, W) uint8 (its
    local contrast when ``normalise``) and the grey view (H, W) uint8 of a camera: the
    view's local contrast, or its grey levels at exposure ``gain`` (inf: under a tenth
    of the frame seen)."""
    if valid.sum() < 0.1 * valid.size:
        return float("inf")
    if not normalise:
        return _grey_difference(frame, view_grey, valid, gain)
    b = normalised(view_grey)[valid].astype(np.float32)
    return float(np.abs(frame[valid].astype(np.float32) - b).mean())


def _grey_difference(
    frame: np.ndarray, view_grey: np.ndarray, valid: np.ndarray, gain: float
) -> float:
    """Mean absolute grey-level difference over ``valid`` of a frame and a grey view at
    exposure ``gain`` (both (H, W) uint8)."""
    b = view_grey[valid].astype(np.float32) * np.float32(gain)
    return float(np.abs(frame[valid].astype(np.float32) - np.minimum(b, 255)).mean())


def residual(frame_grey: np.ndarray, view: View, gain: float) -> float:
    """Mean absolute grey-level difference of a frame (h, w) uint8 and the ``view`` of
    its camera at exposure ``gain``, over the view's valid pixels (nan: none)."""
    if not view.valid.any():
        return float("nan")
    return _grey_difference(frame_grey, to_grey(view.image), view.valid, gain)


def structure_fit(
    ref: Reference, frame_grey: np.ndarray, camera: Camera, view: View, probe_px: float
) -> float:
    """How clearly ``camera`` is where the frame (h, w) uint8 fits the panorama: the mean
    difference of the local contrasts (:func:`normalised`) of the frame and its ``view``,
    over the smallest of the same with the camera turned ``probe_px`` pixels left, right,
    up and down. About 0.3-0.7 for a true placement, near 1 for a false one (the
    structure fits nowhere in particular)."""
    h, w = frame_grey.shape
    nf = normalised(frame_grey)

    def res(v: View) -> float:
        return _mismatch(nf, to_grey(v.image), v.valid & view.valid, 1.0, normalise=True)

    a = probe_px / camera.focal
    near = []
    for axis in ((0, a, 0), (0, -a, 0), (a, 0, 0), (-a, 0, 0)):
        turn = Rotation.from_rotvec(axis).as_matrix()
        near.append(res(ref.render(Camera(camera.rotation @ turn, camera.focal), w, h)))
    return res(view) / max(min(near), 1e-6)


def predict(prev: Camera, before: Camera | None, steps: int = 1, apart: int = 1) -> Camera:
    """The camera ``steps`` frames after ``prev`` at constant angular velocity and zoom
    rate, ``before`` being the camera ``apart`` frames before ``prev`` (None: no motion).
    A track resumed after lost frames predicts over the gap (``steps`` > 1)."""
    if before is None:
        return prev
    step = before.rotation.T @ prev.rotation  # in camera coordinates, over ``apart``
    rv = Rotation.from_matrix(step).as_rotvec()
    if np.linalg.norm(rv) > math.radians(15):  # a jump, not a motion
        return prev
    k = steps / apart
    ahead = Rotation.from_rotvec(rv * k).as_matrix()
    return Camera(prev.rotation @ ahead, prev.focal * (prev.focal / before.focal) ** k)
