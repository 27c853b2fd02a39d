"""dmpano.synth: exact pinhole views of an equirectangular panorama, ground-truth sweeps."""

from __future__ import annotations

import argparse
import functools
import json
import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from dmpano.errors import DmpanoError, InputError, OutputError, ParameterError
from dmpano.synth import (
    HARD_PANORAMAS,
    MAX_ZOOM_STEP,
    Equirect,
    SweepConfig,
    bundled_panorama,
    cylinder_geometry,
    hard_family,
    intrinsics,
    load_truth,
    parse_bitrate,
    pixel_rays,
    plan_sweep,
    project_rays,
    psnr,
    relative_homography,
    render_cylinder,
    render_sweep,
    rotation_angles,
    rotation_matrix,
    true_cylinder_coords,
    true_homography,
    true_to_prev,
    video_psnr,
    write_sweep,
)
from dmpano.synth import cli as synth_cli
from dmpano.synth import sweep as synth_sweep
from dmpano.synth.camera import (
    directions_to_lonlat,
    equirect_to_lonlat,
    lonlat_to_directions,
    lonlat_to_equirect,
)
from dmpano.synth.sprites import outline, rasterise
from dmpano.synth.truth import angular_overlap_deg, frame_of_closure, yaw_progress_deg

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
SPHERE = SHARED / "panoramas" / "test-sphere.jpg"

# small sweeps keep the suite fast: 192 x 144, f = 192 (same field of view as 384 x 288)
SMALL = dict(width=192, height=144, focal_px=192.0)


def _sphere() -> Equirect:
    if not SPHERE.is_file():
        pytest.skip(f"{SPHERE} not present (the real test material lives beside the project)")
    return _load_sphere()


@functools.cache
def _load_sphere() -> Equirect:
    return Equirect.load(SPHERE)


@pytest.fixture(scope="module")
def pano() -> Equirect:
    return Equirect.load(bundled_panorama())


def _grey(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float64)


def _line_position(profile: np.ndarray, guess: float, half: int = 4) -> float:
    """Sub-pixel centre of a thin bright line near ``guess`` in a 1-D profile."""
    i0 = round(guess)
    xs = np.arange(i0 - half - 6, i0 + half + 7)
    seg = np.asarray(profile, np.float64)[xs]
    outer = np.abs(xs - guess) > half
    bg = np.polyval(np.polyfit(xs[outer], seg[outer], 1), xs)
    w = np.clip(seg - bg, 0.0, None) * ~outer
    assert w.sum() > 50, "no line found near the expected position"
    return float((w * xs).sum() / w.sum())


# --------------------------------------------------------------------------- data


def test_bundled_panorama_is_the_attributed_pannellum_photo():
    p = bundled_panorama()
    assert p.is_file() and p.name == "examplepano.jpg"
    assert p.stat().st_size == 2022065
    img = cv2.imread(str(p))
    assert img.shape == (2048, 4096, 3)
    readme = (p.parent / "README.md").read_text(encoding="utf-8")
    assert "examplepano.jpg from the Pannellum project, CC BY-SA 3.0" in readme
    shared = SHARED / "panoramas" / "examplepano.jpg"
    if shared.is_file():
        assert shared.read_bytes() == p.read_bytes()


# --------------------------------------------------------------------------- camera maths


def test_rotation_sign_conventions():
    axis = lambda r: r.T @ np.array([0.0, 0.0, 1.0])  # noqa: E731 - optical axis in the world
    assert axis(rotation_matrix(0.3))[0] > 0.29  # yaw > 0 pans right (+x)
    assert axis(rotation_matrix(0.0, 0.2))[1] < -0.19  # pitch > 0 looks up (-y)
    # roll > 0: a point above the image centre moves right (content turns clockwise)
    k = intrinsics(100.0, 101, 101)
    xy, _ = project_rays(k, rotation_matrix(0, 0, 0.1), pixel_rays(k, np.eye(3), [[50, 0]]))
    assert xy[0, 0] > 54.9 and xy[0, 1] > 0
    for ang in [(0.3, -0.2, 0.1), (-2.5, 0.4, -0.05), (3.0, 0.0, 0.7)]:
        r = rotation_matrix(*ang)
        assert np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1.0)
        assert np.allclose(rotation_angles(r), ang, atol=1e-12)


def test_rays_round_trip():
    rng = np.random.default_rng(1)
    k = intrinsics(384.0 * 1.3, 384, 288)
    r = rotation_matrix(1.1, -0.05, 0.02)
    xy = rng.uniform([-0.5, -0.5], [383.5, 287.5], (200, 2))
    d = pixel_rays(k, r, xy)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    back, front = project_rays(k, r, d)
    assert front.all() and np.abs(back - xy).max() < 1e-9
    _, front = project_rays(k, r, -d)
    assert not front.any()
    lam, phi = directions_to_lonlat(d)
    assert np.allclose(lonlat_to_directions(lam, phi), d)
    e = lonlat_to_equirect(lam, phi, 4096, 2048)
    lam2, phi2 = equirect_to_lonlat(e, 4096, 2048)
    assert np.allclose(lam2, lam) and np.allclose(phi2, phi)
    # the equirect's centre point is the forward direction; its left edge is lam = -pi
    assert np.allclose(lonlat_to_equirect(0.0, 0.0, 4096, 2048), [2047.5, 1023.5])
    assert np.allclose(lonlat_to_equirect(-math.pi, math.pi / 2, 4096, 2048), [-0.5, -0.5])


def test_true_homography_maps_pixels_to_the_same_rays():
    rng = np.random.default_rng(2)
    ka, kb = intrinsics(384.0, 384, 288), intrinsics(384.0 * 1.12, 384, 288)
    ra, rb = rotation_matrix(0.40, 0.01, -0.02), rotation_matrix(0.43, -0.01, 0.01)
    h = relative_homography(ka, ra, kb, rb)  # a -> b
    xy = rng.uniform(0, 300, (50, 2))
    ph = np.column_stack([xy, np.ones(50)]) @ h.T
    xb = ph[:, :2] / ph[:, 2:]
    assert np.abs(pixel_rays(kb, rb, xb) - pixel_rays(ka, ra, xy)).max() < 1e-12
    assert h[2, 2] == 1.0


@pytest.mark.shared
def test_projection_is_exact_on_the_sphere_grid():
    """Grid lines of test-sphere.jpg (every 45° of longitude, 22.5° of latitude) land where
    the exact pinhole model puts them, to a few hundredths of a pixel."""
    e = _sphere()
    w, h, f = 384, 288, 300.0
    cx, cy = (w - 1) / 2, (h - 1) / 2
    errors = []
    for yaw in (30.0, 35.3, 41.7):  # meridian 45° at u = f tan(45° - yaw), a vertical line
        g = _grey(e.render(rotation_matrix(math.radians(yaw)), f, w, h))
        want = cx + f * math.tan(math.radians(45.0 - yaw))
        errors += [_line_position(g[row], want) - want for row in (int(cy) + 30, int(cy) - 40)]
    for pitch in (10.0, 7.3, 14.1):  # parallel 22.5° on the centre column (yaw 22.5°, clean)
        g = _grey(e.render(rotation_matrix(math.radians(22.5), math.radians(pitch)), f, w, h))
        want = cy - f * math.tan(math.radians(22.5 - pitch))
        errors.append(_line_position(g[:, 191:193].mean(axis=1), want) - want)
    for roll in (8.0, -5.0):  # meridian 0° through the centre, turned clockwise by roll
        g = _grey(e.render(rotation_matrix(0.0, 0.0, math.radians(roll)), f, w, h))
        for row in (int(cy) - 60, int(cy) + 60):
            want = cx - (row - cy) * math.tan(math.radians(roll))
            errors.append(_line_position(g[row], want) - want)
    assert np.abs(errors).max() < 0.12, np.round(errors, 3)


@pytest.mark.shared
def test_centre_pixel_is_the_panorama_centre_colour():
    """Yaw = pitch = roll = 0 looks at the equirect's centre, unmirrored: the centre pixel
    is on the crossing of meridian 0 and the equator, and the quadrants around it have the
    colours of the panorama's quadrants (the label "0,0" sits in the upper-right one)."""
    e = _sphere()
    frame = e.render(np.eye(3), 384.0, 385, 289).astype(float)  # odd size: pixel on the axis
    assert frame[144, 192].min() > 210  # white lines (the background is darker in G)
    img = e.image.astype(float)
    for dy, dx in ((-1, -1), (1, -1), (1, 1)):  # (row, column) side of the crossing
        want = np.median(
            img[1000 + dy * 16 - 5 : 1000 + dy * 16 + 5, 2000 + dx * 16 - 5 : 2000 + dx * 16 + 5],
            axis=(0, 1),
        )
        got = frame[144 + dy * 10, 192 + dx * 10]  # 10 frame px ~ 1.5 deg ~ 16.6 pano px
        assert np.abs(got - want).max() < 8, (dy, dx, got, want)


def test_rendering_wraps_the_seam(pano):
    """A view straddling longitude +-180° is seamless: it matches the same view rendered
    from the panorama rolled by half a turn."""
    rolled = Equirect(np.roll(pano.image, pano.width // 2, axis=1))
    a = pano.render(rotation_matrix(math.pi - 0.01), 192.0, 192, 144)
    b = rolled.render(rotation_matrix(-0.01), 192.0, 192, 144)
    assert psnr(a, b) > 40.0


def test_antialiasing_reduces_aliasing(pano):
    """Supersampled rendering is close to a heavily supersampled reference, plain bilinear
    sampling is not."""
    r = rotation_matrix(0.7, -0.1, 0.0)
    ref = pano.render(r, 192.0, 192, 144, supersample=4)
    anti = psnr(pano.render(r, 192.0, 192, 144, supersample=2), ref)
    plain = psnr(pano.render(r, 192.0, 192, 144, supersample=1), ref)
    assert anti > plain + 3.0, (anti, plain)


def test_equirect_rejects_bad_images(tmp_path):
    with pytest.raises(ParameterError, match="image"):
        Equirect(np.zeros((10, 10), np.float32))
    with pytest.raises(InputError, match="does not exist"):
        Equirect.load(tmp_path / "missing.jpg")
    (tmp_path / "bad.jpg").write_bytes(b"not an image")
    with pytest.raises(InputError, match="not an image"):
        Equirect.load(tmp_path / "bad.jpg")


# --------------------------------------------------------------------------- sweep plans


def test_default_plan_pans_390_degrees_within_speed_limits():
    tr = plan_sweep(SweepConfig(seed=5))
    steps = np.diff(tr.yaw_deg)
    assert math.isclose(tr.yaw_deg[-1] - tr.yaw_deg[0], 390.0, abs_tol=1e-9)
    assert steps.max() <= 2.5 + 1e-12 and steps.min() > 0.5
    assert abs(steps.mean() - 1.8) < 0.01 and steps.std() > 0.1  # speed really varies
    assert np.abs(np.diff(steps)).max() < 0.05  # ... smoothly
    assert np.abs(tr.pitch_deg).max() <= 1.5 + 1e-12 and np.abs(tr.roll_deg).max() <= 1.5 + 1e-12
    assert np.abs(tr.pitch_deg).max() > 1.2 and np.abs(tr.roll_deg).max() > 1.2
    assert tr.n_frames == 218 and np.all(tr.focal == 384.0) and np.all(tr.gain == 1.0)
    assert np.array_equal(tr.to_prev[0], np.eye(3))
    # small-angle reading: the centre of frame t was f * tan(dyaw) to the right in frame t-1
    c = np.array([191.5, 143.5, 1.0])
    shift = np.array([(h @ c)[0] / (h @ c)[2] - 191.5 for h in tr.to_prev[1:]])
    assert np.allclose(shift, 384.0 * np.tan(np.radians(steps)), rtol=0.01, atol=0.3)
    other = plan_sweep(SweepConfig(seed=6))
    assert other.yaw_deg[0] != tr.yaw_deg[0]
    assert np.array_equal(plan_sweep(SweepConfig(seed=5)).R, tr.R)


HARD = dict(
    pan_deg=360.0,
    overlap_deg=9.0,
    pan_speed_deg=1.5,
    max_pan_deg_per_frame=4.5,
    pan_step_min_deg=0.5,
    pan_step_max_deg=4.5,
    wobble="drift",
)


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_drift_wobble_hits_its_range_and_return(seed):
    rng = np.random.default_rng(100 + seed)
    tilt, roll = rng.uniform(12.5, 15.0), rng.uniform(8.0, 9.0)
    back_t = rng.choice([-1, 1]) * rng.uniform(10.0, 12.0)
    back_r = rng.choice([-1, 1]) * rng.uniform(4.0, 6.5)
    cfg = SweepConfig(
        **HARD, tilt_deg=tilt, roll_deg=roll, tilt_return_deg=back_t, roll_return_deg=back_r,
        base_pitch_deg=2.0, seed=seed,
    )  # fmt: skip
    tr = plan_sweep(cfg)
    n = frame_of_closure(tr)
    assert n is not None and n < tr.n_frames - 1
    assert abs(np.ptp(tr.pitch_deg) - tilt) < 1e-6 and abs(np.ptp(tr.roll_deg) - roll) < 1e-6
    assert abs(tr.pitch_deg[n] - tr.pitch_deg[0] - back_t) < 1e-9  # not pulled back to 0
    assert abs(tr.roll_deg[n] - tr.roll_deg[0] - back_r) < 1e-9
    assert math.isclose(tr.pitch_deg.max() + tr.pitch_deg.min(), 4.0, abs_tol=1e-9)  # mid 2°
    assert math.isclose(tr.roll_deg.max() + tr.roll_deg.min(), 0.0, abs_tol=1e-9)
    # hand-held plausible: smooth, small per-frame changes, and not just a straight ramp
    for a in (tr.pitch_deg, tr.roll_deg):
        assert np.abs(np.diff(a)).max() < 0.6
        ramp = np.linspace(a[0], a[n], n + 1)
        assert np.abs(a[: n + 1] - ramp).max() > 0.3
    assert np.array_equal(plan_sweep(cfg).R, tr.R)  # deterministic from the seed
    # without a return offset the walk ends where it wanders, the range still exact
    free = plan_sweep(SweepConfig(wobble="drift", tilt_deg=tilt, roll_deg=roll, seed=seed))
    assert abs(np.ptp(free.pitch_deg) - tilt) < 1e-6 and abs(np.ptp(free.roll_deg) - roll) < 1e-6
    assert not np.array_equal(free.pitch_deg, plan_sweep(SweepConfig(
        wobble="drift", tilt_deg=tilt, roll_deg=roll, seed=seed + 1)).pitch_deg)  # fmt: skip


def test_free_drifts_end_away_from_their_start():
    ends = [
        plan_sweep(SweepConfig(wobble="drift", tilt_deg=13.0, roll_deg=8.5, seed=s)).pitch_deg
        for s in range(8)
    ]
    offsets = np.abs([p[-1] - p[0] for p in ends])
    assert np.median(offsets) > 3.0  # a random walk, not a wobble about its start


@pytest.mark.parametrize("seed", [0, 7, 21])
@pytest.mark.parametrize("direction", [1, -1])
def test_step_range_and_pan_direction(seed, direction):
    cfg = SweepConfig(**HARD, tilt_deg=13.0, roll_deg=8.5, seed=seed, pan_direction=direction)
    tr = plan_sweep(cfg)
    steps = direction * np.diff(tr.yaw_deg)
    assert steps.min() >= 0.5 - 1e-9 and steps.max() <= 4.5 + 1e-9
    assert steps.min() < 0.5 + 1e-9 and steps.max() > 4.5 - 1e-9  # both ends reached
    assert math.isclose(steps.sum(), 369.0, abs_tol=1e-9) and tr.n_frames == 247
    assert np.abs(np.diff(steps)).max() < 0.5  # the speed changes smoothly
    if direction == -1:
        assert np.all(np.diff(tr.yaw_deg) < 0)  # yaw decreasing
        right = plan_sweep(SweepConfig(**{**cfg.to_dict(), "pan_direction": 1}))
        assert np.allclose(tr.yaw_deg - tr.yaw_deg[0], right.yaw_deg[0] - right.yaw_deg, atol=1e-9)
        assert np.array_equal(tr.pitch_deg, right.pitch_deg)
    assert tr.pan_direction == direction
    assert math.isclose(yaw_progress_deg(tr)[-1], 369.0, abs_tol=1e-9)
    assert math.isclose(angular_overlap_deg(tr), 9.0, abs_tol=1e-9)
    n = frame_of_closure(tr)
    assert yaw_progress_deg(tr)[n] >= 360.0 > yaw_progress_deg(tr)[n - 1]
    # the small-angle reading of to_prev follows the direction: Tu ~ f * dyaw
    c = np.array([191.5, 143.5, 1.0])
    shift = np.array([(h @ c)[0] / (h @ c)[2] - 191.5 for h in tr.to_prev[1:]])
    assert np.all(np.sign(shift[np.abs(steps) > 1.0]) == direction)


def test_new_options_are_validated():
    with pytest.raises(ParameterError, match="pan_direction"):
        SweepConfig(pan_direction=0)
    with pytest.raises(ParameterError, match="pan_direction"):
        SweepConfig(pan_direction=True)
    with pytest.raises(ParameterError, match="both None or both set"):
        SweepConfig(pan_step_min_deg=0.5)
    with pytest.raises(ParameterError, match="pan_step_max_deg"):
        SweepConfig(pan_step_min_deg=0.5, pan_step_max_deg=4.5)  # > max_pan_deg_per_frame
    with pytest.raises(ParameterError, match="pan_step_min_deg"):
        SweepConfig(pan_step_min_deg=2.0, pan_step_max_deg=2.5)  # > pan_speed_deg
    with pytest.raises(ParameterError, match="wobble"):
        SweepConfig(wobble="sine")
    with pytest.raises(ParameterError, match="tilt_return_deg: expected None unless"):
        SweepConfig(tilt_return_deg=1.0)
    with pytest.raises(ParameterError, match="roll_return_deg"):
        SweepConfig(wobble="drift", roll_deg=3.0, roll_return_deg=4.0)
    with pytest.raises(ParameterError, match="tilt_deg: expected a drift range >="):
        plan_sweep(SweepConfig(wobble="drift", tilt_deg=10.0, tilt_return_deg=10.0))
    cfg = SweepConfig(**HARD, tilt_deg=13.0, tilt_return_deg=-12.0, pan_direction=-1)
    assert SweepConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_hard_family_is_the_drifting_hand_held_turn():
    fam = hard_family(24)
    assert len(fam) == 24 and fam[:5] == hard_family(5) and hard_family(3, seed0=7) != fam[:3]
    assert [c.pan_direction for c in fam[:4]] == [1, -1, 1, -1]
    assert len({c.seed for c in fam}) == 24 and len(HARD_PANORAMAS) == 3
    for c in fam:
        assert (c.width, c.height, c.focal_px, c.wobble) == (384, 288, 384.0, "drift")
        assert 12.0 <= c.tilt_deg <= 15.0 and 8.0 <= c.roll_deg <= 9.0
        assert 360.0 <= c.total_pan_deg <= 370.0
        tr = plan_sweep(c)
        steps = np.abs(np.diff(tr.yaw_deg))
        assert tr.n_frames == 246 and 1.46 < steps.mean() < 1.52
        assert steps.min() > 0.5 - 1e-9 and steps.max() < 4.5 + 1e-9
        n = frame_of_closure(tr)
        assert n is not None and 360.0 <= yaw_progress_deg(tr)[-1] <= 370.0
        assert 12.0 <= abs(tr.pitch_deg[n] - tr.pitch_deg[0]) <= 14.0
        assert 4.0 <= abs(tr.roll_deg[n] - tr.roll_deg[0]) <= 8.0
        assert abs(np.ptp(tr.pitch_deg) - c.tilt_deg) < 1e-6
    with pytest.raises(ParameterError, match="n: expected"):
        hard_family(0)
    with pytest.raises(ParameterError, match="seed0"):
        hard_family(2, seed0=-1)


def test_true_motions_compose_around_the_full_turn():
    tr = plan_sweep(SweepConfig(tilt_deg=0.0, roll_deg=0.0, seed=3, **SMALL))
    n = int(np.nonzero(tr.yaw_deg - tr.yaw_deg[0] >= 360.0)[0][0])
    chain = np.eye(3)
    for t in range(n, 0, -1):
        chain = tr.to_prev[t] @ chain  # frame n -> frame 0
    chain /= chain[2, 2]
    assert np.abs(chain - true_homography(tr, n, 0)).max() < 1e-8
    # one full turn plus delta: a pure pan by delta
    delta = math.radians(tr.yaw_deg[n] - tr.yaw_deg[0] - 360.0)
    cx, cy = (tr.width - 1) / 2, (tr.height - 1) / 2
    p = chain @ np.array([cx, cy, 1.0])
    assert np.allclose(p[:2] / p[2], [cx + 192.0 * math.tan(delta), cy], atol=1e-6)
    # with wobble the chain still equals the direct relation of the two rotations
    tw = plan_sweep(SweepConfig(seed=3, **SMALL))
    chain = np.eye(3)
    for t in range(n, 0, -1):
        chain = tw.to_prev[t] @ chain
    direct = intrinsics(192.0, 192, 144) @ tw.R[0] @ tw.R[n].T @ np.linalg.inv(tw.K[n])
    assert np.abs(chain / chain[2, 2] - direct / direct[2, 2]).max() < 1e-8


def test_zoom_segments_stop_the_pan_and_respect_the_step_limit():
    cfg = SweepConfig(zoom_segments=((0.3, 3.0), (0.7, 0.6)), pan_deg=60, overlap_deg=0, **SMALL)
    tr = plan_sweep(cfg)
    ratio = tr.focal[1:] / tr.focal[:-1]
    assert ratio.max() <= MAX_ZOOM_STEP + 1e-12 and 1 / ratio.min() <= MAX_ZOOM_STEP + 1e-12
    assert ratio.max() > 1.12  # the limit is what shapes the 3x ramp
    assert len(tr.zoom_segments) == 2
    for z, k in zip(tr.zoom_segments, (3.0, 0.6), strict=True):
        assert z.peak_scale == k
        assert tr.focal[z.first] == tr.focal[z.last] == 192.0
        h0, h1 = z.hold
        assert h1 - h0 + 1 == cfg.zoom_hold_frames
        assert np.allclose(tr.focal[h0 : h1 + 1], 192.0 * k)
        assert np.all(tr.yaw_deg[z.first : z.last + 1] == tr.yaw_deg[z.first])  # pan stopped
        assert tr.yaw_deg[z.last + 1] > tr.yaw_deg[z.last]  # ... and resumes
        assert h0 - z.first >= cfg.zoom_ramp_frames
    assert tr.zoom_segments[0].hold[0] - tr.zoom_segments[0].first > 10  # 3x needs > 10 frames
    # while zooming, to_prev is a scaling about the centre (up to the wobble)
    z = tr.zoom_segments[0]
    s = tr.to_prev[z.first + 3]
    assert np.isclose(s[0, 0], tr.focal[z.first + 2] / tr.focal[z.first + 3], rtol=0.01)


def test_exposure_gain_ramps_linearly(pano):
    cfg = SweepConfig(pan_deg=20, overlap_deg=0, noise_sigma=0.0, exposure_drift=0.12, **SMALL)
    sw = render_sweep(pano, cfg)
    g = sw.truth.gain
    assert g[0] == 1.0 and math.isclose(g[-1], 1.12) and np.allclose(np.diff(g, 2), 0.0)
    t = len(sw) - 1
    bright = sw.frame(t).image.astype(float)
    plain = sw.frame(t, noise=False).image.astype(float)
    ok = plain < 200  # away from clipping
    assert abs(np.median(bright[ok] / np.maximum(plain[ok], 1)) - 1.12) < 0.01


def test_noise_is_gaussian_and_deterministic(pano):
    sw = render_sweep(pano, SweepConfig(pan_deg=10, overlap_deg=0, **SMALL))
    a, b = sw.frame(3).image, sw.frame(3).image
    assert np.array_equal(a, b)
    clean = sw.frame(3, noise=False).image.astype(float)
    d = (a.astype(float) - clean)[(clean > 10) & (clean < 245)]
    assert abs(d.std() - 2.0) < 0.1 and abs(d.mean()) < 0.05


def test_config_validation_names_the_parameter():
    with pytest.raises(ParameterError, match="pan_speed_deg"):
        SweepConfig(pan_speed_deg=3.0)  # above max_pan_deg_per_frame
    with pytest.raises(ParameterError, match="zoom_segments"):
        SweepConfig(zoom_segments=((0.5, 1.0),))
    with pytest.raises(ParameterError, match="width: expected an integer"):
        SweepConfig(width=100.5)
    with pytest.raises(ParameterError, match="seed"):
        SweepConfig(seed=-1)
    cfg = SweepConfig(zoom_segments=[[0.5, 2]], n_sprites=2)
    assert cfg.zoom_segments == ((0.5, 2.0),)
    assert SweepConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ParameterError, match="config"):
        SweepConfig.from_dict({"bogus": 1})
    assert issubclass(ParameterError, DmpanoError)


# --------------------------------------------------------------------------- rendering


@pytest.mark.parametrize("direction", [1, -1])
@pytest.mark.parametrize("pair", [(5, 4), (14, 13), (20, 12)])
def test_true_homography_aligns_rendered_frames(pano, pair, direction):
    """Warping frame t by the true motion onto frame s reproduces frame s (noise-free),
    through pan (either way), wobble and zoom; a one-pixel error in the motion is clearly
    worse."""
    cfg = SweepConfig(
        pan_deg=40,
        overlap_deg=0,
        zoom_segments=((0.4, 1.6),),
        seed=4,
        pan_direction=direction,
        **SMALL,
    )
    sw = render_sweep(pano, cfg)
    t, s = pair
    h = true_homography(sw.truth, t, s)
    if s == t - 1:
        assert np.array_equal(h, true_to_prev(sw.truth, t))
    src, ref = sw.frame(t, noise=False).image, sw.frame(s, noise=False).image
    size = (cfg.width, cfg.height)

    def score(m: np.ndarray) -> float:
        warped = cv2.warpPerspective(src, m, size, flags=cv2.INTER_LINEAR)
        valid = cv2.warpPerspective(np.full(src.shape[:2], 255, np.uint8), m, size)
        valid = cv2.erode(valid, np.ones((5, 5), np.uint8)) == 255
        assert valid.mean() > 0.3
        return psnr(warped[valid], ref[valid])

    good = score(h)
    bad = score(np.array([[1, 0, 1.0], [0, 1, 0], [0, 0, 1]]) @ h)
    assert good > 30.0, good
    assert good > bad + 4.0, (good, bad)


def test_true_to_prev_aligns_a_drifting_leftward_pan_at_its_fastest_step(pano):
    """The hard family's motion at 192 x 144: drift, a 0.5-4.5° step range, panning left;
    the true to_prev of the largest step and of a frame with the most roll change still
    reproduce the previous rendered frame."""
    cfg = SweepConfig(
        pan_deg=60, overlap_deg=0, pan_speed_deg=1.5, max_pan_deg_per_frame=4.5,
        pan_step_min_deg=0.5, pan_step_max_deg=4.5, wobble="drift", tilt_deg=4.0,
        roll_deg=3.0, tilt_return_deg=3.0, roll_return_deg=-2.0, pan_direction=-1,
        seed=12, **SMALL,
    )  # fmt: skip
    sw = render_sweep(pano, cfg)
    tr = sw.truth
    fast = int(np.argmax(-np.diff(tr.yaw_deg))) + 1
    turn = int(np.argmax(np.abs(np.diff(tr.roll_deg)))) + 1
    assert -np.diff(tr.yaw_deg)[fast - 1] > 4.4
    size = (cfg.width, cfg.height)
    for t in (fast, turn):
        src, ref = sw.frame(t, noise=False).image, sw.frame(t - 1, noise=False).image
        h = true_to_prev(tr, t)
        warped = cv2.warpPerspective(src, h, size, flags=cv2.INTER_LINEAR)
        valid = cv2.warpPerspective(np.full(src.shape[:2], 255, np.uint8), h, size)
        valid = cv2.erode(valid, np.ones((5, 5), np.uint8)) == 255
        mirrored = np.array([[1, 0, -2 * h[0, 2]], [0, 1, 0], [0, 0, 1]]) @ h  # rightward
        worse = cv2.warpPerspective(src, mirrored, size, flags=cv2.INTER_LINEAR)
        good = psnr(warped[valid], ref[valid])
        assert good > 30.0 and good > psnr(worse[valid], ref[valid]) + 4.0, (t, good)


def test_sprites_are_non_convex_textured_and_bounded(pano):
    cfg = SweepConfig(pan_deg=40, overlap_deg=0, n_sprites=2, seed=7, noise_sigma=0.0, **SMALL)
    sw = render_sweep(pano, cfg)
    limit = cfg.sprite_max_area_frac * cfg.width * cfg.height
    seen = {1: 0, 2: 0}
    ratios = []
    for fr in sw:
        assert fr.mask.dtype == np.uint8 and set(np.unique(fr.mask)) <= {0, 255}
        assert np.array_equal(fr.mask > 0, fr.ids > 0)
        for i in fr.sprite_ids_visible:
            m = (fr.ids == i).astype(np.uint8)
            area = int(m.sum())
            assert 0 < area <= limit
            seen[i] += 1
            ys, xs = np.nonzero(m)
            inside = xs.min() > 0 and ys.min() > 0 and xs.max() < cfg.width - 1
            if inside and ys.max() < cfg.height - 1 and area > 200:
                hull = cv2.convexHull(np.column_stack([xs, ys]).astype(np.int32))
                ratios.append(area / max(1.0, cv2.contourArea(hull) + 0.5 * len(hull)))
    assert min(seen.values()) >= 8  # each sprite is seen for a good part of the small sweep
    assert ratios and max(ratios) < 0.9, ratios  # non-convex in every full view
    # the sprite's texture differs from the background it hides
    fr = next(f for f in sw if f.mask.sum() > 255 * 300)
    clean = sw.panorama.render(sw.truth.R[fr.index], sw.truth.focal[fr.index], 192, 144)
    on = fr.mask > 0
    assert np.abs(fr.image[on].astype(float) - clean[on]).mean() > 40
    far = cv2.dilate(fr.mask, np.ones((5, 5), np.uint8)) == 0
    assert np.array_equal(fr.image[far], clean[far])  # untouched away from the sprites


def test_outlines_are_non_convex_at_every_phase():
    cfg = SweepConfig(n_sprites=2)
    for spec in plan_sweep(cfg).sprites:
        for t in np.linspace(0, spec.gait_period, 9):
            a = rasterise(spec, float(t), 200)
            pts = cv2.findNonZero((a > 127).astype(np.uint8))
            hull = cv2.contourArea(cv2.convexHull(pts))
            assert (a > 127).sum() < 0.8 * hull, (spec.kind, t)
        assert len(outline(spec, 0.0)) >= 1


# --------------------------------------------------------------------------- cylinder


@pytest.mark.parametrize("direction", [1, -1])
def test_cylinder_matches_frames_through_true_coordinates(pano, direction):
    cfg = SweepConfig(
        pan_deg=30, overlap_deg=0, noise_sigma=0.0, seed=2, pan_direction=direction, **SMALL
    )
    sw = render_sweep(pano, cfg)
    geo = cylinder_geometry(sw.truth)
    assert geo.width == round(2 * math.pi * 192.0) and geo.height % 2 == 0
    cyl = render_cylinder(pano, geo.focal_px, geo.height, geo.horizon_row, geo.width, geo.yaw0_deg)
    assert cyl.shape == (geo.height, geo.width, 3) and cyl.dtype == np.uint8
    ys, xs = np.mgrid[0:144, 0:192]
    xy = np.column_stack([xs.ravel(), ys.ravel()]).astype(float)
    for t in (0, 9, len(sw) - 1):
        c = true_cylinder_coords(sw.truth, t, xy, geo)
        assert c[:, 1].min() >= 0 and c[:, 1].max() <= geo.height - 1  # every frame fits
        mx = c[:, 0].reshape(144, 192).astype(np.float32)
        my = c[:, 1].reshape(144, 192).astype(np.float32)
        back = cv2.remap(cyl, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        assert psnr(back, sw.frame(t, noise=False).image) > 28.0
    # frame 0's optical axis is column 0 on the horizon (when the camera is level)
    flat = plan_sweep(SweepConfig(tilt_deg=0, roll_deg=0, pan_deg=30, overlap_deg=0, **SMALL))
    c = true_cylinder_coords(flat, 0, [[95.5, 71.5]], cylinder_geometry(flat))
    assert np.allclose(c, [[0.0, cylinder_geometry(flat).horizon_row]], atol=1e-9)


def test_cylinder_coordinates_wrap_or_unwrap_past_the_full_turn():
    tr = plan_sweep(SweepConfig(seed=1, **SMALL))
    geo = cylinder_geometry(tr)
    centre = [[95.5, 71.5]]
    last = tr.n_frames - 1
    un = true_cylinder_coords(tr, last, centre, geo, wrap=False)[0, 0]
    wr = true_cylinder_coords(tr, last, centre, geo)[0, 0]
    expect = math.radians(tr.yaw_deg[last] - tr.yaw_deg[0]) * geo.width / (2 * math.pi)
    assert un > geo.width and math.isclose(wr, un - geo.width, abs_tol=1e-6)
    assert abs(un - expect) < 0.5 * 192 * math.radians(3.0)  # wobble moves it a little
    # a leftward pan runs through decreasing columns, below -width after the full turn
    left = plan_sweep(SweepConfig(seed=1, pan_direction=-1, **SMALL))
    geo = cylinder_geometry(left)
    un = true_cylinder_coords(left, last, centre, geo, wrap=False)[0, 0]
    wr = true_cylinder_coords(left, last, centre, geo)[0, 0]
    assert un < -geo.width and math.isclose(wr, un + 2 * geo.width, abs_tol=1e-6)
    expect = math.radians(left.yaw_deg[last] - left.yaw_deg[0]) * geo.width / (2 * math.pi)
    assert abs(un - expect) < 0.5 * 192 * math.radians(3.0)


# --------------------------------------------------------------------------- writing


@pytest.fixture(scope="module")
def written(tmp_path_factory, pano):
    out = tmp_path_factory.mktemp("synth") / "sweep"
    cfg = SweepConfig(
        pan_deg=36,
        overlap_deg=0,
        n_sprites=2,
        zoom_segments=((0.5, 1.5),),
        exposure_drift=0.12,
        zoom_ramp_frames=4,
        zoom_hold_frames=3,
        seed=11,
        **SMALL,
    )
    truth = write_sweep(pano, out, cfg)
    return out, cfg, truth


def test_written_sweep_layout_and_truth(written):
    out, cfg, truth = written
    n = truth.n_frames
    assert sorted(p.name for p in out.iterdir()) == [
        "cylinder.png",
        "frames",
        "masks",
        "sprite_ids",
        "sweep.mp4",
        "truth.json",
    ]
    assert len(list((out / "frames").glob("*.png"))) == n == len(list((out / "masks").glob("*")))
    assert truth.frame_path(n - 1).is_file() and truth.mask_path(0).is_file()
    doc = json.loads((out / "truth.json").read_text())
    assert doc["format"] == "dmpano-synth-truth" and doc["version"] == 1
    assert doc["panorama"] == "examplepano.jpg" and doc["masks"] == "masks/"
    assert set(doc["config"]) == set(cfg.to_dict()) and truth.config == cfg
    assert set(doc["frames"][0]) >= {
        "index", "yaw_deg", "pitch_deg", "roll_deg", "focal_px", "gain", "R", "to_prev",
        "sprite_ids_visible",
    }  # fmt: skip
    z = doc["zoom_segments"][0]
    assert z["peak_scale"] == 1.5 and z["first"] < z["hold"][0] <= z["hold"][1] < z["last"]
    plan = plan_sweep(cfg)
    assert np.array_equal(truth.to_prev, plan.to_prev) and np.array_equal(truth.R, plan.R)
    assert truth.to_prev.shape == (n, 3, 3) and truth.focal.shape == (n,)
    cyl = cv2.imread(str(truth.cylinder_path()))
    assert cyl.shape == (truth.cylinder.height, truth.cylinder.width, 3)
    assert truth.cylinder.yaw0_deg == truth.yaw_deg[0]
    # visibility agrees with the masks on disk
    for t in range(0, n, 5):
        ids = cv2.imread(str(truth.sprite_ids_path(t)), cv2.IMREAD_UNCHANGED)
        assert tuple(int(i) for i in np.unique(ids) if i) == truth.sprite_ids_visible[t]
    assert any(truth.sprite_ids_visible)
    # frames on disk are the rendered frames
    again = render_sweep(bundled_panorama(), cfg).frame(n // 2).image
    assert np.array_equal(cv2.imread(str(truth.frame_path(n // 2))), again)


def test_video_has_every_frame_and_is_lossless(written):
    out, _, truth = written
    cap = cv2.VideoCapture(str(out / "sweep.mp4"))
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    assert count == truth.n_frames
    assert truth.video["frames"] == truth.n_frames and truth.video["lossless"] is True
    assert video_psnr(out / "sweep.mp4", out / "frames")[0] == truth.n_frames


def test_mp4v_video_is_lossy_but_complete(tmp_path, pano):
    cfg = SweepConfig(pan_deg=12, overlap_deg=0, **SMALL)
    truth = write_sweep(pano, tmp_path / "s", cfg, video="mp4v", cylinder=False)
    assert truth.video["fourcc"] == "mp4v" and truth.video["frames"] == truth.n_frames
    assert 28.0 < truth.video["psnr_db"] < 60.0 and truth.video["lossless"] is False
    assert truth.cylinder is None and not (tmp_path / "s" / "cylinder.png").exists()


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="no ffmpeg on PATH (apt install ffmpeg)")
@pytest.mark.parametrize("bitrate", [None, "3.5M"])
def test_h264_video_round_trips_as_a_phone_writes_it(tmp_path, pano, bitrate):
    cfg = SweepConfig(pan_deg=14, overlap_deg=0, pan_direction=-1, **SMALL)
    truth = write_sweep(pano, tmp_path / "s", cfg, video="h264", bitrate=bitrate, cylinder=False)
    v = truth.video
    assert v["fourcc"] == "avc1" and v["pix_fmt"] == "yuv420p" and v["encoder"] == "libx264"
    assert v["frames"] == truth.n_frames == 9 and v["lossless"] is False
    assert 30.0 < v["min_psnr_db"] <= v["psnr_db"] < 60.0
    assert (v["bitrate"], v["crf"]) == ((None, 23) if bitrate is None else (3_500_000, None))
    cap = cv2.VideoCapture(str(tmp_path / "s" / "sweep.mp4"))
    try:
        assert cap.get(cv2.CAP_PROP_FOURCC) == cv2.VideoWriter_fourcc(*"h264")  # its codec
        ok, first = cap.read()
    finally:
        cap.release()
    assert ok and psnr(first, cv2.imread(str(truth.frame_path(0)))) > 30.0


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="no ffmpeg on PATH (apt install ffmpeg)")
def test_one_sweep_is_one_h264_video(tmp_path, pano):
    """A seed gives one video: with x264's threads, its rate control depends on their
    timing, and two encodes of this 201-frame turn differed in 118 frames (hard sweep 17's
    in 235 of 246), so a test on a lossy sweep saw another input on every run. (Shorter
    sweeps, 85 frames, came out the same either way.)"""
    cfg = SweepConfig(pan_deg=360, overlap_deg=0, wobble="drift", tilt_deg=6.0)  # 384 x 288
    decoded = []
    for k in range(2):
        write_sweep(pano, tmp_path / str(k), cfg, video="h264", bitrate="3.5M", cylinder=False)
        cap = cv2.VideoCapture(str(tmp_path / str(k) / "sweep.mp4"))
        frames = []
        try:
            ok, frame = cap.read()
            while ok:
                frames.append(frame)
                ok, frame = cap.read()
        finally:
            cap.release()
        decoded.append(np.stack(frames))
    assert len(decoded[0]) >= 180
    assert decoded[0].shape == decoded[1].shape
    differ = [i for i, (a, b) in enumerate(zip(*decoded, strict=True)) if not np.array_equal(a, b)]
    assert not differ, f"{len(differ)} of {len(decoded[0])} frames differ"


def test_h264_needs_ffmpeg_and_a_valid_bitrate(tmp_path, pano, monkeypatch):
    cfg = SweepConfig(pan_deg=4, overlap_deg=0, **SMALL)
    with pytest.raises(ParameterError, match="bitrate: expected None unless"):
        write_sweep(pano, tmp_path / "a", cfg, video="mp4v", bitrate="3M")
    for bad in ("fast", "-1M", "0", 5.0, "2G"):
        with pytest.raises(ParameterError, match="bitrate"):
            write_sweep(pano, tmp_path / "a", cfg, video="h264", bitrate=bad)
    assert parse_bitrate("3.5M") == 3_500_000 and parse_bitrate("800k") == 800_000
    assert parse_bitrate(2_000_000) == 2_000_000
    with pytest.raises(ParameterError, match="even frame sizes"):
        write_sweep(pano, tmp_path / "a", SweepConfig(width=97, height=72), video="h264")
    monkeypatch.setattr(synth_sweep, "FFMPEG", "dmpano-no-such-ffmpeg")
    with pytest.raises(OutputError, match="needs ffmpeg") as err:
        write_sweep(pano, tmp_path / "a", cfg, video="h264")
    assert "\n" not in str(err.value) and isinstance(err.value, DmpanoError)
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing left behind


def test_writing_is_atomic_and_refuses_existing_folders(tmp_path, pano):
    cfg = SweepConfig(pan_deg=4, overlap_deg=0, **SMALL)
    out = tmp_path / "s"
    write_sweep(pano, out, cfg, video="none", cylinder=False)
    stamp = (out / "truth.json").stat().st_mtime_ns
    with pytest.raises(OutputError, match="--force") as err:
        write_sweep(pano, out, cfg)
    assert "\n" not in str(err.value)
    assert (out / "truth.json").stat().st_mtime_ns == stamp
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError):
        write_sweep(pano, tmp_path / "file", cfg, force=True)

    def boom(done: int, total: int) -> None:
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_sweep(pano, tmp_path / "t", cfg, progress=boom, video="none")
    assert not (tmp_path / "t").exists()
    truth = write_sweep(pano, out, SweepConfig(pan_deg=6, overlap_deg=0, **SMALL), force=True)
    assert truth.n_frames == len(list((out / "frames").iterdir())) == 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "s"]  # no temporaries left


def test_load_truth_rejects_other_files(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_truth(tmp_path)
    (tmp_path / "truth.json").write_text('{"format": "other"}')
    with pytest.raises(InputError, match="format"):
        load_truth(tmp_path)
    (tmp_path / "truth.json").write_text("{")
    with pytest.raises(InputError, match="JSON"):
        load_truth(tmp_path / "truth.json")


# --------------------------------------------------------------------------- cli


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="dmpano")
    synth_cli.add_parser(parser.add_subparsers())
    return parser.parse_args(argv)


def test_cli_options_default_to_the_config():
    args = _parse(["synth", "bundled", "-o", "x"])
    assert synth_cli.config_from_args(args) == SweepConfig()
    args = _parse(
        ["synth", "bundled", "-o", "x", "--zoom", "0.3:2", "--zoom", "0.6:1.5", "--noise", "0",
         "--sprites", "3", "--focal", "300", "--drift", "0.1", "--seed", "4"]
    )  # fmt: skip
    cfg = synth_cli.config_from_args(args)
    assert cfg.zoom_segments == ((0.3, 2.0), (0.6, 1.5)) and cfg.n_sprites == 3
    assert cfg.noise_sigma == 0.0 and cfg.focal_px == 300.0 and cfg.seed == 4
    with pytest.raises(ParameterError, match=r"^--pan-speed"):
        synth_cli.config_from_args(_parse(["synth", "bundled", "-o", "x", "--pan-speed", "9"]))
    with pytest.raises(SystemExit):
        _parse(["synth", "bundled", "-o", "x", "--zoom", "half"])


def test_cli_drift_steps_direction_and_hard_options():
    base = ["synth", "bundled", "-o", "x"]
    args = _parse(
        [*base, "--wobble", "drift", "--tilt", "13", "--tilt-return", "-12", "--roll", "8.5",
         "--roll-return", "5", "--pan-steps", "0.5:4.5", "--max-pan-speed", "4.5",
         "--pan-speed", "1.5", "--direction", "left"]
    )  # fmt: skip
    cfg = synth_cli.config_from_args(args)
    assert (cfg.wobble, cfg.tilt_deg, cfg.tilt_return_deg) == ("drift", 13.0, -12.0)
    assert (cfg.roll_deg, cfg.roll_return_deg) == (8.5, 5.0)
    assert (cfg.pan_step_min_deg, cfg.pan_step_max_deg, cfg.pan_direction) == (0.5, 4.5, -1)
    assert synth_cli.config_from_args(_parse([*base, "--direction", "right"])) == SweepConfig()
    hard = synth_cli.config_from_args(_parse([*base, "--hard", "3"]))
    assert hard == hard_family(4)[3] and hard.pan_direction == -1
    moved = synth_cli.config_from_args(_parse([*base, "--hard", "3", "--seed", "9"]))
    assert moved.seed == 9 and moved.tilt_deg == hard.tilt_deg
    with pytest.raises(ParameterError, match=r"^--pan-steps: expected"):
        synth_cli.config_from_args(_parse([*base, "--pan-steps", "0.5:4.5"]))
    with pytest.raises(ParameterError, match=r"^--tilt-return: expected None unless"):
        synth_cli.config_from_args(_parse([*base, "--tilt-return", "1"]))
    with pytest.raises(ParameterError, match=r"^--hard"):
        synth_cli.config_from_args(_parse([*base, "--hard", "-1"]))
    for bad in (["--pan-steps", "4"], ["--direction", "up"], ["--wobble", "walk"]):
        with pytest.raises(SystemExit):
            _parse([*base, *bad])
    with pytest.raises(ParameterError, match=r"^--bitrate"):
        synth_cli.run(_parse([*base, "--bitrate", "3M"]))


def test_cli_run_writes_a_sweep(tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["synth", "bundled", "-o", str(out), "--width", "96", "--height", "72", "--focal",
            "96", "--pan", "5", "--overlap", "0", "--quiet", "--video", "mp4v"]  # fmt: skip
    assert synth_cli.run(_parse(argv)) == 0
    line = capsys.readouterr().out.strip()
    assert "\n" not in line and "frames 96x72" in line and "mp4v" in line
    assert load_truth(out).n_frames == 4
    with pytest.raises(OutputError, match="--force"):
        synth_cli.run(_parse(argv))
    assert synth_cli.run(_parse([*argv, "--force"])) == 0


def test_a_sprite_speed_sets_every_sprite_and_changes_nothing_else():
    free = plan_sweep(SweepConfig(n_sprites=3, seed=2))
    slow = plan_sweep(SweepConfig(n_sprites=3, seed=2, sprite_speed_deg=0.2))
    assert [s.speed_deg_per_frame for s in slow.sprites] == [0.2, -0.2, 0.2]
    assert all(0.2 <= abs(s.speed_deg_per_frame) <= 0.6 for s in free.sprites)
    for a, b in zip(free.sprites, slow.sprites, strict=True):  # the other draws stay
        assert (a.height_deg, a.colour_a, a.texture_seed) == (
            b.height_deg,
            b.colour_a,
            b.texture_seed,
        )
    assert np.array_equal(free.R, slow.R)
    with pytest.raises(ParameterError, match="sprite_speed_deg"):
        SweepConfig(sprite_speed_deg=-1.0)


def test_a_4k_cameras_cylinder_renders_in_runs():
    """The true cylinder of a 3840-px camera, supersampled, is 48 000 columns: more than
    OpenCV's remap takes at once (it raised). Rendered in runs of columns, it equals the
    one-piece render wherever that one fits."""
    from dmpano.synth import cylinder as cyl

    wide = cyl.render_cylinder(bundled_panorama(), 3840.0, 8, supersample=2)
    assert wide.shape == (8, cyl.cylinder_width(3840.0), 3)
    assert wide.std() > 5  # real content, not a blank fill
    one = cyl.render_cylinder(bundled_panorama(), 800.0, 40, supersample=2)
    default = cyl._RUN_COLUMNS
    try:
        cyl._RUN_COLUMNS = 1000  # five runs for this 5027-column cylinder
        again = cyl.render_cylinder(bundled_panorama(), 800.0, 40, supersample=2)
    finally:
        cyl._RUN_COLUMNS = default
    assert np.array_equal(again, one)
