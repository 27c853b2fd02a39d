"""Rectification through camera rotations (dmpano's improvement over the cone of §3.3).

The unfolded cone of §3.3 assumes one tilt for the whole turn; a hand-held camera's tilt
wobbles, and then no single cone fits (2.5 px of vertical wander on a ±1.5° wobble even
with exact pair motions). Here every pair's similarity is read as a small camera rotation
(the centre's displacement gives the optical axis, ``alpha`` the roll), the rotations are
chained into a start, solved with the head-tail match and the long-range links as one
robust least-squares problem over every camera and the focal length
(:mod:`dmpano.cameras`), and the turn's axis (the normal of the plane the optical axes
sweep) is made vertical. A panorama pixel is then a direction, projected exactly into any
frame: no cone, and no small-angle model away from the frames' centres.

Camera coordinates: x right, y down, z forward; ``W_t`` maps camera-t rays to world rays
(world = camera 0 before levelling).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from dmpano.geometry import BAND_FRAC


def _skew(w: np.ndarray) -> np.ndarray:
    """Cross-product matrices of rotation vectors, shape (..., 3) -> (..., 3, 3)."""
    w = np.asarray(w, dtype=np.float64)
    k = np.zeros((*w.shape[:-1], 3, 3))
    k[..., 0, 1], k[..., 0, 2] = -w[..., 2], w[..., 1]
    k[..., 1, 0], k[..., 1, 2] = w[..., 2], -w[..., 0]
    k[..., 2, 0], k[..., 2, 1] = -w[..., 1], w[..., 0]
    return k


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rotation matrices of rotation vectors (Rodrigues), shape (..., 3) -> (..., 3, 3)."""
    w = np.asarray(w, dtype=np.float64)
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    k = _skew(w)
    small = th < 1e-12
    safe = np.where(small, 1.0, th)
    # below 1e-12 rad the first-order form is exact to rounding
    a = np.where(small, 1.0, np.sin(safe) / safe)
    b = np.where(small, 0.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * k + b * (k @ k)


def log_so3(r: np.ndarray) -> np.ndarray:
    """Rotation vectors of rotation matrices, shape (..., 3, 3) -> (..., 3)."""
    r = np.asarray(r, dtype=np.float64)
    c = np.clip((np.trace(r, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    th = np.arccos(c)
    v = np.stack(
        [r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]],
        axis=-1,
    )
    small = th < 1e-9
    f = np.where(small, 0.5, th / (2.0 * np.sin(np.where(small, 1.0, th))))
    return f[..., None] * v


def procrustes(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation R maximising ``sum_i b_i . R a_i`` (Kabsch: the SVD of the
    cross-covariance, its reflection removed); ``a`` (P, 3) or (..., P, 3), ``b``
    (..., P, 3) -> (..., 3, 3)."""
    u, _, vt = np.linalg.svd(np.swapaxes(b, -1, -2) @ a)
    d = np.sign(np.linalg.det(u @ vt))
    fix = np.ones((*d.shape, 3))
    fix[..., 2] = d
    return (u * fix[..., None, :]) @ vt


def pair_rotations(
    m_pix: np.ndarray,
    focal: float,
    width: int,
    height: int,
    info: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """The camera rotations of similarities (current -> previous pixels), shape
    (..., 3, 3) -> (..., 3, 3): each maps current-camera rays to previous-camera rays.

    A similarity is what the motion stage fits on the current frame's central band
    (:data:`dmpano.geometry.BAND_FRAC` of the width, the full height), so the rotation is
    the one whose exact pinhole mapping best agrees with it there: the rays of points
    spread over that band and the rays of their images are aligned by least squares
    (orthogonal Procrustes, closed form by SVD). Reading only the centre's displacement
    and ``alpha`` as the roll, as before, is right for small steps but not for the long
    links, where the similarity's rotation also absorbs part of the perspective.
    """
    m = np.asarray(m_pix, dtype=np.float64)
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    half = 0.5 * BAND_FRAC * width
    xs, ys = np.meshgrid(cx + np.array([-half, half]), np.linspace(0.0, height - 1.0, 9))
    p = np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)], axis=-1)  # (P, 3) current
    q = p @ np.swapaxes(m, -1, -2)  # (..., P, 3) their images in the previous frame
    q = q[..., :2] / q[..., 2:3]

    def rays(xy: np.ndarray) -> np.ndarray:
        r = np.stack([xy[..., 0] - cx, xy[..., 1] - cy, np.full(xy.shape[:-1], focal)], -1)
        return r / np.linalg.norm(r, axis=-1, keepdims=True)

    r = procrustes(rays(p[:, :2]), rays(q))
    if info is None:
        return r
    return _undo_band_projection(r, m, focal, width, height, *info)


def stack_band_info(
    infos: list[dict | None], width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """Band information of many pairs as arrays for :func:`pair_rotations`: ``points``
    (N, P, 2) and ``weights`` (N, P, 2, 2). A pair without it (not registered, or not
    refined) gets P evenly spread points of equal weight: the plain Procrustes reading."""
    sizes = {len(i["points"]) for i in infos if i}
    n_pts = sizes.pop() if len(sizes) == 1 else 16
    half = 0.5 * BAND_FRAC * width
    rows = (np.arange(n_pts // 2) + 0.5) / (n_pts // 2) * height - height / 2.0
    even = np.array([[x, y] for y in rows for x in (-half / 2, half / 2)])
    pts = np.empty((len(infos), n_pts, 2))
    wts = np.empty((len(infos), n_pts, 2, 2))
    for k, info in enumerate(infos):
        if info and len(info["points"]) == n_pts:
            pts[k], wts[k] = info["points"], info["weights"]
        else:
            pts[k], wts[k] = even, np.eye(2)
    return pts, wts


def _project(r: np.ndarray, p: np.ndarray, focal: float, c: np.ndarray) -> np.ndarray:
    """Current pixels p (N, P, 2) through rotations r (N, 3, 3) into previous pixels."""
    rays = np.concatenate([p - c, np.full((*p.shape[:-1], 1), focal)], axis=-1)
    q = rays @ np.swapaxes(r, -1, -2)
    return c + focal * q[..., :2] / q[..., 2:3]


def _band_fit(t: np.ndarray, p: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Similarities (N, 3, 3) fitted to p -> t (N, P, 2) with 2 x 2 weights w (N, P, 2, 2)."""
    x, y = p[..., 0], p[..., 1]
    one, zero = np.ones_like(x), np.zeros_like(x)
    # rows of x' = a x + b y + tx and y' = -b x + a y + ty in (a, b, tx, ty)
    a = np.stack(
        [np.stack([x, y, one, zero], -1), np.stack([y, -x, zero, one], -1)], axis=-2
    )  # (N, P, 2, 4)
    aw = np.swapaxes(a, -1, -2) @ w  # (N, P, 4, 2)
    lhs = (aw @ a).sum(axis=1)
    rhs = (aw @ t[..., None]).sum(axis=1)[..., 0]
    th = np.linalg.solve(lhs, rhs[..., None])[..., 0]
    out = np.zeros((*th.shape[:-1], 3, 3))
    out[..., 0, 0] = out[..., 1, 1] = th[..., 0]
    out[..., 0, 1], out[..., 1, 0] = th[..., 1], -th[..., 1]
    out[..., 0, 2], out[..., 1, 2] = th[..., 2], th[..., 3]
    out[..., 2, 2] = 1.0
    return out


def _undo_band_projection(
    r0: np.ndarray,
    m: np.ndarray,
    focal: float,
    width: int,
    height: int,
    points: np.ndarray,
    weights: np.ndarray,
    iterations: int = 4,
) -> np.ndarray:
    """The rotations whose homographies, fitted by a similarity with the band's own
    weights (:func:`dmpano.motion.refine.band_information`), give the measured similarity.

    The band fit is a weighted projection of the camera's homography onto similarities;
    a rotation read off the similarity as if every row of the band weighed the same (the
    band's Procrustes fit ``r0``) keeps the keystone of where the texture was (measured
    on a 1280 x 720 pan at 3° a frame: 1e-3 rad of roll a pair, always the same sign).
    Gauss-Newton on the rotation's three angles, batched over the pairs.

    Parameters
    ----------
    r0 : (N, 3, 3) starting rotations; m : (N, 3, 3) the similarities (pixels)
    points : (N, P, 2) centred level-0 coordinates; weights : (N, P, 2, 2)
    """
    c = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
    p = points + c
    tr = np.trace(weights, axis1=-2, axis2=-1).mean(axis=-1)
    w = weights + (1e-3 * tr + 1e-12)[:, None, None, None] * np.eye(2)  # well-posed
    ph = np.concatenate([p, np.ones((*p.shape[:-1], 1))], axis=-1)
    target = (ph @ np.swapaxes(m, -1, -2))[..., :2]  # the similarity at the points

    def resid(r: np.ndarray) -> np.ndarray:
        s = _band_fit(_project(r, p, focal, c), p, w)
        return ((ph @ np.swapaxes(s, -1, -2))[..., :2] - target).reshape(len(r), -1)

    r = r0.copy()
    eps = 1e-6
    for _ in range(iterations):
        e0 = resid(r)
        jac = np.stack(
            [(resid(exp_so3(eps * np.eye(3)[k]) @ r) - e0) / eps for k in range(3)], axis=-1
        )
        jtj = np.swapaxes(jac, -1, -2) @ jac
        # damped relative to its own size: an angle a pair's band does not see (a grid's
        # few textured blocks in a row) left the matrix singular at 1e5-1e6 px^2 a radian
        # (hard sweep 17, a LinAlgError out of the build)
        damp = 1e-9 * np.trace(jtj, axis1=-2, axis2=-1) + 1e-12
        jtj = jtj + damp[..., None, None] * np.eye(3)
        step = -np.linalg.solve(jtj, (np.swapaxes(jac, -1, -2) @ e0[..., None]))[..., 0]
        r = exp_so3(step) @ r
        if np.abs(step).max() < 1e-10:
            break
    # a band with no texture at all has no projection to undo: its Procrustes rotation
    return np.where((tr > 0)[:, None, None], r, r0)


def pair_rotation(m_pix: np.ndarray, focal: float, width: int, height: int) -> np.ndarray:
    """:func:`pair_rotations` of one similarity, shape (3, 3)."""
    return pair_rotations(np.asarray(m_pix)[None], focal, width, height)[0]


def _chain(r: np.ndarray) -> np.ndarray:
    """``W_t = R_1 ... R_t`` of relative rotations (N, 3, 3), ``W_0`` the identity."""
    out = np.empty_like(r)
    out[0] = np.eye(3)
    for t in range(1, len(r)):
        out[t] = out[t - 1] @ r[t]
    return out


def loop_error(w: np.ndarray, r_e0: np.ndarray, e: int) -> float:
    """Angle (radians) by which the turn fails to close: ``W_E R_E0`` should be ``W_0``."""
    return float(np.linalg.norm(log_so3(w[e] @ r_e0)))


def level(w: np.ndarray, min_span_deg: float = 90.0) -> np.ndarray:
    """Rotation that makes the turn's axis vertical and frame 0 look at yaw 0.

    The optical axes of a camera turning about the vertical sweep a cone about it: the
    axis is the normal of the plane they lie in (for a pan too short to tell, the mean of
    the cameras' up directions). Images alone cannot tell a tilted axis from a wobble that
    rises and falls once per turn, so this vertical is good to the wobble's once-per-turn
    part (about 0.15° on the test sweeps); the summed rotation axis was worse (0.25°).
    """
    z = w[:, :, 2]  # optical axes in the world
    up_mean = -w[:, :, 1].mean(axis=0)  # cameras' "up" (-y)
    yaw = np.unwrap(np.arctan2(z[:, 0], z[:, 2]))
    if np.degrees(np.ptp(yaw)) >= min_span_deg:
        _, _, vt = np.linalg.svd(z - z.mean(axis=0))
        n = vt[2]
        if n @ up_mean < 0:
            n = -n
    else:
        n = up_mean / np.linalg.norm(up_mean)
    return upright(n, z[0])


def upright(up: np.ndarray, axis0: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) of the world that turns the unit vector ``up`` to ``(0, -1, 0)``
    (about the horizontal axis perpendicular to both), then about the vertical so that
    the direction ``axis0`` (3,), frame 0's optical axis, looks at yaw 0."""
    target = np.array([0.0, -1.0, 0.0])
    axis = np.cross(up, target)
    s = np.linalg.norm(axis)
    lev = np.eye(3) if s < 1e-15 else exp_so3(axis / s * math.atan2(s, up @ target))
    z0 = lev @ axis0
    g = math.atan2(z0[0], z0[2])
    cg, sg = math.cos(-g), math.sin(-g)
    yaw_fix = np.array([[cg, 0.0, sg], [0.0, 1.0, 0.0], [-sg, 0.0, cg]])
    return yaw_fix @ lev


def axes_yaw_deg(v: np.ndarray) -> np.ndarray:
    """(N,) unwrapped yaw (degrees) of every camera's optical axis; ``v`` (N, 3, 3) camera
    rays -> world rays."""
    axes = v[:, :, 2]
    return np.degrees(np.unwrap(np.arctan2(axes[:, 0], axes[:, 2])))


@dataclass
class RotationModel:
    """Camera rotations of the whole sequence, levelled.

    Attributes
    ----------
    v : ndarray, shape (N, 3, 3)
        Camera-t rays -> levelled world rays.
    focal : float
    width, height : int
        Frame size.
    """

    v: np.ndarray
    focal: float
    width: int
    height: int
    #: standard error of ``focal`` (px) from the camera solve (nan when not solved)
    focal_sigma: float = float("nan")
    #: RMS whitened reprojection residual of the solve (about pixels)
    rms_px: float = float("nan")

    def k(self) -> np.ndarray:
        cx, cy = (self.width - 1) / 2.0, (self.height - 1) / 2.0
        return np.array([[self.focal, 0, cx], [0, self.focal, cy], [0, 0, 1.0]])

    def homography(self, i: int, j: int) -> np.ndarray:
        """Pixel homography frame ``i`` -> frame ``j`` of these cameras (3, 3)."""
        k = self.k()
        return k @ self.v[j].T @ self.v[i] @ np.linalg.inv(k)

    def frame_to_dirs(self, t: int, xy: np.ndarray) -> np.ndarray:
        """Frame-t pixels (..., 2) -> levelled world directions (..., 3)."""
        xy = np.asarray(xy, dtype=np.float64)
        kinv = np.linalg.inv(self.k())
        rays = np.concatenate([xy, np.ones((*xy.shape[:-1], 1))], axis=-1) @ kinv.T
        return rays @ self.v[t].T

    def dirs_to_frame(self, t: int, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Directions (..., 3) -> frame-t pixels (..., 2) and whether they are in front."""
        cam = d @ self.v[t]  # V^T d
        front = cam[..., 2] > 1e-6
        z = np.where(front, cam[..., 2], 1.0)
        k = self.k()
        x = k[0, 0] * cam[..., 0] / z + k[0, 2]
        y = k[1, 1] * cam[..., 1] / z + k[1, 2]
        return np.stack([x, y], axis=-1), front


def build_rotation_model(
    pairs: np.ndarray,
    links: list[tuple[int, int, np.ndarray]],
    closure_frame: int | None,
    m_e1: np.ndarray | None,
    focal: float,
    width: int,
    height: int,
    pair_info: tuple[np.ndarray, np.ndarray] | None = None,
    link_info: tuple[np.ndarray, np.ndarray] | None = None,
    focal_fixed: bool = False,
    pair_ok: np.ndarray | None = None,
    start: RotationModel | None = None,
    link_homographies: dict | None = None,
    focal_prior: tuple[float, float] | None = None,
) -> RotationModel:
    """Rotations from the pair motions, long links and the closure, and the focal length:
    a start (the pairs' rotations chained at the focal length that closes the turn, by a
    golden-section search about ``focal``, when there is a closure), then one robust solve
    of every camera and the focal over all the correspondences
    (:func:`dmpano.cameras.solve_cameras`).

    Parameters
    ----------
    pairs : ndarray (N, 3, 3)
        Pixel similarities frame t -> t-1.
    links : list of (i, j, m_pix)
        Pixel similarities frame i -> frame j.
    m_e1 : ndarray (3, 3) or None
        Pixel motion frame 0 -> frame E: the similarity of eq. 22, or the homography of
        the match read as a rotation (:func:`dmpano.mosaic.closure.refine_on_rotation`).
    pair_info, link_info : (points (N, P, 2), weights (N, P, 2, 2)), optional
        Where each pair's (each link's) band fit had its information
        (:func:`dmpano.motion.refine.band_information`); see :func:`pair_rotations`.
    pair_ok : ndarray (N,) bool, optional
        The pairs that registered; the others (filled in by interpolation) only hold the
        chain together, with :data:`FAILED_PAIR_WEIGHT`, where the links must carry it.
    start : RotationModel, optional
        A previous solve to start from (no search, no chain).
    link_homographies : dict (i, j) -> ndarray (3, 3), optional
        Links and pairs (``j = i - 1``) measured again as rotations
        (:func:`dmpano.mosaic.closure.remeasure_on_rotation`): these replace their
        similarities.
    focal_fixed : bool
        Hold ``focal`` (else a closed turn measures it, and an open pan's is held near it
        by a prior of :data:`OPEN_FOCAL_PRIOR`).
    focal_prior : (float, float), optional
        An open pan's prior ``(focal, relative sigma)`` instead of ``(focal,
        OPEN_FOCAL_PRIOR)``: the caller keeps its centre where the evidence put it.
    """
    if closure_frame is not None and start is None:
        e = closure_frame

        # the band correction hardly depends on the focal length: computed once, at the
        # starting one, it is held while the search moves f (a fraction of the cost)
        corr = None
        if pair_info is not None:
            sub = (pair_info[0][: e + 1], pair_info[1][: e + 1])
            plain = pair_rotations(pairs[: e + 1], focal, width, height)
            fixed = pair_rotations(pairs[: e + 1], focal, width, height, sub)
            corr = fixed @ np.swapaxes(plain, 1, 2)

        def err(f: float) -> float:
            r = pair_rotations(pairs[: e + 1], f, width, height)
            w = _chain(r if corr is None else corr @ r)
            # M_E1 maps frame 0 pixels to frame E pixels: R maps camera-0 rays to camera E
            return loop_error(w, pair_rotation(m_e1, f, width, height), e)

        lo, hi = 0.6 * focal, 1.6 * focal
        g = (math.sqrt(5) - 1) / 2
        a, b = hi - g * (hi - lo), lo + g * (hi - lo)
        fa, fb = err(a), err(b)
        for _ in range(40):
            if fa < fb:
                hi, b, fb = b, a, fa
                a = hi - g * (hi - lo)
                fa = err(a)
            else:
                lo, a, fa = a, b, fb
                b = lo + g * (hi - lo)
                fb = err(b)
        focal = 0.5 * (lo + hi)
    from dmpano.cameras import Correspondences, from_homography, from_similarities, solve_cameras

    # the start: the pairs' rotations chained at that focal length; then one robust solve
    # of every camera and the focal over all correspondences (dmpano.cameras.solve)
    if start is None:
        w0 = _chain(pair_rotations(pairs, focal, width, height, pair_info))
    else:
        w0 = start.v[0].T @ start.v  # back to the world of camera 0
        focal = start.focal
    n = len(pairs)
    again = link_homographies or {}
    # the pairs measured again as rotations replace their similarities
    t = np.array([k for k in range(1, n) if (k, k - 1) not in again], dtype=np.int64)
    weight = None if pair_ok is None else np.where(pair_ok[t], 1.0, FAILED_PAIR_WEIGHT)
    info = None if pair_info is None else (pair_info[0][t], pair_info[1][t])
    parts = [from_similarities(t, t - 1, pairs[t], width, height, info, weight)]
    kept = [k for k, (i, j, _) in enumerate(links) if (i, j) not in again]
    if kept:
        parts.append(
            from_similarities(
                np.array([links[k][0] for k in kept]),
                np.array([links[k][1] for k in kept]),
                np.array([links[k][2] for k in kept]),
                width,
                height,
                None if link_info is None else (link_info[0][kept], link_info[1][kept]),
            )
        )
    parts += [from_homography(i, j, m, width, height, 4) for (i, j), m in again.items()]
    closed = closure_frame is not None
    if closed:
        m = np.asarray(m_e1, dtype=np.float64)
        similarity = abs(m[2, 0]) < 1e-12 and abs(m[2, 1]) < 1e-12
        parts.append(
            from_similarities(np.array([0]), np.array([closure_frame]), m[None], width, height)
            if similarity
            else from_homography(0, closure_frame, m, width, height)
        )
    solve = solve_cameras(
        w0,
        focal,
        Correspondences.concat(parts),
        width,
        height,
        focal_free=not focal_fixed,
        # an open pan measures its focal length weakly: held near the pan-induced scale's
        focal_prior=None if closed or focal_fixed else (focal_prior or (focal, OPEN_FOCAL_PRIOR)),
    )
    lev = level(solve.w)
    return RotationModel(
        v=np.array([lev @ wt for wt in solve.w]),
        focal=solve.focal,
        width=width,
        height=height,
        focal_sigma=solve.focal_sigma,
        rms_px=solve.rms_px,
    )


#: weight of a pair that could not be registered (its motion interpolated) in the solve
FAILED_PAIR_WEIGHT = 1e-4

#: relative standard deviation of the prior on an open pan's focal length
OPEN_FOCAL_PRIOR = 0.05


@dataclass
class CylinderProjection:
    """The panorama as a cylinder of radius ``focal`` about the levelled vertical.

    Column ``x`` is yaw ``yaw0 + 2 pi (x + 0.5) / (2 pi f)`` -- i.e. ``f`` pixels per
    radian -- and row ``y`` the height ``(y - horizon) / f`` on the cylinder (y down), as
    the true cylinders of :mod:`dmpano.synth` are laid out.
    """

    focal: float
    width: int
    height: int
    horizon: float
    yaw0: float
    wraps: bool

    def dirs(self, lr: np.ndarray) -> np.ndarray:
        lr = np.asarray(lr, dtype=np.float64)
        yaw = self.yaw0 + lr[..., 0] / self.focal
        h = (lr[..., 1] - self.horizon) / self.focal
        return np.stack([np.sin(yaw), h, np.cos(yaw)], axis=-1)

    def to_panorama(self, d: np.ndarray) -> np.ndarray:
        """Directions (..., 3) -> panorama pixels (..., 2); columns wrap into [0, width)
        for a full turn, and into the span's neighbourhood for a partial one."""
        d = np.asarray(d, dtype=np.float64)
        yaw = np.arctan2(d[..., 0], d[..., 2]) - self.yaw0
        rad = np.hypot(d[..., 0], d[..., 2])
        if self.wraps:
            yaw = np.mod(yaw + 0.5 / self.focal, 2 * np.pi) - 0.5 / self.focal
        else:
            mid = 0.5 * self.width / self.focal
            yaw = np.mod(yaw - mid + np.pi, 2 * np.pi) - np.pi + mid
        return np.stack([yaw * self.focal, self.horizon + self.focal * d[..., 1] / rad], axis=-1)


def plan_cylinder(model: RotationModel, wraps: bool, margin: int = 2) -> CylinderProjection:
    """The cylinder that holds every frame: 360° wide when the turn closed, else the span
    of the frames; tall enough for every frame's central two thirds."""
    w, h = model.width, model.height
    xs = np.linspace(w / 6, 5 * w / 6, 9)
    edge = np.array([[x, y] for x in xs for y in (0.0, h - 1.0)])
    f = model.focal
    rows, yaws = [], []
    for t in range(len(model.v)):
        d = model.frame_to_dirs(t, edge)
        rows.append(f * d[:, 1] / np.hypot(d[:, 0], d[:, 2]))
        yaws.append(np.arctan2(d[:, 0], d[:, 2]))
    rows = np.concatenate(rows)
    top, bottom = float(rows.min()), float(rows.max())
    height = math.ceil(bottom - top) + 2 * margin + 1
    horizon = margin - top
    if wraps:
        return CylinderProjection(f, round(2 * math.pi * f), height, horizon, 0.0, True)
    yaw = np.unwrap(np.concatenate(yaws))  # frame 0 looks at yaw 0 after levelling
    lo, hi = float(yaw.min()), float(yaw.max())
    width = math.ceil((hi - lo) * f) + 2 * margin + 1
    return CylinderProjection(f, width, height, horizon, lo - margin / f, False)


#: :func:`frame_map` computes the map exactly every this many pixels, bilinear in between
MAP_GRID = 8


def grid_interpolated(exact, width: int, height: int, grid: int = MAP_GRID) -> np.ndarray:
    """A smooth map of every pixel of a (height, width) image, computed exactly every
    ``grid`` pixels (one beyond each edge) and bilinearly in between.

    Parameters
    ----------
    exact : callable
        ``exact(xy)``: pixel coordinates (ny, nx, 2) float64 of the image -> the map's
        values there, (ny, nx, 2).
    width, height : int
        The image's size.

    Returns
    -------
    ndarray, shape (height, width, 2), float32
    """
    nx, ny = math.ceil(width / grid) + 2, math.ceil(height / grid) + 2
    # coarse sample i sits where cv2.resize puts it: fine (i - 1 + 0.5) grid - 0.5
    gx = (np.arange(nx) - 1 + 0.5) * grid - 0.5
    gy = (np.arange(ny) - 1 + 0.5) * grid - 0.5
    xx, yy = np.meshgrid(gx, gy)
    coarse = np.asarray(exact(np.stack([xx, yy], axis=-1)), dtype=np.float32)
    return cv2.resize(coarse, (nx * grid, ny * grid), interpolation=cv2.INTER_LINEAR)[
        grid : grid + height, grid : grid + width
    ]


def frame_map(
    cyl: CylinderProjection,
    rotation: np.ndarray,
    focal: float,
    width: int,
    height: int,
    grid: int = MAP_GRID,
) -> tuple[np.ndarray, np.ndarray]:
    """Panorama coordinates of every pixel of a frame seen by a camera.

    Exact on a grid every ``grid`` pixels (one beyond each edge) and bilinear in between:
    a pinhole's map bends slowly, so this is within 0.03 px of the exact map for fields
    of view up to 65° (0.01 px up to 50°), at any frame size, at a fraction of the cost.

    Parameters
    ----------
    cyl : CylinderProjection
    rotation : ndarray, shape (3, 3)
        Camera rays -> levelled world rays.
    focal : float
        The camera's focal length in its own pixels.
    width, height : int
        The frame's size.

    Returns
    -------
    (ndarray, ndarray), each (height, width) float32
        Panorama x and y of each frame pixel, for ``cv2.remap``; for a full turn x lies in
        ``[-0.5, cyl.width - 0.5)`` (see :func:`sample_panorama`).
    """
    model = RotationModel(v=np.asarray(rotation)[None], focal=focal, width=width, height=height)

    def exact(xy: np.ndarray) -> np.ndarray:
        lr = cyl.to_panorama(model.frame_to_dirs(0, xy))
        if cyl.wraps:  # continuous across the seam inside one frame (wrapped back below)
            lr[..., 0] = np.unwrap(lr[..., 0] * (2 * np.pi / cyl.width), axis=1) * (
                cyl.width / (2 * np.pi)
            )
        return lr

    fine = grid_interpolated(exact, width, height, grid)
    mx = fine[..., 0]
    if cyl.wraps and (mx.min() < -0.5 or mx.max() >= cyl.width - 0.5):
        mx = np.mod(mx + 0.5, cyl.width) - 0.5  # only a frame across the seam needs it
    return np.ascontiguousarray(mx), np.ascontiguousarray(fine[..., 1])


class PanoramaSampler:
    """A panorama (H, W[, C]) ready to be sampled at :func:`frame_map`'s coordinates: for
    a full turn one column of the other end is added on each side once, so that the seam
    is interpolated across its two ends."""

    def __init__(self, panorama: np.ndarray, cyl: CylinderProjection) -> None:
        self.wraps = cyl.wraps
        if cyl.wraps:
            panorama = np.concatenate([panorama[:, -1:], panorama, panorama[:, :1]], axis=1)
        self.padded = np.ascontiguousarray(panorama)

    def sample(self, mx: np.ndarray, my: np.ndarray) -> np.ndarray:
        """Bilinear samples at ``(mx, my)`` (float32 maps), edges replicated."""
        if self.wraps:
            mx = mx + np.float32(1.0)
        return cv2.remap(self.padded, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def sample_panorama(
    panorama: np.ndarray, cyl: CylinderProjection, mx: np.ndarray, my: np.ndarray
) -> np.ndarray:
    """``panorama`` (H, W[, C]) sampled bilinearly at ``(mx, my)`` from :func:`frame_map`
    (once; keep a :class:`PanoramaSampler` to sample many times)."""
    return PanoramaSampler(panorama, cyl).sample(mx, my)
