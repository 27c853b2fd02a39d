"""Moving, non-convex, textured sprites living on the viewing sphere.

A sprite is a flat billboard on the plane tangent to the unit sphere at its world
direction ``c`` (yaw, pitch), kept upright: its local axes are ``e_a`` (horizontal,
to the right) and ``e_b = c x e_a`` (down). Its direction drifts along the azimuth at
its own angular speed. Two outlines exist, both clearly non-convex:

``walker``
    head, neck, torso, two swinging arms and two swinging legs (scissor gait);
``star``
    a 5- to 7-armed star whose arms pulse and rotate.

Outlines are given in units of the sprite's angular height ``h`` (tangent-plane units,
i.e. ``tan`` of the angle, ~ radians): local ``(a, b) / h`` with ``b`` down, the bounding
box being ``[-aspect/2, aspect/2] x [-1/2, 1/2]``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import cv2
import numpy as np

from dmpano.synth.camera import lonlat_to_directions

#: vivid BGR colours rare in landscapes (no sky blue, rock grey or foliage green)
_PALETTE = (
    (200, 40, 230),  # magenta
    (20, 130, 255),  # orange
    (30, 220, 245),  # yellow
    (50, 40, 225),  # red
    (170, 40, 130),  # purple
    (120, 0, 255),  # pink-red
)
_SKIN = (120, 160, 215)

_SHIFT = 4  # sub-pixel bits for cv2 drawing
_ONE = 1 << _SHIFT

KINDS = ("walker", "star")


@dataclass(frozen=True)
class SpriteSpec:
    """One sprite of a sweep (all angles in degrees).

    Attributes
    ----------
    id : int
        1-based; the value of the sprite in the per-frame id masks.
    kind : str
        ``"walker"`` or ``"star"``.
    yaw0_deg, pitch_deg : float
        World direction of the sprite centre at frame 0 (yaw as the camera's yaw).
    speed_deg_per_frame : float
        Azimuth drift, positive to the right.
    height_deg : float
        Angular height of the bounding box, ``2 * atan(h / 2)`` of the tangent size ``h``.
    aspect : float
        Bounding-box width / height.
    colour_a, colour_b : tuple of 3 int
        BGR tones of the texture.
    stripe_period : float
        Stripe period in units of the height.
    stripe_angle_deg : float
    gait_period : float
        Frames per walk cycle (walker) or pulse cycle (star).
    arms : int
        Number of star arms (unused for walkers).
    texture_seed : int
    depth : int
        Drawing order: higher is drawn later (in front).
    """

    id: int
    kind: str
    yaw0_deg: float
    pitch_deg: float
    speed_deg_per_frame: float
    height_deg: float
    aspect: float
    colour_a: tuple[int, int, int]
    colour_b: tuple[int, int, int]
    stripe_period: float
    stripe_angle_deg: float
    gait_period: float
    arms: int
    texture_seed: int
    depth: int

    @property
    def tangent_height(self) -> float:
        """Bounding-box height on the tangent plane (``2 tan(height / 2)``)."""
        return 2.0 * math.tan(math.radians(self.height_deg) / 2.0)

    def yaw_deg(self, t: float) -> float:
        """Azimuth of the sprite centre at frame ``t`` (unwrapped degrees)."""
        return self.yaw0_deg + self.speed_deg_per_frame * t

    def direction(self, t: float) -> np.ndarray:
        """Unit world direction, shape (3,), of the sprite centre at frame ``t``."""
        return lonlat_to_directions(math.radians(self.yaw_deg(t)), math.radians(self.pitch_deg))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["colour_a"] = list(self.colour_a)
        d["colour_b"] = list(self.colour_b)
        return d


def tangent_basis(c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Upright basis ``(e_a, e_b)`` of the plane tangent to the sphere at unit ``c``."""
    ea = np.array([c[2], 0.0, -c[0]])
    n = np.linalg.norm(ea)
    ea = np.array([1.0, 0.0, 0.0]) if n < 1e-9 else ea / n
    eb = np.cross(c, ea)
    return ea, eb / np.linalg.norm(eb)


# --------------------------------------------------------------------------- outlines


def _capsule(p0: tuple[float, float], angle: float, length: float, width: float) -> tuple:
    """A limb from ``p0`` hanging at ``angle`` (radians from straight down, + to the right)."""
    p1 = (p0[0] + length * math.sin(angle), p0[1] + length * math.cos(angle))
    return ("capsule", p0, p1, width)


def outline(spec: SpriteSpec, t: float) -> list[tuple]:
    """Primitives of the sprite silhouette at frame ``t`` in height units.

    Returns
    -------
    list of tuples
        ``("poly", ndarray (M, 2))``, ``("circle", (a, b), radius)`` or
        ``("capsule", (a0, b0), (a1, b1), width)``; coordinates ``(a, b) / h``.
    """
    phase = 2.0 * math.pi * t / spec.gait_period
    if spec.kind == "walker":
        swing = math.sin(phase)
        leg = math.radians(6.0 + 20.0 * abs(swing))
        arm = math.radians(14.0 + 10.0 * math.sin(phase + 0.5 * math.pi))
        torso = np.array([[-0.11, -0.31], [0.11, -0.31], [0.085, 0.05], [-0.085, 0.05]])
        neck = np.array([[-0.03, -0.34], [0.03, -0.34], [0.03, -0.30], [-0.03, -0.30]])
        return [
            ("circle", (0.0, -0.41), 0.085),
            ("poly", neck),
            ("poly", torso),
            _capsule((-0.10, -0.28), -arm, 0.30, 0.05),
            _capsule((0.10, -0.28), arm, 0.30, 0.05),
            _capsule((-0.045, 0.03), -leg, 0.43, 0.075),
            _capsule((0.045, 0.03), leg, 0.43, 0.075),
        ]
    # star: arms pulse and the whole shape turns slowly
    theta = np.linspace(0.0, 2.0 * math.pi, 120, endpoint=False)
    rot = 0.25 * math.sin(0.5 * phase)
    depth = 0.50 + 0.08 * math.sin(phase)
    r = 1.0 - depth * (0.5 - 0.5 * np.cos(spec.arms * (theta - rot)))
    r *= 1.0 + 0.06 * np.sin(2.0 * theta + phase)
    r *= 0.48 / r.max()
    pts = np.column_stack([spec.aspect * r * np.sin(theta), -r * np.cos(theta)])
    return [("poly", pts)]


def rasterise(spec: SpriteSpec, t: float, tex_h: int) -> np.ndarray:
    """Anti-aliased alpha of the silhouette on a ``tex_h x round(aspect * tex_h)`` grid.

    Texture pixel ``(i, j)`` sits at ``((i + 0.5) / tex_w - 0.5) * aspect`` and
    ``(j + 0.5) / tex_h - 0.5`` height units.

    Returns
    -------
    ndarray, shape (tex_h, tex_w), uint8 (0 outside, 255 inside)
    """
    tex_w = max(4, round(spec.aspect * tex_h))
    alpha = np.zeros((tex_h, tex_w), np.uint8)
    sx = tex_w / spec.aspect

    def px(p: tuple[float, float]) -> tuple[int, int]:
        return (
            round(((p[0] + spec.aspect / 2.0) * sx - 0.5) * _ONE),
            round(((p[1] + 0.5) * tex_h - 0.5) * _ONE),
        )

    for prim in outline(spec, t):
        if prim[0] == "poly":
            pts = np.array([px(p) for p in prim[1]], np.int32)
            cv2.fillPoly(alpha, [pts], 255, cv2.LINE_AA, _SHIFT)
        elif prim[0] == "circle":
            r = round(prim[2] * tex_h * _ONE)
            cv2.circle(alpha, px(prim[1]), r, 255, -1, cv2.LINE_AA, _SHIFT)
        else:
            th = max(1, round(prim[3] * tex_h))
            cv2.line(alpha, px(prim[1]), px(prim[2]), 255, th, cv2.LINE_AA, _SHIFT)
    return alpha


def make_texture(spec: SpriteSpec, tex_h: int) -> np.ndarray:
    """The sprite's own BGR pattern: two-tone stripes plus colour noise.

    Walkers get a skin-toned head, a striped torso and plain (noisy) legs.

    Returns
    -------
    ndarray, shape (tex_h, tex_w, 3), uint8
    """
    tex_w = max(4, round(spec.aspect * tex_h))
    rng = np.random.default_rng(spec.texture_seed)
    jj, ii = np.mgrid[0:tex_h, 0:tex_w].astype(np.float32)
    a = ((ii + 0.5) / tex_w - 0.5) * spec.aspect
    b = (jj + 0.5) / tex_h - 0.5
    ang = math.radians(spec.stripe_angle_deg)
    stripes = np.sin(2.0 * math.pi * (a * math.cos(ang) + b * math.sin(ang)) / spec.stripe_period)
    w = (0.5 + 0.5 * np.tanh(3.0 * stripes))[..., None]
    ca = np.array(spec.colour_a, np.float32)
    cb = np.array(spec.colour_b, np.float32)
    tex = w * ca + (1.0 - w) * (0.45 * cb + 0.25 * ca)
    if spec.kind == "walker":
        legs = (b > 0.05)[..., None]
        head = (b < -0.30)[..., None]
        tex = np.where(legs, 0.6 * cb + 20.0, tex)
        tex = np.where(head, np.array(_SKIN, np.float32), tex)
    coarse = rng.normal(0.0, 28.0, (max(2, tex_h // 8), max(2, tex_w // 8), 3)).astype(np.float32)
    tex = tex + cv2.resize(coarse, (tex_w, tex_h), interpolation=cv2.INTER_LINEAR)
    tex = tex + rng.normal(0.0, 14.0, tex.shape).astype(np.float32)
    return np.clip(tex, 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------- planning


def corner_area_factor(width: int, height: int, focal: float) -> float:
    """Upper bound of the off-axis area magnification ``1 / cos^3`` inside a frame."""
    tan_c = math.hypot(width / 2.0, height / 2.0) / focal
    return (1.0 + tan_c * tan_c) ** 1.5


def plan_sprites(
    n: int,
    rng: np.random.Generator,
    meet_frames: np.ndarray,
    meet_yaw_deg: np.ndarray,
    width: int,
    height: int,
    focal_min: float,
    focal_max: float,
    max_area_frac: float,
    max_pitch_deg: float,
    base_pitch_deg: float = 0.0,
    speed_deg: float | None = None,
) -> list[SpriteSpec]:
    """Draw ``n`` sprites, sprite ``i`` crossing the camera's axis near ``meet_frames[i]``.

    Sizes respect ``max_area_frac`` in every frame: the silhouette's largest area over
    its gait (measured on a raster), magnified by the largest zoom and by the off-axis
    factor of the frame corner (:func:`corner_area_factor`), stays below
    ``0.95 * max_area_frac`` of the frame; each sprite takes 75-100 % of that height.
    Each drifts at ``speed_deg`` degrees per frame (None: drawn in 0.2-0.6), alternately
    rightwards and leftwards.
    """
    specs = []
    bound = 0.95 * max_area_frac * width * height / corner_area_factor(width, height, focal_min)
    for i in range(n):
        kind = KINDS[i % 2]
        aspect = 0.5 if kind == "walker" else float(rng.uniform(0.8, 1.1))
        size = float(rng.uniform(0.75, 1.0))
        speed = float(rng.uniform(0.2, 0.6))  # drawn always: the later draws stay the same
        speed = (speed if speed_deg is None else speed_deg) * (1.0 if i % 2 == 0 else -1.0)
        jitter = float(rng.uniform(-4.0, 4.0))
        pitch_u = float(rng.uniform(0.0, 1.0))
        ca, cb = rng.choice(len(_PALETTE), size=2, replace=False)
        spec = SpriteSpec(
            id=i + 1,
            kind=kind,
            yaw0_deg=float(meet_yaw_deg[i]) - speed * float(meet_frames[i]) + jitter,
            pitch_deg=0.0,
            speed_deg_per_frame=speed,
            height_deg=1.0,
            aspect=aspect,
            colour_a=tuple(int(v) for v in _PALETTE[ca]),
            colour_b=tuple(int(v) for v in _PALETTE[cb]),
            stripe_period=float(rng.uniform(0.06, 0.12)),
            stripe_angle_deg=float(rng.uniform(0.0, 180.0)),
            gait_period=float(rng.uniform(18.0, 30.0)),
            arms=int(rng.integers(5, 8)),
            texture_seed=int(rng.integers(0, 2**31 - 1)),
            depth=0,
        )
        fill = silhouette_fill(spec)  # silhouette area / bounding-box area, worst phase
        h_max = math.sqrt(bound / (fill * aspect)) / focal_max  # tangent units
        h = min(h_max, 0.8 * height / focal_max) * size
        height_deg = math.degrees(2.0 * math.atan(h / 2.0))
        lim = max(0.0, max_pitch_deg - height_deg / 2.0)
        lo, hi = -min(lim, 6.0), min(lim, 3.0)
        pitch = base_pitch_deg + lo + (hi - lo) * pitch_u
        specs.append(replace(spec, height_deg=height_deg, pitch_deg=pitch))
    # bigger sprites are "closer": drawn last
    order = sorted(range(n), key=lambda k: specs[k].height_deg)
    out = list(specs)
    for depth, k in enumerate(order):
        out[k] = replace(specs[k], depth=depth)
    return out


def silhouette_fill(spec: SpriteSpec, phases: int = 16, tex_h: int = 256) -> float:
    """Largest silhouette area over one gait cycle, as a fraction of the bounding box."""
    fills = []
    for k in range(phases):
        a = rasterise(spec, spec.gait_period * k / phases, tex_h)
        fills.append(float(a.astype(np.float64).sum()) / (255.0 * a.size))
    return max(fills)


# --------------------------------------------------------------------------- rendering


class SpriteLayer:
    """Composites sprites into fine-grid renderings and reports their true masks.

    Parameters
    ----------
    specs : list of SpriteSpec
    supersample : int
        Fine-grid factor of the frames it composites into.
    focal_max : float
        Largest frame focal length of the sweep; sets the resolution of the master
        textures, which smaller views reduce with ``INTER_AREA`` (so zooming does not
        change the pattern).
    """

    def __init__(self, specs: list[SpriteSpec], supersample: int, focal_max: float) -> None:
        self.specs = sorted(specs, key=lambda s: s.depth)
        self.s = int(supersample)
        self._master = {
            sp.id: make_texture(sp, self._tex_height(sp, self.s * focal_max)) for sp in self.specs
        }
        self._tex: dict[int, tuple[int, np.ndarray]] = {}

    @staticmethod
    def _tex_height(spec: SpriteSpec, fine_focal: float) -> int:
        return int(np.clip(math.ceil(1.5 * spec.tangent_height * fine_focal), 16, 4096))

    def _texture(self, spec: SpriteSpec, tex_h: int) -> np.ndarray:
        master = self._master[spec.id]
        if tex_h == master.shape[0]:
            return master
        cached = self._tex.get(spec.id)
        if cached is None or cached[0] != tex_h:
            tex_w = max(4, round(spec.aspect * tex_h))
            interp = cv2.INTER_AREA if tex_h < master.shape[0] else cv2.INTER_LINEAR
            self._tex[spec.id] = (tex_h, cv2.resize(master, (tex_w, tex_h), interpolation=interp))
        return self._tex[spec.id][1]

    def composite(
        self,
        fine: np.ndarray,
        rays: tuple[np.ndarray, np.ndarray, np.ndarray],
        k_fine: np.ndarray,
        r: np.ndarray,
        t: int,
        ids: np.ndarray,
    ) -> np.ndarray:
        """Draw every sprite of frame ``t`` into ``fine`` (in place) and label ``ids``.

        Parameters
        ----------
        fine : ndarray, shape (H * s, W * s, 3), uint8
            Fine-grid background, modified in place.
        rays : tuple of 3 ndarrays, shape (H * s, W * s), float32
            World rays of the fine pixels (from :meth:`Equirect.render_fine`).
        k_fine, r : ndarray, shape (3, 3)
            Fine-grid intrinsics and world -> camera rotation.
        t : int
            Frame index (sprites move with it).
        ids : ndarray, shape (H, W), uint8
            Frame-resolution label image, filled in place with the id of the front-most
            sprite whose coverage of the pixel is at least one half (0 elsewhere).

        Returns
        -------
        ndarray, shape (H, W), float32
            Union coverage of all sprites in [0, 1] at frame resolution.
        """
        s = self.s
        hf, wf = fine.shape[:2]
        cover = np.zeros(ids.shape, np.float32)
        focal = k_fine[0, 0]
        for spec in self.specs:
            c = spec.direction(t)
            ea, eb = tangent_basis(c)
            h = spec.tangent_height
            w = spec.aspect * h
            tex_h = self._tex_height(spec, focal)
            tex_w = max(4, round(spec.aspect * tex_h))
            # texture pixel (i, j) -> tangent (a, b) -> plane point -> fine pixel
            a_map = np.array(
                [
                    [w / tex_w, 0.0, -w / 2.0 + 0.5 * w / tex_w],
                    [0.0, h / tex_h, -h / 2.0 + 0.5 * h / tex_h],
                    [0.0, 0.0, 1.0],
                ]
            )
            hom = k_fine @ r @ np.column_stack([ea, eb, c]) @ a_map
            corners = np.array([[0, 0, 1], [tex_w, 0, 1], [0, tex_h, 1], [tex_w, tex_h, 1]], float)
            corners[:, :2] -= 0.5
            pc = corners @ hom.T
            if np.all(pc[:, 2] > 1e-6):
                xy = pc[:, :2] / pc[:, 2:3]
                lo = np.clip(np.floor(xy.min(axis=0)), -1e6, 1e6).astype(int) - 2
                hi = np.clip(np.ceil(xy.max(axis=0)), -1e6, 1e6).astype(int) + 3
                x0, y0 = max(0, int(lo[0]) // s * s), max(0, int(lo[1]) // s * s)
                x1 = min(wf, -(-int(hi[0]) // s) * s)
                y1 = min(hf, -(-int(hi[1]) // s) * s)
                behind = None
            elif (r @ c)[2] > 0.0:
                # partly behind the image plane: exact per-pixel test over the whole frame
                x0, y0, x1, y1 = 0, 0, wf, hf
                behind = (rays[0] * c[0] + rays[1] * c[1] + rays[2] * c[2]) <= 0.0
            else:
                continue
            if x1 <= x0 or y1 <= y0:
                continue
            tex = self._texture(spec, tex_h)
            rgba = np.dstack([tex, rasterise(spec, t, tex_h)])
            shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
            warped = cv2.warpPerspective(
                rgba,
                shift @ hom,
                (x1 - x0, y1 - y0),
                flags=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=(0, 0, 0, 0),
            )
            alpha = warped[..., 3].astype(np.float32) * np.float32(1.0 / 255.0)
            if behind is not None:
                alpha[behind] = 0.0
            if not np.any(alpha > 0.0):
                continue
            roi = fine[y0:y1, x0:x1].astype(np.float32)
            a3 = alpha[..., None]
            roi = roi * (1.0 - a3) + warped[..., :3].astype(np.float32) * a3
            fine[y0:y1, x0:x1] = np.clip(roi + 0.5, 0, 255).astype(np.uint8)
            # coverage at frame resolution (the ROI is aligned to the s x s blocks)
            fx0, fy0 = x0 // s, y0 // s
            fw, fh = (x1 - x0) // s, (y1 - y0) // s
            a_ds = cv2.resize(alpha, (fw, fh), interpolation=cv2.INTER_AREA) if s > 1 else alpha
            sub = ids[fy0 : fy0 + fh, fx0 : fx0 + fw]
            sub[a_ds >= 0.5] = spec.id
            cv = cover[fy0 : fy0 + fh, fx0 : fx0 + fw]
            cv[:] = 1.0 - (1.0 - cv) * (1.0 - a_ds)
        return cover
