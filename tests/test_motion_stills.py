"""Stills taken while turning (issue 12): pairs 20-24° apart (about half a frame of
overlap) registered from the wide-baseline start, at small and large frame sizes, against
the exact truth of frames rendered from real panoramas; full turns of stills that build
and close."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from dmpano.geometry import apply_homography, central_band_points
from dmpano.motion import MotionConfig, estimate_motion
from dmpano.motion.score import band_errors
from dmpano.synth import Equirect, Sweep, SweepConfig, bundled_panorama

from conftest import ROOT, shared_path

#: (panorama, width, height, focal, degrees between stills, stills used); a full turn
#: plus 30° is 17-20 stills. 384x288 at f = 384 spans 53°: 24° leaves 55 % overlap;
#: the portrait 480x640 at f = 540 (the issue's phone stills) spans 48°: 20° leaves 58 %
CASES = {
    "examplepano-384": ("bundled", 384, 288, 384.0, 24.0, None),
    "puydesancy-portrait": ("puydesancy.jpg", 480, 640, 540.0, 20.0, None),
    "examplepano-1536": ("bundled", 1536, 1152, 1536.0, 24.0, 8),
}


def stills_config(width, height, focal, step, seed=1) -> SweepConfig:
    """A hand-held turn of stills ``step`` degrees apart (wobble up to 1.5°, noise 2)."""
    return SweepConfig(
        width=width,
        height=height,
        focal_px=focal,
        pan_deg=360.0,
        overlap_deg=30.0,
        pan_speed_deg=step,
        max_pan_deg_per_frame=1.2 * step,
        pan_speed_variation=0.1,
        tilt_deg=1.5,
        roll_deg=1.5,
        noise_sigma=2.0,
        seed=seed,
        supersample=2 if width <= 2048 else 1,
    )


def _panorama(name: str) -> Path:
    return bundled_panorama() if name == "bundled" else shared_path("panoramas", name)


@pytest.fixture(scope="module")
def rendered():
    """``get(case) -> (frames, truth)``, rendered once per module."""
    made: dict = {}

    def get(case: str):
        if case not in made:
            pano, w, h, f, step, n = CASES[case]
            sweep = Sweep(Equirect.load(_panorama(pano)), stills_config(w, h, f, step))
            n = len(sweep) if n is None else n
            made[case] = ([sweep.frame(t).image for t in range(n)], sweep.truth)
        return made[case]

    return get


def similarity_floor(true_to_prev: np.ndarray, width: int, height: int) -> np.ndarray:
    """Per pair, the band error of the best similarity (least squares on the band's
    points) to the true homography: what a similarity cannot follow of a 20° step (the
    keystone across the band), the least error the paper's motion model can reach."""
    pts = central_band_points(width, height)
    out = np.empty(len(true_to_prev) - 1)
    x, y = pts[:, 0], pts[:, 1]
    one, zero = np.ones_like(x), np.zeros_like(x)
    a = np.concatenate([np.column_stack([x, y, one, zero]), np.column_stack([y, -x, zero, one])])
    for t in range(1, len(true_to_prev)):
        q = apply_homography(true_to_prev[t], pts)
        sol = np.linalg.lstsq(a, np.concatenate([q[:, 0], q[:, 1]]), rcond=None)[0]
        d = a @ sol - np.concatenate([q[:, 0], q[:, 1]])
        out[t - 1] = np.hypot(d[: len(x)], d[len(x) :]).mean()
    return out


@pytest.mark.parametrize("case", list(CASES))
def test_stills_register_near_the_similarity_floor(rendered, case):
    """Every pair registers, each within 0.002 frame widths of the best a similarity can
    do, 0.0006 on average (measured: 384 px 0.91 px against a floor of 0.80; 1536 px,
    matched at 1280, 3.5 px against 3.25)."""
    frames, truth = rendered(case)
    w, h = truth.width, truth.height
    motions = list(estimate_motion(frames, MotionConfig()))
    assert all(m.result.ok for m in motions[1:]), [m.result.reason for m in motions[1:]]
    est = np.array([m.result.to_prev for m in motions])
    err = band_errors(est, truth.to_prev[: len(est)], w, h)
    floor = similarity_floor(truth.to_prev[: len(est)], w, h)
    excess = err - floor
    print(
        f"{case}: band error mean {err.mean():.2f} px (floor {floor.mean():.2f}), "
        f"worst excess {excess.max():.2f} px"
    )
    assert excess.max() <= 2e-3 * w, (err.round(2), floor.round(2))
    assert excess.mean() <= 0.6e-3 * w, (err.round(2), floor.round(2))
    side = max(motions[1].frame.grey.shape)
    k = math.ceil(max(w, h) / MotionConfig().work_max_side)  # shrunk by a whole factor
    assert side == max(w, h) // k  # the working resolution


def test_without_the_wide_start_the_stills_do_not_register(rendered):
    """The paper's start from no motion cannot reach a 24° step: the pairs fail (so the
    test above tests the wide-baseline start), each with its reason."""
    frames, _ = rendered("examplepano-384")
    motions = list(estimate_motion(frames[:4], MotionConfig(wide_init=False)))
    failed = [m.result for m in motions[1:] if not m.result.ok]
    assert failed, "the block matching alone registered 24° steps"
    assert all(r.status.value == "no_overlap" and r.reason for r in failed)
    assert MotionConfig.paper().wide_init is False


def test_a_pair_without_overlap_says_so(rendered):
    """Stills 70° apart share nothing: no_overlap with what each start found."""
    frames, _ = rendered("examplepano-384")
    motions = list(estimate_motion([frames[0], frames[3]], MotionConfig()))
    r = motions[1].result
    assert r.status.value == "no_overlap"
    assert "wide-baseline start" in r.reason and "ORB" in r.reason


def _write_stills(frames, folder: Path) -> Path:
    folder.mkdir(parents=True)
    for k, img in enumerate(frames):
        name = str(folder / f"IMG_{k + 1:04d}.jpg")
        assert cv2.imwrite(name, img, [cv2.IMWRITE_JPEG_QUALITY, 92])
    return folder


def _build(folder: Path, out: Path) -> dict:
    proc = subprocess.run(
        [sys.executable, "-m", "dmpano", "build", str(folder), "-o", str(out), "--quiet"],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
        env={"PYTHONPATH": str(ROOT / "src"), "PATH": "/usr/bin:/bin"},
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads((out / "manifest.json").read_text(encoding="utf-8"))


@pytest.mark.parametrize("case", ["examplepano-384", "puydesancy-portrait"])
def test_a_full_turn_of_stills_builds_and_closes(rendered, tmp_path, case):
    """``dmpano build FOLDER`` on a full turn of JPEG stills: every pair registered, the
    turn closes, and the focal length it measures is the truth's within 1 %."""
    frames, truth = rendered(case)
    m = _build(_write_stills(frames, tmp_path / "stills"), tmp_path / "bundle")
    assert len(m["frames"]) == len(frames)
    assert all(f["status"] == "ok" for f in m["frames"][1:]), [f["reason"] for f in m["frames"]]
    pano = m["panorama"]
    assert pano["wraps"] is True, pano["focal_source"]
    assert abs(pano["focal_px"] / truth.focal[0] - 1) < 0.01, pano["focal_px"]


@pytest.mark.slow
def test_a_full_turn_of_6000px_stills_builds_within_2_gb(tmp_path):
    """18 stills of 6000x4000, 24° apart: read at 1600x1067 for the build (frame_max_side),
    registered at 800x533; every pair registers, the turn closes with the true focal
    length (in the build's pixels) within 1 %, and no stage peaks above 2 GB."""
    w, h = 6000, 4000
    sweep = Sweep(Equirect.load(bundled_panorama()), stills_config(w, h, 6000.0, 24.0))
    folder = tmp_path / "stills"
    folder.mkdir()
    for t in range(len(sweep)):
        cv2.imwrite(str(folder / f"IMG_{t:04d}.jpg"), sweep.frame(t).image)
    m = _build(folder, tmp_path / "bundle")
    src = m["source"]
    assert (src["width"], src["height"], src["decoded_width"]) == (1600, 1067, 6000)
    assert all(f["status"] == "ok" for f in m["frames"][1:]), [f["reason"] for f in m["frames"]]
    pano = m["panorama"]
    assert pano["wraps"] is True
    assert abs(pano["focal_px"] / (6000.0 * 1600 / w) - 1) < 0.01, pano["focal_px"]
    peaks = m["build"]["peak_rss_mb_per_stage"]
    assert max(peaks.values()) < 2048, peaks
