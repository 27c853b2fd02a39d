"""Very low bit-rate coding (``dmpano encode`` / ``dmpano decode``): the container's checks,
and a synthetic sweep with two walkers coded and rebuilt against its source frames."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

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
    # 28.0 dB / 0.85 and 274:1 when written; a camera off by a pixel costs some 6 dB
    assert psnr > 26.5 and ssim > 0.8
    assert raw / size > 200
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
    assert "Y-PSNR" in proc.stdout and "panorama" in proc.stdout and "dB" in proc.stdout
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
    assert plain < scores[0] < scores[1] and scores[1] > plain + 3
