"""Dynamic textures for the synthetic sweeps: regions of the panorama whose texture moves
from frame to frame though nothing in them is an object (issue 15: rippling water, leaves
in the wind). The objects stage must not report them; the masks leave them out.

A texture is ``(kind, lon_deg, lat_deg, width_deg, height_deg)``, a box of the panorama
as in :attr:`dmpano.synth.SweepConfig.scene_change`. Frame ``t``'s look of the box
depends on ``(kind, t, fps, seed)`` only, so that frames can be rendered in any order.

* ``"water"``: the box's own colours, smoothed (a surface reflecting what is around it),
  under five travelling ripple trains (wavelengths 4-14 panorama pixels, 1.5-3 Hz,
  random directions): the slope of the waves shifts what is seen by up to 1.5 px
  (refraction), shades it by up to 30 % and lights its crests; sun glints (one crest
  pixel in 40, blurred over about 2 px, up to 110 grey levels brighter) twinkle, a new
  set every frame.
* ``"foliage"``: the box's content overlaid with leaves, small light and dark blobs
  (about 3 px) that sway with the wind (a smooth displacement field of about 1.8 px at
  most, 0.8-1.6 Hz) and flicker one by one (each leaf's brightness on its own phase,
  20 %, 2.5 Hz).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from dmpano.errors import ParameterError

#: the kinds of dynamic texture :func:`animate` draws
TEXTURE_KINDS = ("water", "foliage")

#: a full turn's textures, as the tests and bench/objects.py use them: every 45° of
#: longitude, alternately, a box of water low in the view and one of foliage above the
#: horizon, 50° wide
TURN_TEXTURES = tuple(
    ("water", float(lon), -12.0, 50.0, 10.0)
    if i % 2 == 0
    else ("foliage", float(lon), 8.0, 50.0, 8.0)
    for i, lon in enumerate(range(-180, 180, 45))
)


def texture_box(width: int, height: int, texture: tuple) -> tuple[int, int, int, int]:
    """The equirect pixel box ``(x0, y0, x1, y1)`` (inclusive, rows clipped to the image;
    x may run past the right edge: it wraps) of a texture on a ``width`` x ``height``
    panorama."""
    _, lon, lat, wd, hd = texture
    cx = (lon / 360.0 + 0.5) * width - 0.5
    cy = (0.5 - lat / 180.0) * height - 0.5
    hw, hh = wd / 360.0 * width / 2, hd / 180.0 * height / 2
    y0, y1 = max(round(cy - hh), 0), min(round(cy + hh), height - 1)
    return round(cx - hw), y0, round(cx + hw), y1


def cut(image: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    """The pixels (h, w, 3) uint8 of ``box`` (:func:`texture_box`) of a panorama image
    (Hp, Wp, 3), its columns wrapping."""
    x0, y0, x1, y1 = box
    cols = np.arange(x0, x1 + 1) % image.shape[1]
    return image[y0 : y1 + 1][:, cols]


def _wave(
    rng: np.random.Generator,
    wavelength: tuple[float, float],
    freq: tuple[float, float],
    xx: np.ndarray,
    yy: np.ndarray,
    s: float,
    phase_hi: float = 2 * math.pi,
) -> tuple[np.ndarray, float, float]:
    """A travelling wave train drawn from ``rng`` (wavelength in px, frequency in Hz in
    those ranges, a random direction and phase in [0, ``phase_hi``)): its phase (H, W)
    float32 over the pixel grids ``xx``, ``yy`` at time ``s`` seconds, and its wave vector
    (radians per px)."""
    lam = rng.uniform(*wavelength)
    f = rng.uniform(*freq)
    ang = rng.uniform(0.0, 2 * math.pi)
    kx, ky = math.cos(ang) * 2 * math.pi / lam, math.sin(ang) * 2 * math.pi / lam
    return kx * xx + ky * yy - 2 * math.pi * f * s + rng.uniform(0, phase_hi), kx, ky


def animate(kind: str, patch: np.ndarray, t: int, fps: float, seed: int) -> np.ndarray:
    """The look at frame ``t`` of a dynamic texture of ``kind`` over ``patch`` (h, w, 3)
    uint8, the box's still pixels; returns (h, w, 3) uint8."""
    if kind not in TEXTURE_KINDS:
        raise ParameterError(f"kind: expected one of {', '.join(TEXTURE_KINDS)}, got {kind!r}")
    rng = np.random.default_rng([seed, 0x7E47, TEXTURE_KINDS.index(kind)])
    h, w = patch.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    s = t / fps
    base = patch.astype(np.float32)
    if kind == "water":
        surface = cv2.GaussianBlur(base, (0, 0), 3.0)
        height = np.zeros((h, w), np.float32)
        dx = np.zeros((h, w), np.float32)
        dy = np.zeros((h, w), np.float32)
        for _ in range(5):
            phase, kx, ky = _wave(rng, (4.0, 14.0), (1.5, 3.0), xx, yy, s)
            height += np.sin(phase) / 5
            c = np.cos(phase) / 5
            dx += c * kx
            dy += c * ky
        # the slope (radians per pixel, times a depth) shifts the seen surface
        k = 1.5 / max(float(np.abs(dx).max()), float(np.abs(dy).max()), 1e-6)
        seen = cv2.remap(surface, xx + k * dx, yy + k * dy, cv2.INTER_LINEAR, cv2.BORDER_REFLECT)
        out = seen * (1 + 0.3 * height[..., None]) + 60 * np.maximum(height, 0)[..., None] ** 2
        # sun glints: on a few crest pixels, new ones every frame (a glint lasts a frame)
        crest = np.flatnonzero(height.ravel() > 0.35)
        sparkle = np.zeros(h * w, np.float32)
        if crest.size:
            now = np.random.default_rng([seed, 0x6714, t])
            sparkle[now.choice(crest, max(1, crest.size // 40), replace=False)] = 1.0
        # (a lone pixel blurred by sigma 0.8 peaks at 1 / (2 pi 0.8^2): brought back to 1)
        sparkle = cv2.GaussianBlur(sparkle.reshape(h, w), (0, 0), 0.8) * 2 * math.pi * 0.64
        out = out + 110 * np.minimum(sparkle, 1.0)[..., None]
    else:  # foliage
        # the leaves: a fixed field of blobs, light and dark, about 3 px across
        leaves = cv2.GaussianBlur(rng.standard_normal((h, w)).astype(np.float32), (0, 0), 1.2)
        leaves /= max(float(leaves.std()), 1e-6)
        sway_x = np.zeros((h, w), np.float32)
        sway_y = np.zeros((h, w), np.float32)
        for _ in range(3):
            wave = np.sin(_wave(rng, (20.0, 45.0), (0.8, 1.6), xx, yy, s, phase_hi=6.3)[0])
            sway_x += 0.6 * wave * rng.uniform(0.6, 1.0)
            sway_y += 0.5 * wave * rng.uniform(0.0, 0.5)
        moved = cv2.remap(leaves, xx + sway_x, yy + sway_y, cv2.INTER_LINEAR, cv2.BORDER_REFLECT)
        # each leaf (a cell of 3 px) flickers on its own phase
        cells = rng.uniform(0, 2 * math.pi, (h // 3 + 1, w // 3 + 1)).astype(np.float32)
        phase = cells[(yy // 3).astype(np.int32), (xx // 3).astype(np.int32)]
        flicker = 1 + 0.2 * np.sin(2 * math.pi * 2.5 * s + phase)
        green = np.array([60, 150, 70], np.float32)  # BGR
        leaf = green * (1 + 0.35 * moved[..., None])
        out = 0.35 * base + 0.65 * leaf * flicker[..., None]
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)
