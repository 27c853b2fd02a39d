"""Test bundles and tours for the viewer tests: built from small synthetic sweeps, with
the parts later stages fill (objects, zoom spots) fabricated in the manifest, and authored
hot spots, media and a map added as files."""

from __future__ import annotations

import json
import math
import shutil
import wave
from pathlib import Path

import cv2
import numpy as np

from dmpano.pipeline import build
from dmpano.synth import SweepConfig, bundled_panorama, write_sweep

HOSTILE = '<img src=x onerror="window.__pwned=1">'
LINK_URL = "https://example.org/dmpano-test"


def build_bundle(work: Path, name: str, seed: int = 1, pan_deg: float | None = None) -> Path:
    """A small bundle from a synthetic sweep: 360° (about 1200 x 160 panorama), or an open
    pan of ``pan_deg`` degrees."""
    sweep = work / f"sweep-{name}"
    extra = {} if pan_deg is None else {"pan_deg": pan_deg, "overlap_deg": 0.0}
    cfg = SweepConfig(width=192, height=144, focal_px=192.0, pan_speed_deg=2.5, seed=seed, **extra)
    write_sweep(bundled_panorama(), sweep, cfg)
    out = work / name
    build(sweep / "sweep.mp4", out)
    return out


def _write_manifest(bundle: Path, manifest: dict) -> None:
    (bundle / "manifest.json").write_text(json.dumps(manifest, indent=1), encoding="utf-8")


def add_objects(bundle: Path, n_frames: int = 12) -> list[dict]:
    """Fabricate one moving object: an RGBA disc sprite moving right along the horizon, seen
    on every 3rd frame and, after a gap the tracker does not bridge, once more."""
    m = json.loads((bundle / "manifest.json").read_text())
    pano = m["panorama"]
    w, h = pano["width"], pano["height"]
    index = [f["index"] for f in m["frames"]]
    frames = []
    size = 24
    yy, xx = np.mgrid[0:size, 0:size]
    inside = (xx - size / 2 + 0.5) ** 2 + (yy - size / 2 + 0.5) ** 2 <= (size / 2) ** 2
    for k in range(n_frames):
        # every 3rd frame, the last one after a gap of 15: the object met again later
        idx = index[k * 3 + (12 if k == n_frames - 1 else 0)]
        img = np.zeros((size, size, 4), np.uint8)
        img[..., 0], img[..., 1], img[..., 2] = 30, 30 + 18 * k, 240  # BGR: red to orange
        img[..., 3] = inside * 255
        rel = f"objects/1/{idx:05d}.png"
        (bundle / rel).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(bundle / rel), img)
        cx, cy = 0.1 * w + k * 0.02 * w, pano["horizon_row"]
        frames.append(
            {
                "index": idx,
                "contour": [[10, 10], [30, 10], [30, 30]],
                "bbox": [10, 10, 34, 34],
                "sprite": rel,
                "sprite_origin": [10, 10],
                "panorama_xy": [cx, cy],
                "panorama_bbox": [cx - 12, cy - 12, cx + 12, cy + 12],
            }
        )
    m["objects"] = {"tracks": [{"id": 1, "frames": frames}], "dynamic_mosaic": None}
    _write_manifest(bundle, m)
    assert h > 0
    return frames


def add_zoom_spot(bundle: Path) -> dict:
    """Fabricate one zoom spot with two levels cut from an upsampled panorama region."""
    m = json.loads((bundle / "manifest.json").read_text())
    pano = cv2.imread(str(bundle / "panorama.jpg"))
    w, h = m["panorama"]["width"], m["panorama"]["height"]
    x0, x1 = round(0.5 * w), round(0.5 * w) + 80
    hr = round(m["panorama"]["horizon_row"])
    y0, y1 = max(0, hr - 30), hr + 30
    levels = []
    parent = [x0, y0, x1, y1]
    for i, scale in enumerate((2.0, 4.0), start=1):
        rect = [x0, y0, x1, y1]
        crop = pano[y0:y1, x0:x1]
        big = cv2.resize(crop, None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC)
        cv2.putText(big, f"L{i}", (8, 40), cv2.FONT_HERSHEY_SIMPLEX, 1.2, (0, 255, 255), 3)
        rel = f"zoom/1/level_{i}.jpg"
        (bundle / rel).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(bundle / rel), big)
        levels.append(
            {
                "frame": m["frames"][i]["index"],
                "scale": scale,
                "image": rel,
                "width": big.shape[1],
                "height": big.shape[0],
                "rect_in_parent": parent if i == 1 else [0, 0, big.shape[1] / 2, big.shape[0] / 2],
                "rect_in_panorama": rect,
            }
        )
    spot = {"id": 1, "first": 1, "last": 2, "panorama_rect": [x0, y0, x1, y1], "levels": levels}
    m["zoom_spots"] = [spot]
    _write_manifest(bundle, m)
    assert w > x1 and h > y1
    return spot


def write_tone(path: Path, seconds: float = 3.0, rate: int = 8000) -> None:
    """A quiet 440 Hz WAV (what the media hot spot plays)."""
    t = np.arange(int(seconds * rate)) / rate
    data = (0.2 * 32767 * np.sin(2 * math.pi * 440 * t)).astype("<i2")
    path.parent.mkdir(parents=True, exist_ok=True)
    with wave.open(str(path), "wb") as f:
        f.setnchannels(1)
        f.setsampwidth(2)
        f.setframerate(rate)
        f.writeframes(data.tobytes())


def add_hotspots(bundle: Path, hotspots: list[dict]) -> None:
    doc = {"format": "dmpano-hotspots", "version": 1, "hotspots": hotspots}
    (bundle / "hotspots.json").write_text(json.dumps(doc, indent=1), encoding="utf-8")


def make_tour(work: Path) -> Path:
    """A two-panorama tour: hall (objects, zoom spot, link/media/travel hot spots, a hostile
    title) and yard, a map, links both ways."""
    tour = work / "tour"
    (tour / "bundles").mkdir(parents=True)
    hall = build_bundle(work, "hall-src", seed=1)
    shutil.copytree(hall, tour / "bundles" / "hall")
    shutil.copytree(hall, tour / "bundles" / "yard")  # same images: the test needs two ids
    hall = tour / "bundles" / "hall"
    add_objects(hall)
    add_zoom_spot(hall)
    m = json.loads((hall / "manifest.json").read_text())
    w, hr = m["panorama"]["width"], m["panorama"]["horizon_row"]
    write_tone(hall / "media" / "tone.wav")
    add_hotspots(
        hall,
        [
            {
                "id": "kiosk",
                "kind": "link",
                "panorama_xy": [0.30 * w, hr],
                "title": HOSTILE,
                "description": "<b>not bold</b>",
                "url": LINK_URL,
            },
            {
                "id": "bad-link",
                "kind": "link",
                "panorama_xy": [0.32 * w, hr],
                "title": "js",
                "url": "javascript:alert(1)",
            },
            {
                "id": "radio",
                "kind": "media",
                "panorama_xy": [0.36 * w, hr],
                "title": "radio",
                "media": "media/tone.wav",
                "media_type": "audio",
            },
            {
                "id": "to-yard",
                "kind": "travel",
                "panorama_xy": [0.42 * w, hr],
                "title": "yard",
                "target": "yard",
                "target_yaw_deg": 90.0,
            },
        ],
    )
    mp = np.full((300, 400, 3), 200, np.uint8)
    cv2.rectangle(mp, (40, 40), (360, 260), (90, 90, 90), 3)
    cv2.imwrite(str(tour / "map.png"), mp)
    doc = {
        "format": "dmpano-tour",
        "version": 1,
        "title": HOSTILE,
        "start": "hall",
        "map": {"image": "map.png", "width": 400, "height": 300},
        "panoramas": [
            {"id": "hall", "bundle": "bundles/hall", "title": HOSTILE, "map_xy": [100, 150]},
            {"id": "yard", "bundle": "bundles/yard", "title": "Yard", "map_xy": [300, 150]},
        ],
        "links": [
            {
                "from": "hall",
                "to": "yard",
                "yaw_deg": 200.0,
                "target_yaw_deg": 45.0,
                "auto": False,
                "score": None,
            },
            {
                "from": "yard",
                "to": "hall",
                "yaw_deg": 20.0,
                "target_yaw_deg": None,
                "auto": False,
                "score": None,
            },
        ],
    }
    (tour / "tour.json").write_text(json.dumps(doc, indent=1), encoding="utf-8")
    return tour


def big_bundle(src: Path, out: Path, width: int = 12000) -> Path:
    """A copy of bundle ``src`` whose panorama is replaced by a ``width``-pixel cylinder cut
    from the bundled equirectangular image (for the time to first view), with its tiles."""
    from dmpano.multires.tiles import write_tiles
    from dmpano.synth import bundled_panorama

    eq = cv2.imread(str(bundled_panorama()))
    h_eq = eq.shape[0]
    band = eq[int(0.36 * h_eq) : int(0.64 * h_eq)]
    height = round(width * band.shape[0] / eq.shape[1])
    pano = cv2.resize(band, (width, height), interpolation=cv2.INTER_CUBIC)
    focal = width / (2 * math.pi)
    horizon = (height - 1) / 2
    shutil.copytree(src, out)
    shutil.rmtree(out / "tiles", ignore_errors=True)
    cv2.imwrite(str(out / "panorama.jpg"), pano, [cv2.IMWRITE_JPEG_QUALITY, 90])
    m = json.loads((out / "manifest.json").read_text())
    p = m["panorama"]
    p.update(width=width, height=height, focal_px=focal, horizon_row=horizon, equirect=None)
    p["cone"].update(width=width, height=height, focal_px=focal)
    p["tiles"] = write_tiles(out, pano, focal_px=focal, horizon_row=horizon, wraps=True)
    m["objects"] = {"tracks": []}
    m["zoom_spots"] = []
    _write_manifest(out, m)
    return out


def unpadded_copy(src: Path, out: Path) -> Path:
    """A copy of bundle ``src`` with its tiles' padding cut off (``padding`` 0): the tile
    layout of bundles written before tiles were padded, whose borders show as lines."""
    shutil.copytree(src, out)
    m = json.loads((out / "manifest.json").read_text())
    tiles = m["panorama"]["tiles"]
    root = out / tiles["base_url"]
    for k, level in enumerate(tiles["levels"]):
        pad = level.get("padding", 0)
        for f in (root / str(k)).glob("*.jpg"):
            img = cv2.imread(str(f))
            cv2.imwrite(str(f), img[pad : img.shape[0] - pad, pad : img.shape[1] - pad])
        level["padding"] = 0
    _write_manifest(out, m)
    return out


# ---- a watch's events over a bundle (dmpano view --events) -------------------------------


def watch_later_sweep(work: Path, bundle: Path) -> Path:
    """The events folder of ``dmpano watch`` over a later sweep of the bundle's panorama
    (192 x 144 as :func:`build_bundle`'s, started 40° on, a walker, a patch of the scene
    changed from frame 20): an object event with its crops and a change event."""
    import subprocess
    import sys

    sweep = work / "later"
    cfg = SweepConfig(
        width=192,
        height=144,
        focal_px=192.0,
        pan_speed_deg=2.5,
        seed=5,
        start_yaw_deg=40.0,
        n_sprites=1,
        scene_change=(150.0, -3.0, 8.0, 6.0, 20),  # about a fifth of the turn in
    )
    write_sweep(bundled_panorama(), sweep, cfg, cylinder=False)
    out = work / "events"
    cmd = [sys.executable, "-m", "dmpano", "watch", str(bundle), str(sweep / "sweep.mp4")]
    subprocess.run([*cmd, "-o", str(out), "-q"], check=True, timeout=300)
    return out


def seam_change(event_id: int, manifest: dict, rect: list[float], first: int, last: int) -> dict:
    """A change event as ``events.json`` holds it, over ``rect`` (panorama pixels), seen
    from frame ``first`` to ``last`` at 30 frames/s, without crops."""
    centre = [(rect[0] + rect[2]) / 2 % manifest["panorama"]["width"], (rect[1] + rect[3]) / 2]
    return {
        "id": event_id,
        "kind": "change",
        "first_frame": first,
        "last_frame": last,
        "first_s": round(first / 30, 3),
        "last_s": round(last / 30, 3),
        "panorama_rect": rect,
        "ended": True,
        "points": [{"frame": last, "t_s": round(last / 30, 3), "panorama": centre}],
        "frames": [],
    }


def add_seam_changes(events: Path, bundle: Path) -> list[dict]:
    """Add to a watch's ``events.json`` two changes across the seam of the full turn, as
    the watch keeps them (contiguous: one with x0 < 0, one with x1 >= width): where a
    synthetic sweep cannot be told to put one. Returns them."""
    m = json.loads((bundle / "manifest.json").read_text())
    w, hr = m["panorama"]["width"], m["panorama"]["horizon_row"]
    doc = json.loads((events / "events.json").read_text())
    n = max((e["id"] for e in doc["events"]), default=0)
    added = [
        seam_change(n + 1, m, [-40.0, hr - 30, 25.0, hr + 10], 30, 90),
        seam_change(n + 2, m, [w - 20.0, hr + 15, w + 50.0, hr + 40], 100, 150),
    ]
    doc["events"] += added
    (events / "events.json").write_text(json.dumps(doc, indent=1), encoding="utf-8")
    return added


def hand_events(out: Path, bundle: Path, width: int | None = None) -> dict:
    """A small events folder written by hand for ``bundle`` (as ``dmpano watch`` writes
    one): an object event with 3 disc crops, a change across the seam with one crop, and
    ``change_map.png``; ``width`` fakes the panorama width of another bundle. Returns the
    document."""
    m = json.loads((bundle / "manifest.json").read_text())
    w, h = m["panorama"]["width"], m["panorama"]["height"]
    hr = m["panorama"]["horizon_row"]
    (out / "crops").mkdir(parents=True)
    disc = np.zeros((20, 20, 4), np.uint8)
    disc[..., 2] = 240
    cv2.circle(disc, (10, 10), 9, (30, 30, 240, 255), -1)
    frames = []
    for k, t in enumerate((10, 12, 14)):
        rel = f"crops/event1_{t:06d}.png"
        cv2.imwrite(str(out / rel), disc)
        x = 0.3 * w + 4 * k
        frames.append(
            {
                "index": t,
                "t_s": round(t / 30, 3),
                "sprite": rel,
                "sprite_origin": [50.0, 60.0],
                "sprite_scale": 1.0,
                "panorama_xy": [x, hr],
                "panorama_bbox": [x - 10, hr - 10, x + 10, hr + 10],
            }
        )
    obj = {
        "id": 1,
        "kind": "object",
        "first_frame": 10,
        "last_frame": 15,
        "first_s": 0.333,
        "last_s": 0.5,
        "panorama_rect": [0.3 * w - 10, hr - 10, 0.3 * w + 18, hr + 10],
        "ended": True,
        "points": [
            {
                "frame": t,
                "t_s": round(t / 30, 3),
                "panorama": [0.3 * w + 2 * (t - 10), hr],
                "box": [50, 60, 70, 80],
                "area_px": 300,
            }
            for t in range(10, 16)
        ],
        "frames": frames,
    }
    change = seam_change(2, m, [-12.0, hr - 8, 14.0, hr + 8], 20, 40)
    cv2.imwrite(str(out / "crops" / "event2_000032.png"), disc)
    change["frames"] = [
        {**frames[0], "index": 32, "sprite": "crops/event2_000032.png", "panorama_xy": [1, hr]}
    ]
    cv2.imwrite(str(out / "change_map.png"), np.full((h, w, 3), 90, np.uint8))
    doc = {
        "format": "dmpano-watch",
        "version": 1,
        "bundle": str(bundle),
        "video": "/home/someone/videos/later.mp4",
        "width": 192,
        "height": 144,
        "fps": 30.0,
        "frames": 60,
        "placed_frames": 60,
        "seconds": 1.5,
        "panorama": {"width": width or w, "height": h},
        "change_map": "change_map.png",
        "events": [obj, change],
        "cameras": [{"placed": True, "how": "tracked", "yaw_deg": 1.0 * t} for t in range(60)],
    }
    (out / "events.json").write_text(json.dumps(doc, indent=1), encoding="utf-8")
    return doc
