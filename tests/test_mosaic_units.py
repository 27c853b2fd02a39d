"""Unit checks of the mosaic's geometry: eq. 19, the chain solver, the cone's maps."""

from __future__ import annotations

import numpy as np

from dmpano.geometry import Similarity
from dmpano.mosaic.accumulate import accumulate
from dmpano.mosaic.cone import ConeGeometry
from dmpano.mosaic.graph import solve_chain

W, H = 384, 288


def _pairs(n=40, seed=0):
    rng = np.random.default_rng(seed)
    mats = [np.eye(3)]
    for _ in range(n):
        th = Similarity(tu=rng.uniform(10, 15), tv=rng.normal(0, 1), alpha=rng.normal(0, 0.01))
        mats.append(th.pixel_matrix(W, H))
    return np.array(mats)


def test_chain_without_links_is_eq19():
    pairs = _pairs()
    assert np.allclose(solve_chain(pairs, [], W, H), accumulate(pairs), atol=1e-9)


def test_a_consistent_link_changes_nothing_and_a_wrong_one_is_spread():
    pairs = _pairs()
    chain = accumulate(pairs)
    good = (20, 10, np.linalg.inv(chain[10]) @ chain[20])
    assert np.allclose(solve_chain(pairs, [good], W, H), chain, atol=1e-6)
    off = good[2].copy()
    off[1, 2] += 3.0  # a link 3 px off vertically: the solution moves by a fraction of it
    moved = solve_chain(pairs, [(20, 10, off)], W, H)
    d = abs(moved[20][1, 2] - chain[20][1, 2])
    assert 0.1 < d < 3.0


def test_cone_maps_round_trip():
    o = np.array([1000.0, -14000.0])
    pt = lambda r, a: (o[0] + r * np.cos(a), o[1] + r * np.sin(a))  # noqa: E731
    a0, th = np.pi / 2, 0.16
    cone = ConeGeometry.from_segments(
        pt(14000, a0), pt(14288, a0), pt(14000, a0 - th), pt(14288, a0 - th)
    )
    assert np.isclose(cone.theta, th) and np.allclose(cone.apex, o)
    lr = np.array([[0.0, 0.0], [100.0, 50.0], [cone.width - 1.0, cone.height - 1.0]])
    assert np.allclose(cone.mosaic_to_panorama(cone.panorama_to_mosaic(lr)), lr, atol=1e-6)
    flat = ConeGeometry.from_segments((0, 0), (0, 288), (2400, 5), (2401, 290))
    assert np.allclose(flat.mosaic_to_panorama(flat.panorama_to_mosaic(lr)), lr, atol=1e-6)
