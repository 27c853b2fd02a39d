"""Invariants of the similarity of eq. 7 / 14 and of the pixel conventions."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from dmpano.geometry import (
    Similarity,
    affine_inverse,
    apply_homography,
    band_error,
    central_band_points,
)

thetas = st.builds(
    Similarity,
    tu=st.floats(-60, 60),
    tv=st.floats(-30, 30),
    alpha=st.floats(-0.2, 0.2),
    s=st.floats(0.6, 1.6),
)


@given(thetas)
def test_matrix_roundtrip(th):
    back = Similarity.from_matrix(th.matrix())
    assert np.allclose(back.as_tuple(), th.as_tuple(), atol=1e-9)


@given(thetas, st.integers(16, 2000), st.integers(16, 2000))
def test_pixel_matrix_roundtrip(th, w, h):
    back = Similarity.from_pixel_matrix(th.pixel_matrix(w, h), w, h)
    assert np.allclose(back.as_tuple(), th.as_tuple(), atol=1e-7)


@given(thetas)
def test_inverse_composes_to_identity(th):
    ident = th.compose(th.inverse())
    assert np.allclose(ident.matrix(), np.eye(3), atol=1e-9)


@given(thetas, thetas)
def test_compose_is_matrix_product(a, b):
    assert np.allclose(a.compose(b).matrix(), a.matrix() @ b.matrix(), atol=1e-9)


@given(thetas)
def test_affine_inverse_matches_linalg(th):
    m = th.pixel_matrix(384, 288)
    assert np.allclose(affine_inverse(m), np.linalg.inv(m), atol=1e-9)


def test_small_angle_form_of_eq7():
    # eq. 7: s u' = u + a v + Tu, s v' = v - a u + Tv (to first order in a)
    th = Similarity(tu=3.0, tv=-2.0, alpha=1e-4, s=1.01)
    u, v = 40.0, -25.0
    x, y = apply_homography(th.matrix(), np.array([[u, v]]))[0]
    assert math.isclose(th.s * x, u + th.alpha * v + th.tu, abs_tol=1e-6)
    assert math.isclose(th.s * y, v - th.alpha * u + th.tv, abs_tol=1e-6)


def test_pixel_centre_convention():
    # a pure scale about the image centre leaves the centre pixel (W-1)/2, (H-1)/2 fixed
    m = Similarity(s=2.0).pixel_matrix(5, 3)
    assert np.allclose(apply_homography(m, np.array([[2.0, 1.0]])), [[2.0, 1.0]])


def test_band_points_and_error():
    pts = central_band_points(384, 288)
    assert pts[:, 0].min() >= 191.5 - 12 and pts[:, 0].max() <= 191.5 + 12
    assert pts[:, 1].min() == 0 and pts[:, 1].max() >= 284
    shift = np.eye(3)
    shift[0, 2] = 0.25
    assert math.isclose(band_error(shift, np.eye(3), 384, 288), 0.25)
