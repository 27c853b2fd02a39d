"""The unfolded cone of §3.3 and its rectification to a 360° cylinder (eq. 21-29).

The strip mosaic of §3.2 lives in the coordinates of frame 0 (eq. 20). A camera whose
optical axis is tilted by ``beta`` while it pans about the vertical axis rolls by about
``pan * sin(beta)`` per frame, so its strips fan out into a sector of an unfolded cone
(Fig. 3): the central column PQ of frame 0 and the same column P'Q' seen again one turn
later (eq. 23) meet at the cone's apex ``o``; the sector's angle is ``theta = theta0 -
theta1`` (eq. 24-25). The cylinder is the sector unrolled: column ``l`` is the ray at angle
``theta_l = theta0 - l / R_P`` from the apex (eq. 29), row ``r`` a radius interpolated
between the head's and the tail's (which absorbs the scale drift of the sweep, eq. 26-29).

The scanned text garbles eq. 25-26; as written here, ``theta1`` is the direction of P'Q'
and ``R' = R_P' - R_Q'``. When PQ and P'Q' are parallel (a level camera) the apex is at
infinity and the sector degenerates to a band: :class:`ConeGeometry` then interpolates
the two segments linearly, the limit of the same formulas.

Coordinates: mosaic pixels are frame-0 pixels (x right, y down, origin at the centre of
frame 0's top-left pixel); panorama pixels ``(l, r)`` have l right and r *down* (the
paper's r runs bottom-up; we flip it to image order), origin at the centre of the
top-left pixel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: below this sector angle (radians) the apex is treated as at infinity
_FLAT = 1e-7


@dataclass(frozen=True)
class ConeGeometry:
    """Mapping between the conic mosaic and the rectified 360° cylinder.

    Attributes
    ----------
    p, q : (float, float)
        Top and bottom ends of the head segment PQ in mosaic pixels (frame 0's central
        column).
    p2, q2 : (float, float)
        The same points one turn later (P'Q', eq. 23).
    width, height : int
        Panorama size: ``L`` columns (exactly 360°) and ``R`` rows (eq. 27).
    ref : float
        Where along PQ (0 at P, 1 at Q) the arc is measured for ``L``: frame 0's centre row,
        so that pixels keep their scale there (eq. 27 measures at P, the top row, which
        makes the panorama too wide by ``R_P / R_centre``: 0.3 % on a 1.5° tilt).
    """

    p: tuple[float, float]
    q: tuple[float, float]
    p2: tuple[float, float]
    q2: tuple[float, float]
    width: int
    height: int
    ref: float = 0.5

    # ---- derived quantities (eq. 24-27) -------------------------------------------------
    @property
    def apex(self) -> tuple[float, float] | None:
        """Intersection of the lines PQ and P'Q' (the circles' centre), None if parallel."""
        d1 = np.subtract(self.p, self.q)
        d2 = np.subtract(self.p2, self.q2)
        den = d1[0] * d2[1] - d1[1] * d2[0]
        if abs(self.theta) < _FLAT or den == 0:
            return None
        # q + s d1 = q2 + t d2
        w = np.subtract(self.q2, self.q)
        s = (w[0] * d2[1] - w[1] * d2[0]) / den
        c = np.add(self.q, s * d1)
        return float(c[0]), float(c[1])

    @property
    def theta(self) -> float:
        """Signed sector angle ``theta0 - theta1`` (eq. 24), radians."""
        d1 = np.subtract(self.p, self.q)
        d2 = np.subtract(self.p2, self.q2)
        a0 = math.atan2(d1[1], d1[0])
        a1 = math.atan2(d2[1], d2[0])
        return (a0 - a1 + math.pi) % (2 * math.pi) - math.pi

    @staticmethod
    def from_segments(p, q, p2, q2, height: int | None = None, ref: float = 0.5) -> ConeGeometry:
        """Build the geometry, sizing the panorama by eq. 27.

        ``L`` is the length of the arc about the apex from the point at ``ref`` along PQ to
        the same point on P'Q' (``R_ref * theta``; the straight distance for a flat
        sector), ``R`` the mean of ``|PQ|`` and ``|P'Q'|`` unless ``height`` is given.
        """
        g = ConeGeometry(
            tuple(map(float, p)),
            tuple(map(float, q)),
            tuple(map(float, p2)),
            tuple(map(float, q2)),
            1,
            1,
            ref,
        )
        apex = g.apex
        a = np.add(p, ref * np.subtract(q, p))
        b = np.add(p2, ref * np.subtract(q2, p2))
        length = math.dist(a, b) if apex is None else math.dist(apex, a) * abs(g.theta)
        h = height or round(0.5 * (math.dist(p, q) + math.dist(p2, q2)))
        return ConeGeometry(g.p, g.q, g.p2, g.q2, max(1, round(length)), max(1, int(h)), ref)

    @property
    def focal(self) -> float:
        """Equivalent focal length of the cylinder, ``L / (2 pi)`` pixels."""
        return self.width / (2.0 * math.pi)

    # ---- the maps ----------------------------------------------------------------------
    def panorama_to_mosaic(self, lr: np.ndarray) -> np.ndarray:
        """Panorama pixels (l, r) -> mosaic pixels (x, y) (eq. 28-29).

        Parameters
        ----------
        lr : ndarray, shape (..., 2)
            ``l`` in [0, width), ``r`` in [0, height) (r = 0 is the row through P).

        Returns
        -------
        ndarray, shape (..., 2), float64
        """
        lr = np.asarray(lr, dtype=np.float64)
        lam = (lr[..., 0] + 0.5) / self.width  # 0 at the head, 1 one turn later
        rho = (lr[..., 1] + 0.5) / self.height  # 0 at P (top), 1 at Q (bottom)
        apex = self.apex
        if apex is None:
            head = np.multiply.outer(1 - rho, self.p) + np.multiply.outer(rho, self.q)
            tail = np.multiply.outer(1 - rho, self.p2) + np.multiply.outer(rho, self.q2)
            return (1 - lam)[..., None] * head + lam[..., None] * tail
        o = np.array(apex)
        rp, rq = math.dist(o, self.p), math.dist(o, self.q)
        rp2, rq2 = math.dist(o, self.p2), math.dist(o, self.q2)
        a0 = math.atan2(self.p[1] - o[1], self.p[0] - o[0])
        ang = a0 - lam * self.theta
        # radius: head radii -> tail radii along the turn, P side -> Q side down the rows
        r_p = rp + lam * (rp2 - rp)
        r_q = rq + lam * (rq2 - rq)
        rad = r_p + rho * (r_q - r_p)
        return np.stack([o[0] + rad * np.cos(ang), o[1] + rad * np.sin(ang)], axis=-1)

    def mosaic_to_panorama(self, xy: np.ndarray) -> np.ndarray:
        """Mosaic pixels (x, y) -> panorama pixels (l, r); the inverse of
        :meth:`panorama_to_mosaic` (l is not wrapped: one turn later is l + width)."""
        xy = np.asarray(xy, dtype=np.float64)
        apex = self.apex
        if apex is None:
            # invert the bilinear patch: solve for (lam, rho) with two Newton steps from
            # the exact solution of its linear part (the patch is a near-parallelogram)
            p, q, p2, q2 = (np.array(v) for v in (self.p, self.q, self.p2, self.q2))
            e_l = p2 - p  # along the turn
            e_r = q - p  # down the rows
            a = np.array([e_l, e_r]).T
            sol = np.linalg.solve(a, (xy - p).reshape(-1, 2).T).T
            lam, rho = sol[:, 0], sol[:, 1]
            twist = (q2 - p2) - (q - p)
            for _ in range(2):
                f = p + np.outer(lam, e_l) + np.outer(rho, e_r) + np.outer(lam * rho, twist)
                res = xy.reshape(-1, 2) - f
                j1 = e_l[None] + np.outer(rho, twist)
                j2 = e_r[None] + np.outer(lam, twist)
                det = j1[:, 0] * j2[:, 1] - j1[:, 1] * j2[:, 0]
                lam = lam + (res[:, 0] * j2[:, 1] - res[:, 1] * j2[:, 0]) / det
                rho = rho + (j1[:, 0] * res[:, 1] - j1[:, 1] * res[:, 0]) / det
            out = np.stack([lam * self.width - 0.5, rho * self.height - 0.5], axis=-1)
            return out.reshape(xy.shape)
        o = np.array(apex)
        rp, rq = math.dist(o, self.p), math.dist(o, self.q)
        rp2, rq2 = math.dist(o, self.p2), math.dist(o, self.q2)
        a0 = math.atan2(self.p[1] - o[1], self.p[0] - o[0])
        d = xy - o
        ang = np.arctan2(d[..., 1], d[..., 0])
        # unwrap the angle relative to a0 in the direction of the turn
        delta = (a0 - ang) * math.copysign(1.0, self.theta)
        delta = np.mod(delta + math.pi, 2 * math.pi) - math.pi
        lam = delta / abs(self.theta)
        r_p = rp + lam * (rp2 - rp)
        r_q = rq + lam * (rq2 - rq)
        rho = (np.hypot(d[..., 0], d[..., 1]) - r_p) / (r_q - r_p)
        return np.stack([lam * self.width - 0.5, rho * self.height - 0.5], axis=-1)

    def to_dict(self) -> dict:
        apex = self.apex
        return {
            "p": list(self.p),
            "q": list(self.q),
            "p_turn": list(self.p2),
            "q_turn": list(self.q2),
            "apex": None if apex is None else list(apex),
            "theta_rad": self.theta,
            "width": self.width,
            "height": self.height,
            "ref": self.ref,
            "focal_px": self.focal,
        }

    @staticmethod
    def from_dict(d: dict) -> ConeGeometry:
        return ConeGeometry(
            tuple(d["p"]),
            tuple(d["q"]),
            tuple(d["p_turn"]),
            tuple(d["q_turn"]),
            int(d["width"]),
            int(d["height"]),
            float(d.get("ref", 0.5)),
        )
