"""The frame stride (issue 14): a slow pan is registered every few frames, against exact
ground truth, and the manifest still gives every input frame a camera."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from dmpano.geometry import band_error
from dmpano.io import open_frames
from dmpano.mosaic.rotations import log_so3
from dmpano.motion import MotionConfig, estimate_motion
from dmpano.synth import SweepConfig, bundled_panorama, write_sweep
from dmpano.synth.camera import rotation_matrix
from dmpano.synth.truth import load_truth

# a slow hand-held pan: 0.5° a frame at f = 384 (3.4 px, under a hundredth of the width)
SLOW = dict(
    width=384,
    height=288,
    focal_px=384.0,
    pan_deg=45.0,
    overlap_deg=0.0,
    pan_speed_deg=0.5,
    pan_speed_variation=0.2,
    tilt_deg=1.5,
    roll_deg=1.5,
    noise_sigma=2.0,
    seed=7,
)


@pytest.fixture(scope="module")
def slow_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("slow") / "sweep"
    write_sweep(bundled_panorama(), out, SweepConfig(**SLOW))
    return out


def _truth_motion(truth, a: int, b: int) -> np.ndarray:
    """Frame b pixel -> frame a pixel (a < b), the truth's pairs chained."""
    m = np.eye(3)
    for t in range(a + 1, b + 1):
        m = m @ truth.to_prev[t]
    return m


def test_a_slow_pan_registers_every_few_frames_as_exactly_as_every_frame(slow_sweep):
    truth = load_truth(slow_sweep)
    n = truth.n_frames
    motions = list(estimate_motion(open_frames(slow_sweep / "sweep.mp4")))
    idx = [m.index for m in motions]
    # every input frame once: registered, or skipped between two registered ones
    seen = sorted(idx + [i for m in motions for i in m.skipped])
    assert seen == list(range(n))
    for a, m in zip(idx, motions[1:], strict=False):
        assert m.skipped == tuple(range(a + 1, m.index))
    assert idx[-1] == n - 1  # the last frame is always registered
    gaps = np.diff(idx)
    assert len(motions) < 0.5 * n and gaps.max() <= MotionConfig().max_stride
    assert all(m.result.ok for m in motions[1:])
    errs = [
        band_error(m.result.to_prev, _truth_motion(truth, a, m.index), truth.width, truth.height)
        for a, m in zip(idx, motions[1:], strict=False)
    ]
    # the same accuracy as registering every frame (tests/test_motion_sweeps.py: mean
    # under 0.1 px there), though each pair moves several times as far
    assert np.mean(errs) < 0.1 and max(errs) < 0.3
    every = list(estimate_motion(open_frames(slow_sweep / "sweep.mp4"), MotionConfig.paper()))
    assert [m.index for m in every] == list(range(n))  # the paper's method: every frame


def test_a_pair_over_a_gap_that_fails_registers_its_frames_one_by_one(slow_sweep):
    frames = [f.image for f in open_frames(slow_sweep / "sweep.mp4")]
    blank = list(range(40, 52))  # flat grey: no pair with them can register
    for t in blank:
        frames[t] = np.full_like(frames[t], 128)
    motions = list(estimate_motion(frames))
    idx = [m.index for m in motions]
    k = next(k for k, i in enumerate(idx) if i >= blank[0])
    first_bad = motions[k]
    assert not first_bad.result.ok and first_bad.result.status.value == "low_texture"
    # the gap before it was registered frame by frame once the pair across it failed
    assert idx[k - 1] == idx[k] - 1 and not first_bad.skipped
    # the frames after the blank ones are registered again (the gap grows back)
    assert idx[-1] == len(frames) - 1
    assert sorted(idx + [i for m in motions for i in m.skipped]) == list(range(len(frames)))


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(float(np.linalg.norm(log_so3((a.T @ b)[None])[0])))


def test_the_manifest_gives_every_frame_a_camera(slow_sweep, tmp_path):
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "dmpano", "build", slow_sweep / "sweep.mp4", "-o", out]
    proc = subprocess.run([*map(str, cmd), "--no-objects", "--quiet"], capture_output=True)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "manifest.json").read_text())
    truth = load_truth(slow_sweep)
    frames = doc["frames"]
    assert [f["index"] for f in frames] == list(range(truth.n_frames))
    inter = [t for t, f in enumerate(frames) if f["status"] == "interpolated"]
    assert len(inter) > 0.5 * len(frames)
    assert not any(frames[t]["in_panorama"] for t in inter)
    # world <- camera rotations of the truth (the manifest's are another world's: compare
    # each interpolated frame with the registered frame before it)
    r = [
        rotation_matrix(*np.radians(a))
        for a in zip(truth.yaw_deg, truth.pitch_deg, truth.roll_deg, strict=True)
    ]
    w_true = [r[0] @ x.T for x in r]
    for t in inter:
        a = max(s for s in range(t) if frames[s]["status"] != "interpolated")
        est = np.asarray(frames[a]["rotation"]).T @ np.asarray(frames[t]["rotation"])
        assert _angle_deg(est, w_true[a].T @ w_true[t]) < 0.3, t
    # the chain of to_prev still multiplies out to each registered pair's motion
    for t, f in enumerate(frames):
        if "registered_to" in f:
            a = next(s for s in range(t) if frames[s]["index"] == f["registered_to"])
            m = np.eye(3)
            for s in range(a + 1, t + 1):
                m = m @ np.asarray(frames[s]["to_prev"])
            assert np.allclose(m / m[2, 2], f["to_registered"], atol=1e-6)
    # the report counts registered pairs, and finds no failure among the interpolated
    report = (out / "report.html").read_text()
    assert "pairs failed" not in report
    assert f"{len(frames) - len(inter)} registered" in report


@pytest.mark.slow
def test_walkers_on_a_slow_pan_are_found_as_well_with_the_stride(tmp_path):
    """Two walkers on a slow pan (0.5° a frame, H.264): on the frames the stride registers
    (its neighbours 2-3 input frames apart) the objects stage finds them as well as when
    every frame is registered (pixel F over those same frames, against the true masks),
    each walker one track, and nothing where no walker is."""
    from dataclasses import replace

    from dmpano.dynamic.score import sweep_scores
    from dmpano.pipeline import BuildConfig, run_pipeline

    d = tmp_path / "walkers"
    cfg = SweepConfig(**{**SLOW, "pan_deg": 60.0, "n_sprites": 2, "seed": 1})
    write_sweep(bundled_panorama(), d, cfg, video="h264")
    n = load_truth(d).n_frames
    built = {}
    for stride in (0.0, MotionConfig().stride_frac):
        build_cfg = BuildConfig()
        build_cfg = replace(build_cfg, motion=replace(build_cfg.motion, stride_frac=stride))
        res = run_pipeline(open_frames(d / "sweep.mp4"), build_cfg)
        built[stride] = (res, {m.index: p for p, m in enumerate(res.motions)})
    strided, pos = built[MotionConfig().stride_frac]
    assert len(pos) < 0.7 * n  # the stride skipped frames
    assert len(strided.objects.tracks) == 2
    frames = sorted(pos)  # score both builds on the frames the strided one registered
    masks = tmp_path / "masks"
    masks.mkdir()
    for k, t in enumerate(frames):
        if (d / "masks" / f"{t:05d}.png").is_file():
            (masks / f"{k:05d}.png").symlink_to(d / "masks" / f"{t:05d}.png")
    scores = {}
    for stride, (res, where) in built.items():
        scores[stride] = sweep_scores(
            masks, lambda k, r=res, w=where: r.objects.mask(w[frames[k]]), len(frames), (288, 384)
        )
    (f0, iou0, _), (f1, iou1, flagged) = scores[0.0], scores[MotionConfig().stride_frac]
    print(f"every frame: F {f0:.3f} IoU {iou0:.3f}; strided: F {f1:.3f} IoU {iou1:.3f}")
    assert f1 >= f0 - 0.02 and iou1 >= iou0 - 0.02
    assert f1 > 0.7 and flagged < 1e-3
