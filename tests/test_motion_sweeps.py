"""Registration accuracy against exact ground truth: sweeps rendered from real panoramas with
a true pinhole camera, read back from their mp4, registered with estimated motion."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dmpano.geometry import band_error
from dmpano.io import open_frames
from dmpano.motion import MotionConfig, estimate_motion, register_pair
from dmpano.motion.pair import prepare
from dmpano.motion.score import score_motion
from dmpano.synth import SweepConfig, bundled_panorama, write_sweep
from dmpano.synth.truth import frame_of_closure, load_truth

from conftest import shared_path

# the registration issue's conditions: 384x288, f = 384, pans up to 2.5 deg a frame,
# tilt and roll wobble up to 1.5 deg, sensor noise sigma 2, a sprite up to 10 % of the frame
BASE = dict(width=384, height=288, focal_px=384.0, tilt_deg=1.5, roll_deg=1.5, noise_sigma=2.0)
SWEEPS = {
    "examplepano-sprite": ("bundled", dict(pan_speed_deg=2.0, n_sprites=1, seed=1)),
    "puydesancy-fast": ("puydesancy.jpg", dict(pan_speed_deg=2.2, seed=2)),
    "examplepano-drift": ("bundled", dict(pan_speed_deg=1.8, exposure_drift=0.12, seed=3)),
}


@pytest.fixture(scope="session")
def sweep_dir(tmp_path_factory):
    made = {}

    def get(name: str):
        if name not in made:
            pano, extra = SWEEPS[name]
            src = bundled_panorama() if pano == "bundled" else shared_path("panoramas", pano)
            out = tmp_path_factory.mktemp("sweeps") / name
            write_sweep(src, out, SweepConfig(**BASE, **extra))  # mp4 (lossless FFV1)
            lossy = out.parent / f"{name}-mp4v.mp4"  # the same frames as a user's lossy mp4
            _transcode(out / "frames", lossy)
            made[name] = out
        return made[name]

    return get


def _transcode(frames_dir, dst) -> None:
    """Encode a folder of frames to mp4v (MPEG-4 part 2, about 34.5 dB here)."""
    import cv2

    src = open_frames(frames_dir)
    w = cv2.VideoWriter(str(dst), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (src.width, src.height))
    for f in src:
        w.write(f.image)
    w.release()


def _estimate(path, config=MotionConfig()):
    return list(estimate_motion(open_frames(path), config))


def _score(d, video):
    truth = load_truth(d)
    motions = _estimate(video)
    assert len(motions) == truth.n_frames
    est = np.array([m.result.to_prev for m in motions])
    failed = sum(not m.result.ok for m in motions[1:])
    return score_motion(est, truth.to_prev, truth.width, truth.height, failed)


@pytest.mark.parametrize("name", list(SWEEPS))
def test_registration_on_lossy_mp4v(sweep_dir, name):
    """The same sweep through a lossy codec (mp4v, about 34.5 dB): compression costs about
    0.03 px of mean error, so the mean bound is looser; p95 and worst frame are the same."""
    d = sweep_dir(name)
    score = _score(d, d.parent / f"{name}-mp4v.mp4")
    print(f"{name} (mp4v): {score.summary()}")
    assert score.failed == 0
    assert score.mean <= 0.13, score.summary()
    assert score.p95 <= 0.3, score.summary()
    assert score.max <= 3.0, score.summary()


@pytest.mark.parametrize("name", list(SWEEPS))
def test_registration_meets_targets_from_mp4(sweep_dir, name):
    d = sweep_dir(name)
    truth = load_truth(d)
    motions = _estimate(d / "sweep.mp4")
    assert len(motions) == truth.n_frames
    assert truth.to_prev[1:, 0, 2].max() > 0  # the camera really pans
    est = np.array([m.result.to_prev for m in motions])
    failed = sum(not m.result.ok for m in motions[1:])
    score = score_motion(est, truth.to_prev, truth.width, truth.height, failed)
    assert failed == 0
    print(f"{name}: {score.summary()}")
    assert score.mean <= 0.1, score.summary()
    assert score.p95 <= 0.3, score.summary()
    assert score.max <= 3.0, score.summary()


def test_paper_baseline_is_worse_but_sound(sweep_dir):
    """The faithful method of the paper registers every pair to well under a pixel; dmpano's
    default must beat it (the improvements are measured, not assumed)."""
    d = sweep_dir("examplepano-sprite")
    truth = load_truth(d)
    frames = list(open_frames(d / "sweep.mp4", stop=60))
    paper = np.array([m.result.to_prev for m in estimate_motion(frames, MotionConfig.paper())])
    ours = np.array([m.result.to_prev for m in estimate_motion(frames, MotionConfig())])
    s_paper = score_motion(paper, truth.to_prev[:60], truth.width, truth.height)
    s_ours = score_motion(ours, truth.to_prev[:60], truth.width, truth.height)
    assert s_paper.mean < 0.6, s_paper.summary()
    assert s_ours.mean < 0.6 * s_paper.mean, (s_ours.summary(), s_paper.summary())


def test_inverse_and_composition_consistency(sweep_dir):
    d = sweep_dir("examplepano-sprite")
    truth = load_truth(d)
    frames = [prepare(f.image) for f in open_frames(d / "frames", start=40, stop=51)]
    w, h = truth.width, truth.height
    # each pair both ways (41 -> 40 and 40 -> 41, ...): the two directions weigh each block
    # by its own reference frame's texture, so they agree on average, not to the last
    # hundredth on every pair (ten pairs: mean 0.07 px, the worst 0.11)
    loops = [
        band_error(
            register_pair(frames[k], frames[k + 1]).to_prev
            @ register_pair(frames[k + 1], frames[k]).to_prev,
            np.eye(3),
            w,
            h,
        )
        for k in range(10)
    ]
    assert np.mean(loops) < 0.1 and max(loops) < 0.2, loops
    fwd = register_pair(frames[0], frames[1]).to_prev  # 41 -> 40
    step2 = register_pair(frames[1], frames[2]).to_prev  # 42 -> 41
    direct = register_pair(frames[0], frames[2]).to_prev  # 42 -> 40
    true2 = truth.to_prev[41] @ truth.to_prev[42]
    # the composed pair steps and the direct two-frame registration both land on the true
    # two-frame motion (the direct one spans twice the pan, so twice the keystone term a
    # similarity cannot follow: a looser bound)
    assert band_error(fwd @ step2, true2, w, h) < 0.2
    assert band_error(direct, true2, w, h) < 0.25


def test_true_chain_around_360_closes(sweep_dir):
    """Chaining the true to_prev from the frame whose yaw is one full turn past frame 0 back to
    frame 0 gives the rotation between the two views: the identity up to their pitch/roll."""
    truth = load_truth(sweep_dir("puydesancy-fast"))
    n = frame_of_closure(truth)
    assert n is not None and truth.yaw_deg[n] - truth.yaw_deg[0] - 360.0 < 2.5
    chain = np.eye(3)
    for t in range(n, 0, -1):
        chain = truth.to_prev[t] @ chain
    chain /= chain[2, 2]
    from dmpano.synth.camera import intrinsics, rotation_matrix

    k = intrinsics(truth.focal[0], truth.width, truth.height)
    r0 = rotation_matrix(*np.radians([truth.yaw_deg[0], truth.pitch_deg[0], truth.roll_deg[0]]))
    rn = rotation_matrix(*np.radians([truth.yaw_deg[n], truth.pitch_deg[n], truth.roll_deg[n]]))
    direct = k @ r0 @ rn.T @ np.linalg.inv(k)
    assert band_error(chain, direct / direct[2, 2], truth.width, truth.height) < 1e-6


def test_motion_json_matches_engine(sweep_dir, tmp_path):
    """`dmpano motion` writes one entry per input frame with the documented fields."""
    import subprocess
    import sys

    d = sweep_dir("examplepano-drift")
    out = tmp_path / "motion.json"
    subprocess.run(
        [sys.executable, "-m", "dmpano", "motion", str(d / "sweep.mp4"), "-o", str(out), "--quiet"],
        check=True,
    )
    doc = json.loads(out.read_text())
    truth = load_truth(d)
    assert [f["index"] for f in doc["frames"]] == list(range(truth.n_frames))
    first = doc["frames"][0]
    assert first["to_prev"] == np.eye(3).tolist() and first["status"] == "first"
    for f in doc["frames"][1:]:
        assert set(f) >= {"to_prev", "params", "confidence", "residual_sad", "corrected"}
        assert 0 < f["confidence"] <= 1 and f["residual_sad"] > 0
        m = np.array(f["to_prev"])
        assert band_error(m, truth.to_prev[f["index"]], truth.width, truth.height) < 3.0
        assert 0.9 < f["params"]["s"] < 1.1
