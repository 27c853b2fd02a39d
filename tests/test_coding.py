"""Very low bit-rate coding (``dmpano encode`` / ``dmpano decode``): the container's checks,
and a synthetic sweep with two walkers coded and rebuilt against its source frames."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cli_helpers import assert_one_error_line
from dmpano.bundle import Bundle
from dmpano.coding.codec import (
    encode,
    encode_file,
    fill_uncovered_rows,
    frames,
    read_stream,
    render,
)
from dmpano.coding.container import Section, pack, unpack
from dmpano.coding.quality import score_frames
from dmpano.errors import InputError
from dmpano.io import open_frames
from dmpano.pipeline import build
from dmpano.synth import SweepConfig, bundled_panorama, write_sweep
from dmpano.synth.truth import load_truth


def dmpano(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "dmpano", *args], capture_output=True, text=True, timeout=600
    )


# --- the container ------------------------------------------------------------------------


def test_sections_round_trip_and_damage_is_named(tmp_path):
    sections = [Section("header", "zlib-json", b"abc" * 50), Section("panorama", "avif", b"x")]
    data = pack(sections)
    got = unpack(data)
    assert [(s.name, s.codec, s.data) for s in got.values()] == [
        (s.name, s.codec, s.data) for s in sections
    ]
    with pytest.raises(InputError, match="truncated"):
        unpack(data[:-1], "clip.dmpv")
    bad = bytearray(data)
    bad[-60] ^= 0xFF  # inside the header section
    with pytest.raises(InputError, match="'header' is damaged"):
        unpack(bytes(bad), "clip.dmpv")
    with pytest.raises(InputError, match=r"not a \.dmpv file"):
        unpack(b"RIFF" + data[4:], "clip.dmpv")
    newer = bytearray(data)
    newer[4] = 9
    with pytest.raises(InputError, match="version 9 is newer"):
        unpack(bytes(newer), "clip.dmpv")
    with pytest.raises(InputError, match="table of sections"):
        unpack(data[:14], "clip.dmpv")


def test_uncovered_rows_take_the_nearest_covered_pixel():
    pano = np.full((10, 4, 3), 100, np.uint8)
    pano[:3, 1] = 0  # the sweep never looked up there
    pano[8:, 2] = 0
    pano[5, 3] = 0  # a dark pixel inside: kept
    out = fill_uncovered_rows(pano)
    assert (out[:, :3] == 100).all() and out[5, 3].max() == 0


# --- a sweep coded and rebuilt ------------------------------------------------------------


@pytest.fixture(scope="module")
def coded(tmp_path_factory):
    work = tmp_path_factory.mktemp("coding")
    cfg = SweepConfig(width=192, height=144, focal_px=192.0, pan_speed_deg=2.5, n_sprites=2, seed=3)
    write_sweep(bundled_panorama(), work / "sweep", cfg)
    bundle = build(work / "sweep" / "sweep.mp4", work / "bundle")
    clip = work / "clip.dmpv"
    sections = encode_file(bundle, clip, quality=60)
    return work, bundle, clip, sections


def test_the_rebuilt_video_is_the_source_at_a_fraction_of_its_bytes(coded):
    work, bundle, clip, sections = coded
    stream = read_stream(clip)
    n = len(bundle.manifest["frames"])
    assert stream.frame_count == n and stream.size == (192, 144)
    assert {s.name for s in sections} >= {"header", "cameras", "panorama", "track1"}
    rebuilt = list(frames(stream))
    source = [f.image for f in open_frames(work / "sweep" / "sweep.mp4")]
    assert len(rebuilt) == len(source) == n
    psnr, ssim = score_frames(rebuilt, source)
    size = clip.stat().st_size
    raw = n * 192 * 144 * 3
    print(f"{size} bytes ({raw / size:.0f}:1 against raw), Y-PSNR {psnr:.2f} dB, SSIM {ssim:.3f}")
    # 31.2 dB / 0.92 and 182:1 when written (the median panorama as it was: 28.0 dB at
    # 274:1); a camera off by a pixel costs some 6 dB
    assert psnr > 29.5 and ssim > 0.88
    assert raw / size > 150
    # the cameras cost a few bytes a frame and come back as they were written
    cams = next(s for s in sections if s.name == "cameras")
    assert len(cams.data) < 12 * n
    for t in (0, n // 2, n - 1):
        want = np.array(bundle.manifest["frames"][t]["rotation"])
        cos = (np.trace(want.T @ stream.rotations[t]) - 1) / 2
        assert math.acos(min(1.0, cos)) < 1e-5


def test_the_walkers_are_pasted_where_they_were(coded):
    """Inside the true sprite masks the rebuilt frames match the source far better with
    the sprites laid over the background than with the background alone."""
    work, _, clip, _ = coded
    truth = load_truth(work / "sweep")
    stream = read_stream(clip)
    source = [f.image for f in open_frames(work / "sweep" / "sweep.mp4")]
    sprites: dict = {}
    for items in stream.tracks:
        for t, x0, y0, sprite in items:
            sprites.setdefault(t, []).append((x0, y0, sprite))
    assert sprites
    err_with, err_without, count = 0.0, 0.0, 0
    for t in sorted(sprites):
        mask = cv2.imread(str(truth.mask_path(t)), cv2.IMREAD_GRAYSCALE) > 0
        if mask.sum() < 30:
            continue
        src = source[t].astype(float)[mask]
        err_with += np.abs(render(stream, t, sprites).astype(float)[mask] - src).mean()
        err_without += np.abs(render(stream, t).astype(float)[mask] - src).mean()
        count += 1
    assert count >= 5
    assert err_with / count < 0.5 * err_without / count, (err_with / count, err_without / count)


def test_encode_and_decode_on_the_command_line(coded, tmp_path):
    _, bundle, _, _ = coded
    clip = tmp_path / "c.dmpv"
    proc = dmpano("encode", str(bundle.path), "-o", str(clip), "--report")
    assert proc.returncode == 0, proc.stderr
    assert "Y-PSNR" in proc.stdout and "panorama" in proc.stdout
    # the report's score is the decoded frames' against the source
    claimed = float(re.search(r"([0-9.]+) dB / ([0-9.]+)", proc.stdout).group(1))
    source = [f.image for f in open_frames(bundle.manifest["source"]["path"])]
    assert claimed == pytest.approx(score_frames(frames(read_stream(clip)), source)[0], abs=0.01)
    out = tmp_path / "out.mp4"
    proc = dmpano("decode", str(clip), "-o", str(out), "-q")
    assert proc.returncode == 0 and proc.stdout == "", proc.stderr
    got = [f.image for f in open_frames(out)]
    assert len(got) == len(bundle.manifest["frames"]) and got[0].shape == (144, 192, 3)
    folder = tmp_path / "frames"
    proc = dmpano("decode", str(clip), "-o", str(folder), "--frames", "3:7")
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in folder.iterdir()) == [f"{t:05d}.png" for t in range(3, 7)]
    assert not [p for p in tmp_path.iterdir() if "tmp" in p.name]  # nothing half-written


def test_a_bundle_without_its_source_is_coded_with_refine_0(coded, tmp_path):
    """The fit reads the source video: without it, one line naming the fix (``--refine
    0``) and no file; with ``--refine 0`` the bundle's median is coded."""
    import json
    import shutil

    _, bundle, _, _ = coded
    moved = tmp_path / "bundle"
    shutil.copytree(bundle.path, moved)
    manifest = json.loads((moved / "manifest.json").read_text())
    manifest["source"]["path"] = str(tmp_path / "gone.mp4")
    (moved / "manifest.json").write_text(json.dumps(manifest))
    clip = tmp_path / "c.dmpv"
    proc = dmpano("encode", str(moved), "-o", str(clip))
    assert_one_error_line(proc, "--refine 0")
    assert not clip.exists()
    proc = dmpano("encode", str(moved), "-o", str(clip), "--refine", "0", "-q")
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    assert read_stream(clip).panorama.shape[:2] == bundle.panorama_image().shape[:2]


@pytest.mark.parametrize(
    ("damage", "fragment"),
    [
        (lambda b: b[: len(b) // 2], "truncated"),
        (lambda b: b[:40] + bytes([b[40] ^ 0xFF]) + b[41:], "damaged"),
        (lambda b: b"", "not a .dmpv file"),
    ],
)
def test_a_damaged_file_gives_one_line(coded, tmp_path, damage, fragment):
    _, _, clip, _ = coded
    bad = tmp_path / "bad.dmpv"
    bad.write_bytes(damage(clip.read_bytes()))
    proc = dmpano("decode", str(bad), "-o", str(tmp_path / "x.mp4"))
    assert_one_error_line(proc, fragment)
    assert not (tmp_path / "x.mp4").exists()


def test_a_bundle_on_the_conic_mosaic_is_refused_with_the_fix(coded):
    _, bundle, _, _ = coded

    cone = SimpleNamespace(
        path=bundle.path,
        manifest={
            **bundle.manifest,
            "panorama": {**bundle.manifest["panorama"], "projection": {"kind": "cone"}},
        },
    )
    with pytest.raises(InputError, match="without --rectify cone"):
        encode(cone)


def test_the_rebuilt_frames_follow_the_cameras(coded):
    """Frame by frame the rebuilt background sits on the source (no drift along the turn):
    the phase correlation between them is under a pixel."""
    work, bundle, clip, _ = coded
    stream = read_stream(clip)
    source = [f.image for f in open_frames(work / "sweep" / "sweep.mp4")]
    n = stream.frame_count
    for t in np.linspace(0, n - 1, 6).round().astype(int):
        a = cv2.cvtColor(render(stream, t), cv2.COLOR_BGR2GRAY).astype(np.float32)
        b = cv2.cvtColor(source[t], cv2.COLOR_BGR2GRAY).astype(np.float32)
        (dx, dy), _ = cv2.phaseCorrelate(b, a)
        assert math.hypot(dx, dy) < 1.0, (t, dx, dy)
    assert Bundle.open(bundle.path).manifest["frames"][0]["exposure"] == pytest.approx(1.0)


def test_quality_is_checked(coded, tmp_path):
    _, bundle, _, _ = coded
    from dmpano.errors import ParameterError

    with pytest.raises(ParameterError, match="quality"):
        encode(bundle, quality=0)
    assert not list(Path(tmp_path).iterdir())


# --- the Bjøntegaard delta ----------------------------------------------------------------


def test_bd_rate_of_curves_a_known_ratio_apart():
    """Two curves whose rates differ by a constant factor at every PSNR: the BD-rate is that
    factor minus 1 exactly; swapped, its inverse; curves without a shared range: NaN."""
    from dmpano.coding.bdrate import bd_rate

    psnr = np.array([30.0, 33.0, 36.0, 39.0])
    rate = np.array([100.0, 180.0, 330.0, 610.0])
    assert bd_rate(rate, psnr, 0.8 * rate, psnr) == pytest.approx(-0.2, abs=1e-12)
    assert bd_rate(0.8 * rate, psnr, rate, psnr) == pytest.approx(0.25, abs=1e-12)
    # the test codec's points sit elsewhere on the same curve: the shared range decides
    q2 = np.array([31.0, 34.5, 37.0])
    r2 = 0.5 * np.exp(np.interp(q2, psnr, np.log(rate)))
    assert bd_rate(rate, psnr, r2, q2) == pytest.approx(-0.5, abs=0.02)
    assert math.isnan(bd_rate(rate, psnr, rate, psnr + 20))


def test_bd_rate_of_a_published_example():
    """The example of the ``bjontegaard`` package (FAU-LMS, PyPI 1.3.0: x265 at four
    presets), whose PCHIP variant matches the JCT-VC common-test-conditions sheet: that
    package gives -4.417485350589045 % for it (run here, in a throwaway venv)."""
    from dmpano.coding.bdrate import bd_rate

    rate_anchor = [9487.76, 4593.60, 2486.44, 1358.24]
    psnr_anchor = [40.037, 38.615, 36.845, 34.851]
    rate_test = [9787.80, 4469.00, 2451.52, 1356.24]
    psnr_test = [40.121, 38.651, 36.970, 34.987]
    got = 100 * bd_rate(rate_anchor, psnr_anchor, rate_test, psnr_test)
    assert got == pytest.approx(-4.417485350589045, abs=1e-9)


def test_the_residual_layer_brings_the_frames_closer_to_the_source(coded, tmp_path):
    """With the residual layer (what the prediction misses, coded by x265) the rebuilt
    frames are nearer the source, by more the lower its CRF; decoding a range gives those
    frames of the whole."""
    work, bundle, clip, _ = coded
    source = [f.image for f in open_frames(work / "sweep" / "sweep.mp4")]
    plain, _ = score_frames(frames(read_stream(clip)), source)
    scores = []
    for crf in (34, 22):
        out = tmp_path / f"r{crf}.dmpv"
        sections = encode_file(bundle, out, quality=60, residual=crf)
        assert sections[-1].name == "residual"
        stream = read_stream(out)
        scores.append(score_frames(frames(stream), source)[0])
        part = list(frames(stream, 5, 9))
        whole = list(frames(stream, 0, 9))
        assert len(part) == 4 and all((a == b).all() for a, b in zip(part, whole[5:], strict=True))
    print(f"without {plain:.2f} dB; residual CRF 34: {scores[0]:.2f}, CRF 22: {scores[1]:.2f}")
    # the gain follows what the prediction leaves: 31.2 -> 34.3 dB at CRF 22 when the
    # cameras were measured again on the frames' centre band, 33.7 -> 35.2 dB since they
    # are measured again over the whole overlap
    assert plain < scores[0] < scores[1] and scores[1] > plain + 1


# --- the coded panorama fitted to the frames ------------------------------------------------


def _turn_of_frames(n: int = 48, size: tuple[int, int] = (96, 72)):
    """A true panorama on a cylinder 1.5x finer than the frames, and ``n`` frames of a
    wobbling full turn sampled from it exactly as the decoder samples."""
    from scipy.spatial.transform import Rotation

    from dmpano.coding.refine import finer
    from dmpano.mosaic.rotations import CylinderProjection, PanoramaSampler, frame_map

    cyl = CylinderProjection(64.0, round(2 * math.pi * 64), 90, 45.0, 0.0, True)
    fine = finer(cyl, 1.5)
    eq = cv2.imread(str(bundled_panorama()))
    mid = eq.shape[0] // 2
    truth = cv2.resize(
        eq[mid - 220 : mid + 220], (fine.width, fine.height), interpolation=cv2.INTER_AREA
    )
    rng = np.random.default_rng(1)
    yaw = np.linspace(0, 2 * np.pi, n, endpoint=False)
    wobble = np.column_stack([yaw, rng.uniform(-0.05, 0.05, n), rng.uniform(-0.03, 0.03, n)])
    rots = Rotation.from_euler("yxz", wobble).as_matrix()
    sampler = PanoramaSampler(truth.astype(np.float32), fine)
    w, h = size
    frames_ = [
        np.clip(sampler.sample(*frame_map(fine, r, 64.0, w, h)) + 0.5, 0, 255).astype(np.uint8)
        for r in rots
    ]
    return cyl, fine, truth, rots, frames_


def _psnr_through(pano, cyl, rots, frames_) -> float:
    from dmpano.mosaic.rotations import PanoramaSampler, frame_map

    h, w = frames_[0].shape[:2]
    s = PanoramaSampler(pano.astype(np.float32), cyl)
    err = np.mean(
        [
            np.mean((s.sample(*frame_map(cyl, r, 64.0, w, h)) - f) ** 2)
            for r, f in zip(rots, frames_, strict=True)
        ]
    )
    return 10 * math.log10(255**2 / err)


def test_the_fit_rebuilds_the_frames_a_panorama_was_sampled_into():
    """Frames sampled from a known panorama on the finer cylinder: from a blurred coarse
    start (what a median gives) the fit converges on panoramas that rebuild the frames
    almost exactly, and that lie nearer the true panorama than the start."""
    from dmpano.coding.config import RefineConfig
    from dmpano.coding.refine import Cameras, fit_panorama, resample

    cyl, fine, truth, rots, frames_ = _turn_of_frames()
    start = cv2.resize(truth, (cyl.width, cyl.height), interpolation=cv2.INTER_AREA)
    start = cv2.GaussianBlur(start, (0, 0), 0.8)
    cams = Cameras(rots, np.full(len(rots), 64.0), np.ones(len(rots)), (96, 72))
    before = _psnr_through(start, cyl, rots, frames_)
    got, on = fit_panorama(start, cyl, cams, lambda: iter(frames_), RefineConfig(iterations=8))
    assert (on.width, on.height, on.focal) == (fine.width, fine.height, fine.focal)
    after = _psnr_through(got, on, rots, frames_)
    # 28.2 -> 47.3 dB when written (52.0 after 16 passes)
    assert before < 30 and after > 44, (before, after)
    rows = slice(30, fine.height - 30)  # the rows every frame sees
    far = lambda p: np.abs(p[rows].astype(float) - truth[rows]).mean()  # noqa: E731
    assert far(got) < 0.8 * far(resample(start, cyl, fine)), (
        far(got),
        far(resample(start, cyl, fine)),
    )


@given(st.integers(-500, 500), st.integers(1, 400), st.integers(50, 300), st.booleans())
@settings(max_examples=200, deadline=None)
def test_column_runs_tile_a_footprint_across_the_seam(x0, length, width, wraps):
    from dmpano.coding.refine import _column_runs

    runs = _column_runs(x0, x0 + length, width, wraps)
    cols = np.concatenate([np.arange(c, c + n) for c, _, n in runs] or [np.zeros(0, int)])
    offs = np.concatenate([np.arange(o, o + n) for _, o, n in runs] or [np.zeros(0, int)])
    want = np.arange(x0, x0 + length)
    if wraps:  # every column, taken modulo the width
        assert (cols == want % width).all() and (offs == np.arange(length)).all()
    else:  # the columns inside the panorama
        inside = (want >= 0) & (want < width)
        assert (cols == want[inside]).all() and (offs == np.flatnonzero(inside)).all()
    assert all(c >= 0 and c + n <= width for c, _, n in runs)


def test_a_finer_cylinder_sees_the_same_directions():
    from dmpano.coding.refine import finer
    from dmpano.mosaic.rotations import CylinderProjection

    for wraps in (True, False):
        cyl = CylinderProjection(100.0, 628 if wraps else 300, 120, 55.5, 0.3, wraps)
        fine = finer(cyl, 1.5)
        xy = np.array([[0.0, 0.0], [10.0, 7.0], [cyl.width - 1.0, cyl.height - 1.0]])
        assert np.allclose(fine.dirs(1.5 * xy), cyl.dirs(xy))
        assert fine.height == math.floor((cyl.height - 1) * 1.5) + 1
        if wraps:
            assert fine.width == round(2 * math.pi * 150.0)


def test_the_fit_beats_the_median_on_the_walkers(coded):
    """The coded sweep (fitted, the default, quality 60) against the same bundle coded with
    its median as it is at a quality that spends more bytes: the fit's frames are still
    nearer the source."""
    from dmpano.coding.config import RefineConfig

    work, bundle, clip, _ = coded
    source = [f.image for f in open_frames(work / "sweep" / "sweep.mp4")]
    median = work / "median.dmpv"
    encode_file(bundle, median, quality=85, refine=RefineConfig(scale=1.0, iterations=0))
    fitted, _ = score_frames(frames(read_stream(clip)), source)
    plain, _ = score_frames(frames(read_stream(median)), source)
    sizes = clip.stat().st_size, median.stat().st_size
    print(f"median {plain:.2f} dB at {sizes[1]} B, fitted {fitted:.2f} dB at {sizes[0]} B")
    assert sizes[0] < sizes[1] and fitted > plain + 1.5, (plain, fitted, sizes)


def test_a_version_1_file_is_still_read(coded):
    """Version 1 had no cylinder focal (the panorama at the cameras' scale): such a file
    decodes as it did."""
    import json
    import struct
    import zlib

    from dmpano.coding.codec import stream_of
    from dmpano.coding.config import RefineConfig

    _, bundle, _, _ = coded
    sections = encode(bundle, 60, RefineConfig(scale=1.0, iterations=0))
    head = json.loads(zlib.decompress(sections[0].data))
    assert head["cylinder"].pop("focal_px") == head["focal_px"]
    old = [Section("header", "zlib-json", zlib.compress(json.dumps(head).encode())), *sections[1:]]
    data = bytearray(pack(old))
    struct.pack_into("<H", data, 4, 1)
    a, b = stream_of(bytes(data)), stream_of(pack(sections))
    assert (render(a, 5) == render(b, 5)).all()
