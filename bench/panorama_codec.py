"""Which still-image codec should carry the ``.dmpv`` panorama: AVIF (Pillow, what
``dmpano encode`` uses) against JPEG XL (libjxl through ``imagecodecs``).

Usage: pip install imagecodecs; python bench/panorama_codec.py [--work DIR]

On the 384x288 static sweep of ``bench/coding.py`` (built once, its panorama fitted to the
frames as ``encode`` fits it), the panorama is coded by each codec at several settings and
the whole stream's frames rebuilt from it: Y-PSNR and SSIM against the source frames,
against the stream's bytes (the other sections counted as they are).
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import tempfile
from pathlib import Path

import cv2
import numpy as np


def main() -> int:
    import imagecodecs
    from PIL import Image

    from dmpano.bundle import Bundle
    from dmpano.coding import codec
    from dmpano.coding.container import pack
    from dmpano.coding.quality import score_frames
    from dmpano.io import open_frames
    from dmpano.pipeline import build
    from dmpano.synth import SweepConfig, bundled_panorama, write_sweep

    ap = argparse.ArgumentParser(prog="bench/panorama_codec.py")
    ap.add_argument("--work", type=Path)
    a = ap.parse_args()
    work = a.work or Path(tempfile.mkdtemp(prefix="dmpano-pcodec-"))
    sweep = work / "static"
    if not (sweep / "sweep.mp4").is_file():
        cfg = SweepConfig(width=384, height=288, focal_px=384.0, pan_speed_deg=2.5, seed=5)
        write_sweep(bundled_panorama(), sweep, cfg, cylinder=False)
    bdir = work / "static-out" / "bundle"
    bundle = Bundle.open(bdir) if bdir.is_dir() else build(sweep / "sweep.mp4", bdir)
    source = [f.image for f in open_frames(sweep / "sweep.mp4")]
    fitted = {}
    real_avif = codec._avif

    def keep(img, q):  # the fitted panorama, as encode hands it to the codec
        fitted["img"] = img
        return real_avif(img, q)

    codec._avif = keep
    try:
        sections = codec.encode(bundle, 50, source=source)
    finally:
        codec._avif = real_avif
    stream = codec.stream_of(pack(sections))
    rest = sum(len(s.data) for s in sections if s.name != "panorama")
    rgb = np.ascontiguousarray(fitted["img"][..., ::-1])

    def avif(q):
        buf = io.BytesIO()
        Image.fromarray(rgb).save(buf, format="AVIF", quality=q, speed=4)
        data = buf.getvalue()
        dec = np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))
        return len(data), dec

    def jxl(d):
        data = imagecodecs.jpegxl_encode(rgb, distance=d, effort=7)
        return len(data), imagecodecs.jpegxl_decode(data)

    print("| codec | setting | stream kB | Y-PSNR (dB) | SSIM |")
    print("|---|---|---|---|---|")
    for name, fn, settings in (
        ("AVIF (Pillow, speed 4)", avif, (30, 50, 70, 90)),
        ("JPEG XL (libjxl, effort 7)", jxl, (4.0, 2.5, 1.5, 1.0, 0.5)),
    ):
        for v in settings:
            size, dec = fn(v)
            pano = cv2.cvtColor(np.ascontiguousarray(dec[..., :3]), cv2.COLOR_RGB2BGR)
            s2 = dataclasses.replace(stream, panorama=pano)
            psnr, ssim = score_frames(codec.predictions(s2), source)
            label = f"quality {v}" if fn is avif else f"distance {v}"
            print(f"| {name} | {label} | {(size + rest) / 1e3:.0f} | {psnr:.2f} | {ssim:.4f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
