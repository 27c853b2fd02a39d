"""Shared fixtures: paths to the real test material beside the project, small textures."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
BUNDLED = ROOT / "src" / "dmpano" / "data" / "examplepano.jpg"

# the tests' subprocesses (`python -m dmpano ...`) run this checkout's sources, as the tests
# in this process do, not whichever copy is installed (an editable install of another one)
os.environ["PYTHONPATH"] = os.pathsep.join(
    [str(ROOT / "src"), *filter(None, [os.environ.get("PYTHONPATH")])]
)


def shared_path(*parts: str) -> Path:
    """A path under ../shared/data, skipping the test with a reason when it is absent."""
    p = SHARED.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"{p} not present (the real test material lives beside the project)")
    return p


@pytest.fixture(scope="session")
def texture() -> np.ndarray:
    """A 600x800 BGR crop of the bundled panorama (rich natural texture)."""
    img = cv2.imread(str(BUNDLED))
    if img is None:
        pytest.skip("bundled panorama missing")
    small = cv2.resize(img, (2048, 1024), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(small[250:850, 400:1200])


# ---- small built bundles for the hot-spot and tour tests (issue 6) ----------------------

#: the sweeps behind ``tour_bundles``: name -> (panorama, start yaw of frame 0 in degrees,
#: other SweepConfig fields)
TOUR_SWEEPS = {
    "hall": ("bundled", 10.0, {}),
    "hall-turned": ("bundled", 100.0, {"focal_px": 240.0}),
    "ridge": ("puydesancy.jpg", 30.0, {}),
    "part-a": ("bundled", 10.0, {"pan_deg": 150.0, "overlap_deg": 0.0}),
    "part-b": ("bundled", 70.0, {"pan_deg": 150.0, "overlap_deg": 0.0}),
}


@pytest.fixture(scope="session")
def tour_bundles(tmp_path_factory):
    """``get(name) -> Path`` of a small bundle built from a synthetic sweep.

    ``hall`` and ``hall-turned`` are 360° bundles of the same panorama (examplepano) swept
    from start yaws 90° apart, with focal lengths 192 and 240 px; ``ridge`` is another
    panorama (puydesancy, skipped when the shared data is absent); ``part-a`` and
    ``part-b`` are partial (150° pans of examplepano, start yaws 60° apart, the same
    wobble). Built once per session, on first use; treat them as read-only (copy first).
    """
    from dmpano.pipeline import build
    from dmpano.synth import SweepConfig, bundled_panorama, write_sweep

    root = tmp_path_factory.mktemp("tour_bundles")
    out: dict[str, Path] = {}

    def get(name: str) -> Path:
        if name not in out:
            pano, yaw, extra = TOUR_SWEEPS[name]
            src = bundled_panorama() if pano == "bundled" else shared_path("panoramas", pano)
            fields = {"focal_px": 192.0, "pan_speed_deg": 2.5, "noise_sigma": 1.0} | extra
            cfg = SweepConfig(width=192, height=144, start_yaw_deg=yaw, seed=1, **fields)
            write_sweep(src, root / f"sweep-{name}", cfg, video="none", cylinder=False)
            build(root / f"sweep-{name}" / "frames", root / name)
            out[name] = root / name
        return out[name]

    return get


# ---- the browser tests' Chromium (test_viewer_browser.py, test_viewer_watch.py) ---------

CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def skip_browser(reason: str):
    """Skip a browser test with ``reason`` (what is missing and how to install it)."""
    # CI sets DMPANO_REQUIRE_BROWSER: there a missing browser or viewer is an install bug
    if os.environ.get("DMPANO_REQUIRE_BROWSER"):
        pytest.fail(reason)
    pytest.skip(reason)


@pytest.fixture(scope="session")
def browser():
    """Debian's Chromium driven by Playwright, one for the session: here so that every
    browser test file shares it (Playwright runs one sync session per process). Skipped
    with the reason when chromium, playwright or the built viewer is missing."""
    from dmpano.view.site import DEFAULT_DIST

    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        skip_browser("chromium is not installed (apt-get install -y chromium)")
    try:
        from playwright import sync_api
    except ImportError:
        skip_browser("playwright is not installed (pip install -e '.[dev]')")
    if not (DEFAULT_DIST / "index.html").is_file():
        skip_browser(f"the viewer is not built ({DEFAULT_DIST}); run `make setup`")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
        yield b
        b.close()
