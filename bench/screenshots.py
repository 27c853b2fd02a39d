"""Screenshots of the viewer, desktop and phone, for the README (issue 16).

    python bench/screenshots.py [SOURCE] [-o docs/img]

SOURCE is a bundle or a tour; without one, a 384x288 sweep of the bundled panorama with two
walkers and a 2x zoom is rendered and built first (about a minute). The site is served on
127.0.0.1 as ``dmpano view`` serves it, opened in Debian's Chromium (Playwright), and shot
at 1280x720 (desktop) and 390x844 (a phone held upright), the objects shown and the view
facing one of them. Writes ``viewer-desktop.jpg`` and ``viewer-phone.jpg``.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np

from dmpano.view.server import make_server
from dmpano.view.site import assemble

SIZES = {"desktop": (1280, 720), "phone": (390, 844)}


def demo_bundle(work: Path) -> Path:
    from dmpano import build
    from dmpano.synth import SweepConfig, bundled_panorama, write_sweep

    cfg = SweepConfig(pan_speed_deg=2.5, n_sprites=2, zoom_segments=((0.5, 2.0),), seed=1)
    write_sweep(bundled_panorama(), work / "sweep", cfg, cylinder=False)
    build(work / "sweep" / "sweep.mp4", work / "bundle")
    return work / "bundle"


def wait_for(page, expr: str, timeout: float = 60.0):
    end = time.monotonic() + timeout
    while not page.evaluate(expr):
        if time.monotonic() > end:
            raise SystemExit(f"the viewer never got to: {expr}")
        time.sleep(0.1)


def shoot(source: Path, out: Path) -> list[Path]:
    from playwright.sync_api import sync_playwright

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise SystemExit("chromium is not installed (apt-get install -y chromium)")
    site = assemble(source)
    server = make_server(site, "127.0.0.1", 0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    url = f"http://127.0.0.1:{server.server_address[1]}/"
    written = []
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=["--headless"])
            for name, (w, h) in SIZES.items():
                page = browser.new_context(viewport={"width": w, "height": h}).new_page()
                page.goto(url)
                wait_for(page, "!!(window.dmpano && window.dmpano.ready)")
                wait_for(page, "dmpano.dynamic.allLoaded()")
                # the middle of the longest track, faced
                page.evaluate(
                    "(() => { const d = dmpano.dynamic;"
                    " const tr = [...d.tracks]"
                    "   .sort((a, b) => b.frames.length - a.frames.length)[0];"
                    " if (!tr) return; d.setTime(tr.frames[tr.frames.length >> 1].index);"
                    " d.follow(tr.id); })()"
                )
                time.sleep(1.5)  # the turn, the tiles
                png = page.screenshot()
                img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
                path = out / f"viewer-{name}.jpg"
                cv2.imwrite(str(path), img, [cv2.IMWRITE_JPEG_QUALITY, 82])
                written.append(path)
                page.context.close()
            browser.close()
    finally:
        server.shutdown()
        server.server_close()
        site.close()
    return written


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("source", nargs="?", type=Path, help="a bundle or a tour (default: built)")
    ap.add_argument("-o", "--out", type=Path, default=Path("docs/img"), help="output folder")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="dmpano-shots-") as tmp:
        source = args.source or demo_bundle(Path(tmp))
        for path in shoot(source, args.out):
            print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
