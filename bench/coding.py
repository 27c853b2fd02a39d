"""Rate-distortion of the DMP coding (``dmpano encode`` / ``decode``) against x264, x265
and SVT-AV1, measured the same way, with the Bjøntegaard delta rate.

Usage: python bench/coding.py [--work DIR] [--only NAME ...] [--real]

Inputs: three synthetic 384x288 sweeps of the bundled panorama (``static``: a 360° pan;
``walkers``: two moving sprites; ``zoom``: a 2x zoom halfway), FFV1 (lossless) as the
source; with ``--real``, the shared real clips too (``../shared/data/videos``). For each:

* DMP: the bundle built once (objects on), then ``encode`` at qualities 30, 50, 70, 90
  (the panorama fitted to the frames, the default), and with the residual layer at
  (quality, CRF) 30/27, 50/22, 70/17, 90/12;
* x264 ``-preset veryslow`` and x265 ``-preset slow``, both ``-tune psnr``, and SVT-AV1
  ``-preset 6`` (Debian's ffmpeg) at four CRFs each, from the same source, 4:2:0, the
  RGB <-> YUV conversions rounded exactly (``scale=flags=accurate_rnd+full_chroma_int``);

every output decoded and scored against the source frames, every frame: Y-PSNR (pooled
squared error) and SSIM on the luma; every byte of each file counted (containers,
headers, the panorama, the cameras, the sprites). Then the BD-rate of DMP against each
peer over the PSNR range they share (:func:`dmpano.coding.bdrate.bd_rate`).

Prints a markdown table and writes ``docs/img/coding-rd.svg`` (the curves).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data" / "videos"

#: the peers tuned for PSNR, the measure they are scored by (their default psycho-visual
#: tuning spends bits on texture that PSNR counts as error)
PEERS = {
    "x264 veryslow": (["-c:v", "libx264", "-preset", "veryslow", "-tune", "psnr"], "-crf",
                      (18, 23, 28, 33)),
    "x265 slow": (["-c:v", "libx265", "-preset", "slow", "-tune", "psnr",
                   "-x265-params", "log-level=0"], "-crf", (18, 23, 28, 33)),
    "SVT-AV1 preset 6": (["-c:v", "libsvtav1", "-preset", "6"], "-crf", (20, 28, 35, 42)),
}  # fmt: skip
QUALITIES = (30, 50, 70, 90)
#: the residual layer's points: (quality of the panorama and sprites, x265 CRF of the
#: residual), the residual finer as the prediction is
RESIDUAL = ((30, 27), (50, 22), (70, 17), (90, 12))


def _sweeps(work: Path) -> dict[str, Path]:
    from dmpano.synth import SweepConfig, bundled_panorama, write_sweep

    base = dict(width=384, height=288, focal_px=384.0, pan_speed_deg=2.5, seed=5)
    cases = {
        "static": SweepConfig(**base),
        "walkers": SweepConfig(**base, n_sprites=2),
        "zoom": SweepConfig(**base, zoom_segments=((0.5, 2.0),)),
    }
    out = {}
    for name, cfg in cases.items():
        d = work / name
        if not (d / "sweep.mp4").is_file():
            write_sweep(bundled_panorama(), d, cfg, cylinder=False)
        out[name] = d / "sweep.mp4"
    return out


def _score(path: Path, source: list, exact: bool) -> tuple[float, float]:
    """A peer's file decoded and scored against the source. ``exact``: decoded by ffmpeg
    with exact YUV -> RGB rounding, for a source that never was YUV (the synthetic FFV1
    sweeps; OpenCV's reader shifts the luma by about -1.5 levels); else by the reader the
    source itself was read with (a real clip, H.264: both then share its rounding)."""
    from dmpano.coding.codec import ACCURATE_RGB
    from dmpano.coding.quality import score_frames
    from dmpano.io import open_frames

    if not exact:
        return score_frames((f.image for f in open_frames(path)), source)
    h, w = source[0].shape[:2]
    cmd = ["ffmpeg", "-v", "error", "-i", str(path), *ACCURATE_RGB, "-f", "rawvideo",
           "-pix_fmt", "bgr24", "-"]  # fmt: skip
    raw = subprocess.run(cmd, capture_output=True, check=True).stdout
    n = len(raw) // (w * h * 3)
    return score_frames(np.frombuffer(raw, np.uint8, n * w * h * 3).reshape(n, h, w, 3), source)


def _never_yuv(video: Path) -> bool:
    """Whether ``video`` holds RGB frames (the synthetic FFV1 sweeps), not YUV."""
    probe = subprocess.run(
        ["ffprobe", "-v", "error", "-select_streams", "v:0", "-show_entries",
         "stream=pix_fmt", "-of", "csv=p=0", str(video)],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    return probe.stdout.strip().startswith(("bgr", "rgb", "gbr"))


def _by_zoom(name: str, q: int, zoom, rebuilt: list, source: list) -> None:
    """For a video that zooms: the median Y-PSNR of its unzoomed and of its zoomed frames
    (is the coded panorama fine enough for the zoomed ones?)."""
    from dmpano.coding.quality import score_frames

    zoom = np.asarray(zoom)
    if not (zoom > 1.2).any():
        return
    out = []
    for label, pick in (("unzoomed", np.abs(zoom - 1) < 0.01), ("zoom > 1.5x", zoom > 1.5)):
        ps = [score_frames([rebuilt[t]], [source[t]])[0] for t in np.flatnonzero(pick)]
        out.append(f"{label}: {len(ps)} frames, median {np.median(ps):.2f} dB")
    print(f"{name} DMP q{q} " + "; ".join(out), flush=True)


def _by_mask(name: str, q: int, sweep: Path, rebuilt: list, source: list) -> None:
    """For a sweep with moving sprites: the Y-PSNR inside their true masks (grown by 2 px)
    and outside (where do the errors come from?)."""
    import cv2

    from dmpano.coding.quality import luma

    if not (sweep / "truth.json").is_file() or not (sweep / "masks").is_dir():
        return
    from dmpano.synth.truth import load_truth

    truth = load_truth(sweep)
    err = {True: [0.0, 0], False: [0.0, 0]}
    grow = np.ones((5, 5), np.uint8)
    for t, (a, b) in enumerate(zip(rebuilt, source, strict=True)):
        m = cv2.imread(str(truth.mask_path(t)), cv2.IMREAD_GRAYSCALE)
        if m is None:
            return
        inside = cv2.dilate((m > 0).astype(np.uint8), grow) > 0
        e = (luma(a).astype(np.float64) - luma(b)) ** 2
        for key, pick in ((True, inside), (False, ~inside)):
            err[key][0] += float(e[pick].sum())
            err[key][1] += int(pick.sum())
    if err[True][1] == 0:
        return
    db = {k: 10 * np.log10(255**2 / (v[0] / max(v[1], 1))) for k, v in err.items()}
    share = err[True][1] / (err[True][1] + err[False][1])
    print(f"{name} DMP q{q}: inside the movers' masks ({100 * share:.1f} % of pixels) "
          f"{db[True]:.1f} dB, outside {db[False]:.1f} dB", flush=True)  # fmt: skip


def _peer(src: Path, out: Path, args: list[str], flag: str, value: int) -> None:
    """A peer's file from the source, its RGB -> YUV conversion rounded exactly (ffmpeg's
    default rounding costs the peers about 2 levels of luma)."""
    from dmpano.coding.codec import ACCURATE_RGB

    cmd = ["ffmpeg", "-v", "error", "-y", "-i", str(src), *ACCURATE_RGB, *args, flag, str(value),
           "-pix_fmt", "yuv420p", str(out)]  # fmt: skip
    # SVT-AV1 prints its settings unless told its log level (1: errors)
    subprocess.run(cmd, check=True, env={**os.environ, "SVT_LOG": "1"})


def measure(name: str, video: Path, work: Path, reuse: bool = False) -> dict:
    from dmpano.bundle import Bundle
    from dmpano.coding.codec import encode_file, frames, read_stream
    from dmpano.coding.quality import score_frames
    from dmpano.io import open_frames
    from dmpano.pipeline import build

    source = [f.image for f in open_frames(video)]
    d = work / f"{name}-out"
    d.mkdir(exist_ok=True)
    curves: dict[str, list] = {}
    t0 = time.perf_counter()
    bundle_dir = d / "bundle"
    bundle = Bundle.open(bundle_dir) if bundle_dir.is_dir() else build(video, bundle_dir)
    built = time.perf_counter() - t0
    for q in QUALITIES:
        clip = d / f"dmp_q{q}.dmpv"
        t1 = time.perf_counter()
        if not (reuse and clip.is_file()):
            encode_file(bundle, clip, q, source=source)
        enc = time.perf_counter() - t1
        t1 = time.perf_counter()
        stream = read_stream(clip)
        rebuilt = list(frames(stream))
        dec = time.perf_counter() - t1
        psnr, ssim = score_frames(rebuilt, source)
        _by_zoom(name, q, stream.zoom, rebuilt, source)
        _by_mask(name, q, video.parent, rebuilt, source)
        curves.setdefault("DMP", []).append((clip.stat().st_size, psnr, ssim, q))
        print(f"{name} DMP q{q}: {clip.stat().st_size} B {psnr:.2f} dB {ssim:.4f} "
              f"(encode {enc:.1f} s, decode {len(rebuilt) / dec:.0f} frames/s)",
              flush=True)  # fmt: skip
    for q, crf in RESIDUAL:
        clip = d / f"dmp_q{q}_r{crf}.dmpv"
        if not (reuse and clip.is_file()):
            encode_file(bundle, clip, q, residual=crf, source=source)
        psnr, ssim = score_frames(frames(read_stream(clip)), source)
        curves.setdefault("DMP + residual", []).append((clip.stat().st_size, psnr, ssim, crf))
        print(f"{name} DMP q{q} + residual CRF {crf}: {clip.stat().st_size} B {psnr:.2f} dB")
    for peer, (args, flag, values) in PEERS.items():
        for v in values:
            out = d / f"{peer.split()[0]}_{v}.mp4"
            if not (reuse and out.is_file()):
                _peer(video, out, args, flag, v)
            psnr, ssim = _score(out, source, exact=_never_yuv(video))
            curves.setdefault(peer, []).append((out.stat().st_size, psnr, ssim, v))
            print(f"{name} {peer} {flag} {v}: {out.stat().st_size} B {psnr:.2f} dB", flush=True)
    return {"frames": len(source), "build_s": built, "curves": curves}


def _svg(results: dict, path: Path) -> None:
    """The curves, one panel per input: PSNR (dB) against kB."""
    import math
    from html import escape

    colours = {"DMP": "#c62828", "DMP + residual": "#ef6c00", "x264 veryslow": "#1f5fa8",
               "x265 slow": "#2e7d32", "SVT-AV1 preset 6": "#7b3fa0"}  # fmt: skip
    pw, ph, m = 360, 260, 46
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {pw * len(results)} {ph + 30}" '
           'font-family="sans-serif" font-size="11">']  # fmt: skip
    for k, (name, res) in enumerate(results.items()):
        pts = [p for c in res["curves"].values() for p in c]
        x0 = math.log10(min(p[0] for p in pts) / 1e3)
        x1 = math.log10(max(p[0] for p in pts) / 1e3)
        y0, y1 = min(p[1] for p in pts) - 1, max(p[1] for p in pts) + 1
        ox = k * pw

        def sx(b, ox=ox, x0=x0, x1=x1):
            return ox + m + (math.log10(b / 1e3) - x0) / (x1 - x0) * (pw - m - 10)

        def sy(q, y0=y0, y1=y1):
            return ph - m + 16 - (q - y0) / (y1 - y0) * (ph - m)

        out.append(f'<rect x="{ox + m}" y="16" width="{pw - m - 10}" height="{ph - m}" '
                   'fill="none" stroke="#999"/>')  # fmt: skip
        out.append(f'<text x="{ox + pw / 2}" y="12" text-anchor="middle">{escape(name)} '
                   f'({res["frames"]} frames)</text>')  # fmt: skip
        for q in range(math.ceil(y0), math.floor(y1) + 1, 2):
            out.append(f'<text x="{ox + m - 4}" y="{sy(q) + 4:.1f}" text-anchor="end">{q}</text>')
        for e in range(math.floor(x0), math.ceil(x1) + 1):
            for mult in (1, 2, 5):
                v = mult * 10**e
                if x0 <= math.log10(v) <= x1:
                    out.append(f'<text x="{sx(v * 1e3):.1f}" y="{ph - m + 30}" '
                               f'text-anchor="middle">{v:g}</text>')  # fmt: skip
        out.append(f'<text x="{ox + pw / 2}" y="{ph + 24}" text-anchor="middle">kB (log)</text>')
        for peer, c in res["curves"].items():
            c = sorted(c)
            d = " ".join(
                f"{'M' if i == 0 else 'L'}{sx(b):.1f} {sy(q):.1f}" for i, (b, q, *_) in enumerate(c)
            )
            col = colours.get(peer, "#000")
            out.append(f'<path d="{d}" fill="none" stroke="{col}" stroke-width="1.6"/>')
            for b, q, *_ in c:
                out.append(f'<circle cx="{sx(b):.1f}" cy="{sy(q):.1f}" r="2.5" fill="{col}"/>')
        for i, peer in enumerate(res["curves"]):
            col = colours.get(peer, "#000")
            y = 34 + 14 * i
            out.append(f'<text x="{ox + m + 8}" y="{y}" fill="{col}">{escape(peer)}</text>')
    out.append(f'<text x="4" y="{ph / 2}" transform="rotate(-90 10 {ph / 2})">Y-PSNR (dB)</text>')
    out.append("</svg>")
    path.write_text("\n".join(out) + "\n", encoding="utf-8")


def main() -> int:
    from dmpano.coding.bdrate import bd_rate

    ap = argparse.ArgumentParser(prog="bench/coding.py")
    ap.add_argument("--work", type=Path, help="keep (and reuse) the sweeps and outputs here")
    ap.add_argument("--only", nargs="+", metavar="NAME")
    ap.add_argument("--real", action="store_true", help="the shared real clips too")
    ap.add_argument("--svg", type=Path, default=ROOT / "docs" / "img" / "coding-rd.svg")
    ap.add_argument(
        "--reuse", action="store_true", help="score the coded files already in --work again"
    )
    a = ap.parse_args()
    work = a.work or Path(tempfile.mkdtemp(prefix="dmpano-coding-"))
    work.mkdir(parents=True, exist_ok=True)
    inputs = _sweeps(work)
    if a.real and SHARED.is_dir():
        inputs.update({p.stem: p for p in sorted(SHARED.glob("*.mp4"))})
    if a.only:
        inputs = {k: v for k, v in inputs.items() if k in a.only}
    results = {name: measure(name, video, work, a.reuse) for name, video in inputs.items()}
    print(
        "\n| input | codec | kB at each point | Y-PSNR (dB) | SSIM "
        "| BD-rate of DMP | of DMP + residual |"
    )
    print("|---|---|---|---|---|---:|---:|")
    ours = ("DMP", "DMP + residual")
    for name, res in results.items():
        for peer, c in res["curves"].items():
            c = sorted(c)
            bds = []
            for mine in ours:
                if peer in ours:
                    bds.append("")
                    continue
                m = sorted(res["curves"][mine])
                r = bd_rate(
                    [p[0] for p in c], [p[1] for p in c], [p[0] for p in m], [p[1] for p in m]
                )
                bds.append("no shared range" if r != r else f"{100 * r:+.0f} %")
            kb = " / ".join(f"{p[0] / 1e3:.0f}" for p in c)
            db = " / ".join(f"{p[1]:.1f}" for p in c)
            ss = " / ".join(f"{p[2]:.3f}" for p in c)
            row = f"| {name} ({res['frames']} frames) | {peer} | {kb} | {db} | {ss} |"
            print(f"{row} {bds[0]} | {bds[1]} |")
    _svg(results, a.svg)
    print(f"\nwrote {a.svg}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
