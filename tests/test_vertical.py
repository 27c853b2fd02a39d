"""The world's vertical read from the scene's vertical lines (dmpano.cameras.vertical)."""

from __future__ import annotations

import math

import cv2
import numpy as np

from dmpano.cameras.vertical import UP, read_vertical

W, H, F = 384, 288, 384.0


def _rot(axis, deg: float) -> np.ndarray:
    v, _ = cv2.Rodrigues(np.asarray(axis, float) * math.radians(deg))
    return v


def _frames(true_up: np.ndarray, vertical: bool = True):
    """Frames of a camera turning about ``true_up`` (every 15°, 24 frames), each seeing
    poles (vertical lines) or, with ``vertical`` False, rails (lines along the horizon)
    drawn where the pinhole puts them. Returns the images and the cameras' rotations
    (camera rays -> world rays)."""
    # a world whose "up" is true_up: the turn's frame built about it
    tilt = _rot(
        np.cross(UP, true_up) / np.linalg.norm(np.cross(UP, true_up)),
        math.degrees(math.acos(UP @ true_up)),
    )
    k = np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1.0]])
    images, rots = {}, []
    for t in range(24):
        v = tilt @ _rot(UP, 15.0 * t)  # camera -> world
        rots.append(v)
        img = np.full((H, W), 90, np.uint8)
        for j in range(72):  # objects every 5° round the turn, at two distances
            az = math.radians(5.0 * j + 2.0)
            r = 4.0 + (j % 3)
            if vertical:
                a = np.array([r * math.sin(az), -1.5, r * math.cos(az)])
                b = a + np.array([0.0, 3.0, 0.0])
            else:
                a = np.array([r * math.sin(az), 0.5 + 0.2 * (j % 4), r * math.cos(az)])
                b = np.array([r * math.sin(az + 0.1), a[1], r * math.cos(az + 0.1)])
            ends = []
            for p in (a, b):
                c = v.T @ (tilt @ p)  # world point -> camera
                if c[2] <= 0.1:
                    break
                q = k @ c
                ends.append((q[:2] / q[2]).round().astype(int))
            if len(ends) == 2:
                cv2.line(img, tuple(map(int, ends[0])), tuple(map(int, ends[1])), 230, 2)
        images[t] = img
    return images, np.array(rots)


def test_the_poles_give_the_vertical_the_axes_plane_misses():
    true_up = _rot([1.0, 0.0, 0.3], 5.0) @ UP  # 5° off the levelled world's up
    images, rots = _frames(true_up)
    reading = read_vertical(images, rots, F)
    assert reading is not None
    err = math.degrees(math.acos(min(1.0, float(reading.up @ true_up))))
    assert err < 0.3 and abs(reading.tilt_deg - 5.0) < 0.3, (err, reading)
    assert reading.frames >= 10 and reading.rms_deg < 1.0
    # the rotation it gives brings the true up to the world's up
    assert np.allclose(reading.rotation(rots[0][:, 2]) @ reading.up, UP, atol=1e-9)


def test_lines_along_the_horizon_give_no_vertical():
    images, rots = _frames(_rot([1.0, 0.0, 0.0], 4.0) @ UP, vertical=False)
    assert read_vertical(images, rots, F) is None
