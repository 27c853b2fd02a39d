"""The viewer's Python side: the tile pyramid, the site tree, the server's refusals, the
static export and the two commands (no browser here; see test_viewer_browser.py)."""

from __future__ import annotations

import gzip
import http.client
import json
import math
import os
import re
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from dmpano.bundle import Bundle
from dmpano.errors import InputError, OutputError
from dmpano.multires.tiles import TILE_PADDING, plan_levels, write_tiles
from dmpano.view.export import export_site
from dmpano.view.server import make_server
from dmpano.view.site import assemble, slug

from viewer_fixtures import add_hotspots, build_bundle, write_tone

ROOT = Path(__file__).resolve().parents[1]


def smooth_cylinder(w: int, h: int) -> np.ndarray:
    """A smooth, periodic-in-x BGR test image (bilinear sampling is near exact on it)."""
    x = np.arange(w)[None, :]
    y = np.arange(h)[:, None]
    b = 128 + 90 * np.sin(2 * np.pi * 3 * (x + 0.5) / w) + 0 * y
    g = 128 + 90 * np.cos(np.pi * (y + 0.5) / h) + 0 * x
    r = 128 + 60 * np.sin(2 * np.pi * (x + 0.5) / w) * np.cos(np.pi * (y + 0.5) / h)
    return np.clip(np.dstack([b, g, r]), 0, 255).astype(np.uint8)


def expected_at(pano, focal, horizon, wraps, level_width, xe, ye):
    """The cylinder pixel a sphere pixel of a level shows (the module's formulas)."""
    w = pano.shape[1]
    yaw = 2 * math.pi * (xe + 0.5) / level_width
    x = yaw * (w / (2 * math.pi) if wraps else focal) - 0.5
    lat = math.pi / 2 - math.pi * (ye + 0.5) / (level_width / 2)
    y = horizon - focal * math.tan(lat)
    return x, y


def test_levels_are_powers_of_two_up_to_the_full_width():
    levels = plan_levels(20000)
    widths = [lv["width"] for lv in levels]
    assert widths == sorted(widths) and widths[-1] >= 20000
    assert widths[-1] < 20000 + TILE_PADDING * levels[-1]["cols"]
    for lv in levels:
        assert lv["tile_size"] % TILE_PADDING == 0  # the padding is whole JPEG blocks
        assert lv["cols"] & (lv["cols"] - 1) == 0 and lv["rows"] * 2 == lv["cols"]
        assert lv["cols"] <= 64 and lv["width"] == lv["cols"] * lv["tile_size"]


@pytest.mark.parametrize("wraps", [True, False])
def test_tiles_show_the_cylinder(tmp_path, wraps):
    w, h = 4096, 300
    focal = w / (2 * math.pi) if wraps else 700.0
    horizon = 140.0
    pano = smooth_cylinder(w, h)
    pano[:3] = 0  # a partly filled top: the view's range stops below it
    doc = write_tiles(tmp_path, pano, focal_px=focal, horizon_row=horizon, wraps=wraps)
    root = tmp_path / doc["base_url"]
    written = {p.relative_to(root).as_posix() for p in root.rglob("*.jpg")}
    expect = {"base.jpg"}
    for k, lv in enumerate(doc["levels"]):
        (c0, c1), (r0, r1) = lv["col_range"], lv["row_range"]
        assert 0 < r1 - r0 <= lv["rows"]
        if wraps:
            assert (c0, c1) == (0, lv["cols"])
        else:
            span = w / focal
            assert c1 == math.ceil(span / (2 * math.pi) * lv["width"] / lv["tile_size"])
        expect |= {
            doc["tile_pattern"].format(level=k, row=r, col=c)
            for r in range(r0, r1)
            for c in range(c0, c1)
        }
    assert written == expect
    top = doc["levels"][-1]
    assert top["row_range"][1] - top["row_range"][0] < top["rows"]  # the band only
    # the top level's pixels are the cylinder's, at the sphere's yaw and latitude
    k = len(doc["levels"]) - 1
    lv = doc["levels"][k]
    t = lv["tile_size"]
    rng = np.random.default_rng(0)
    errs = []
    for _ in range(1000):
        xe = rng.uniform(0, lv["col_range"][1] * t - 1)
        ye = rng.uniform(lv["row_range"][0] * t, lv["row_range"][1] * t - 1)
        x, y = expected_at(pano, focal, horizon, wraps, lv["width"], int(xe), int(ye))
        if not (10 <= x < w - 10 and 10 <= y < h - 10):
            continue
        tile = cv2.imread(str(root / f"{k}/{int(ye) // t}_{int(xe) // t}.jpg"))
        pad = lv["padding"]
        assert tile.shape[:2] == (t + 2 * pad, t + 2 * pad)
        got = tile[int(ye) % t + pad, int(xe) % t + pad].astype(float)
        want = cv2.getRectSubPix(pano, (1, 1), (x, y))[0, 0].astype(float)
        errs.append(np.abs(got - want).mean())
    assert len(errs) > 100 and np.mean(errs) < 4.0, np.mean(errs)
    base = cv2.imread(str(root / "base.jpg"))
    b = doc["base"]
    assert base.shape[:2] == (b["cropped_height"], b["cropped_width"])
    assert b["full_height"] * 2 == b["full_width"] and b["cropped_y"] > 0
    lo, hi = doc["pitch_range_deg"]
    assert hi == pytest.approx(math.degrees(math.atan((horizon - 2.5) / focal)))
    assert lo == pytest.approx(-math.degrees(math.atan((h - 0.5 - horizon) / focal)))
    if wraps:
        assert doc["yaw_range_deg"] is None
    else:
        assert doc["yaw_range_deg"] == pytest.approx([0, math.degrees(w / focal)])


def test_tile_images_hold_their_neighbours_edge_pixels(tmp_path):
    """Each tile's padding is its neighbours' pixels (round the 360° seam too), decoded
    alike, so that the viewer's sampler interpolates across a border as inside a tile."""
    w, h = 4096, 300
    x, y = np.arange(w)[None, :], np.arange(h)[:, None]
    # a plaid stepping ~15 levels per pixel, steepest across the borders (sphere row 1024
    # is cylinder row 140.5): a padding off by a pixel would differ by a step
    b = 128 + 100 * np.sin(2 * np.pi * x / 16) + 0 * y
    g = 128 + 100 * np.sin(2 * np.pi * (y - 140.5) / 16) + 0 * x
    r = 128 + 60 * np.sin(2 * np.pi * (x + y) / 16)
    pano = np.clip(np.dstack([b, g, r]), 0, 255).astype(np.uint8)
    doc = write_tiles(tmp_path, pano, focal_px=w / (2 * math.pi), horizon_row=140.0, wraps=True)
    root = tmp_path / doc["base_url"]
    k = len(doc["levels"]) - 1
    lv = doc["levels"][k]
    t, pad, cols = lv["tile_size"], lv["padding"], lv["cols"]
    assert pad >= 1
    r0, r1 = lv["row_range"]
    assert r1 - r0 >= 2  # a border between rows: the horizon
    row = [cv2.imread(str(root / f"{k}/{r0}_{c}.jpg")).astype(float) for c in range(cols)]
    below = cv2.imread(str(root / f"{k}/{r0 + 1}_0.jpg")).astype(float)
    assert row[0].shape == (t + 2 * pad, t + 2 * pad, 3)
    band = row[0].max(axis=(1, 2)) > 8  # the rows the cylinder reaches
    inner = slice(pad, t + pad)
    for c in range(cols):
        a, b = row[c], row[(c + 1) % cols]  # b is right of a (tile 0 right of the last)
        step = np.abs(a[band, t + pad] - a[band, t + pad - 1]).mean()
        assert step > 5  # the plaid is there
        # a's right padding is b's first own columns, b's left padding a's last own ones:
        # the same JPEG blocks of the same pixels, so the same decoded values (but for the
        # image's outermost pixels, whose chroma the decoder extends differently)
        e = pad - 2
        assert np.abs(a[band, t + pad : t + pad + e] - b[band, pad : pad + e]).mean() < 0.5, c
        assert np.abs(b[band, pad - e : pad] - a[band, t + pad - e : t + pad]).mean() < 0.5, c
    a = row[0]
    assert np.abs(a[t + pad : t + pad + e, inner] - below[pad : pad + e, inner]).mean() < 0.5
    assert np.abs(below[pad - e : pad, inner] - a[t + pad - e : t + pad, inner]).mean() < 0.5
    # and the pixels are where they belong: the tile's row i, column j is sphere pixel
    # (x, y) = (c t - pad + j, r0 t - pad + i), the cylinder's at that yaw and latitude
    c, focal = 3, w / (2 * math.pi)
    errs = []
    for i in range(0, t + 2 * pad, 3):
        for j in range(0, t + 2 * pad, 7):
            xy = expected_at(
                pano, focal, 140.0, True, lv["width"], c * t + j - pad, r0 * t + i - pad
            )
            if 2 <= xy[1] <= h - 3:
                want = cv2.getRectSubPix(pano, (1, 1), xy)[0, 0].astype(float)
                errs.append(np.abs(row[c][i, j] - want).mean())
    assert len(errs) > 500 and np.mean(errs) < 6.0, np.mean(errs)  # a pixel off is ~25


@pytest.fixture(scope="module")
def bundle(tmp_path_factory) -> Path:
    return build_bundle(tmp_path_factory.mktemp("site"), "Hall 1")


@pytest.fixture
def dist(tmp_path) -> Path:
    d = tmp_path / "dist"
    d.mkdir()
    (d / "index.html").write_text("<!doctype html><title>t</title>")
    (d / "app.js").write_text("console.log(1)")
    return d


def test_the_build_writes_the_tiles(bundle):
    b = Bundle.open(bundle)  # the schema accepts panorama.tiles
    tiles = b.manifest["panorama"]["tiles"]
    assert tiles["levels"] and (bundle / tiles["base_url"] / "base.jpg").is_file()
    lv = tiles["levels"][-1]
    assert lv["width"] >= b.manifest["panorama"]["width"]


def test_slug():
    assert slug("Hall 1") == "hall-1"
    assert slug("../..") == "panorama"
    assert slug("A_b-C") == "a_b-c"


def test_site_json_of_a_single_bundle(bundle, dist):
    site = assemble(bundle, dist)
    try:
        doc = json.loads(site.site_json)
        assert doc["start"] == "hall-1" and doc["map"] is None and doc["links"] == []
        assert doc["panoramas"][0]["bundle"] == "p/hall-1/"
        assert doc["panoramas"][0]["hotspots"] == []
    finally:
        site.close()


def test_only_usable_hotspots_reach_the_site(tmp_path, bundle, dist):
    b = tmp_path / "b"
    shutil.copytree(bundle, b)
    write_tone(b / "media" / "a.wav")
    add_hotspots(
        b,
        [
            {"id": "ok", "kind": "link", "panorama_xy": [1, 2], "url": "https://x.org/"},
            {"id": "js", "kind": "link", "panorama_xy": [1, 2], "url": "javascript:alert(1)"},
            {"id": "ftp", "kind": "link", "panorama_xy": [1, 2], "url": "ftp://x.org/"},
            {"id": "m", "kind": "media", "panorama_xy": [1, 2], "media": "media/a.wav"},
            {"id": "up", "kind": "media", "panorama_xy": [1, 2], "media": "../secret.mp4"},
            {"id": "abs", "kind": "media", "panorama_xy": [1, 2], "media": "/etc/passwd"},
            {"id": "t", "kind": "travel", "panorama_xy": [1, 2], "target": "b"},
        ],
    )
    site = assemble(b, dist)
    try:
        got = [h["id"] for h in json.loads(site.site_json)["panoramas"][0]["hotspots"]]
        assert got == ["ok", "m", "t"]
    finally:
        site.close()


class _Server:
    def __init__(self, site):
        self.site = site
        self.server = make_server(site)
        self.port = self.server.server_address[1]
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def get(self, raw_path: str, method: str = "GET"):
        conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=10)
        conn.putrequest(method, raw_path, skip_host=False, skip_accept_encoding=True)
        conn.endheaders()
        r = conn.getresponse()
        body = r.read()
        conn.close()
        return r.status, body, r

    def close(self):
        self.server.shutdown()
        self.server.server_close()
        self.site.close()


def test_the_server_serves_the_site_and_nothing_else(tmp_path, bundle, dist):
    b = tmp_path / "b"
    shutil.copytree(bundle, b)
    secret = tmp_path / "secret.txt"
    secret.write_text("secret")
    os.symlink(secret, b / "link.txt")  # a link out of the bundle is not followed
    srv = _Server(assemble(b, dist))
    try:
        assert srv.get("/")[0] == 200 and srv.get("/")[1].startswith(b"<!doctype")
        status, body, r = srv.get("/site.json")
        assert status == 200 and json.loads(body)["start"] == "b"
        assert r.getheader("Content-Type").startswith("application/json")
        assert "default-src 'self'" in r.getheader("Content-Security-Policy")
        status, body, _ = srv.get("/p/b/manifest.json")
        assert status == 200 and json.loads(body)["format"] == "dmpano-bundle"
        assert srv.get("/p/b/tiles/panorama/base.jpg")[0] == 200
        assert srv.get("/app.js")[0] == 200
        assert srv.get("/app.js", "HEAD")[0] == 200
        refused = [
            "/../secret.txt",
            "/p/b/../../secret.txt",
            "/p/b/%2e%2e/%2e%2e/secret.txt",
            "/%2e%2e/%2e%2e/etc/passwd",
            "/p/b/%2E%2E%2F%2E%2E%2Fsecret.txt",
            "/p/b/..%5c..%5csecret.txt",
            "//etc/passwd",
            "/p/b//etc/passwd",
            "/p/b/%2Fetc%2Fpasswd",
            "/etc/passwd",
            str(secret),
            "/p/b/link.txt",
            "/p/nope/manifest.json",
            "/map/x.png",
            "/p/b/./manifest.json",
            "/p/b/%00",
            "/p/b/%ff",
            "/p/b/",
            "/p",
            "http://127.0.0.1/etc/passwd",
        ]
        for raw in refused:
            status, body, _ = srv.get(raw)
            assert status == 404, raw
            assert b"secret" not in body and b"root:" not in body, raw
        assert srv.get("/", "POST")[0] == 501
    finally:
        srv.close()


def test_export_writes_the_served_tree_atomically(tmp_path, bundle, dist, monkeypatch):
    site = assemble(bundle, dist)
    try:
        out = export_site(site, tmp_path / "site")
        files = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
        urls = {url.lstrip("/") for url, _ in site.files()}
        packed = {f for f in files if f.endswith(".gz")}
        assert files - packed == urls
        assert {"index.html", "app.js", "site.json", "p/hall-1/manifest.json"} <= files
        # text of 1 kB or more has its gzip beside it (for nginx's gzip_static and the like)
        for f in sorted(urls):
            text = f.endswith((".json", ".html", ".js", ".css"))
            if text and (out / f).stat().st_size >= 1024:
                assert gzip.decompress((out / (f + ".gz")).read_bytes()) == (out / f).read_bytes()
            else:
                assert f + ".gz" not in packed, f
        assert "p/hall-1/manifest.json.gz" in packed and "p/hall-1/panorama.jpg.gz" not in packed
        assert json.loads((out / "site.json").read_bytes()) == site.site_doc
        with pytest.raises(OutputError, match="exists"):
            export_site(site, out)
        # a failure midway leaves the old export as it was and no temporary folder
        (out / "marker").write_text("old")

        def broken():
            yield "/index.html", dist / "index.html"
            raise OSError("disk full")

        monkeypatch.setattr(site, "files", broken)
        with pytest.raises(OutputError, match="disk full; check the free space"):
            export_site(site, out, force=True)
        assert (out / "marker").read_text() == "old"
        assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []
        monkeypatch.undo()
        export_site(site, out, force=True)
        assert not (out / "marker").exists() and (out / "site.json").is_file()
    finally:
        site.close()


def test_the_viewer_gets_the_manifest_it_reads_and_not_the_rest(tmp_path, bundle, dist):
    b = tmp_path / "b"
    shutil.copytree(bundle, b)
    m = json.loads((b / "manifest.json").read_text())
    # an object track, its frames as dmpano.dynamic writes them (contours are the bulk)
    sprite = "objects/1/0000.png"
    (b / "objects" / "1").mkdir(parents=True)
    shutil.copy(b / m["panorama"]["image"], b / sprite)
    frames = [
        {
            "index": f["index"],
            "contour": [[float(k), float(k % 7)] for k in range(400)],
            "bbox": [1, 2, 30, 40],
            "sprite": sprite,
            "sprite_origin": [1.0, 2.0],
            "panorama_xy": [100.0 + i, 50.0],
            "panorama_bbox": [90.0 + i, 30.0, 110.0 + i, 70.0],
        }
        for i, f in enumerate(m["frames"][:40])
    ]
    m["objects"]["tracks"] = [{"id": 1, "frames": frames}]
    (b / "manifest.json").write_text(json.dumps(m))
    Bundle.open(b)  # still a valid bundle
    site = assemble(b, dist)
    try:
        raw = site.resolve("/p/b/manifest.json")
        served = json.loads(raw)
    finally:
        site.close()
    assert len(raw) * 5 < len((b / "manifest.json").read_bytes())
    assert served["panorama"] == m["panorama"] and served["zoom_spots"] == m["zoom_spots"]
    assert served["frames"] == [{"index": f["index"]} for f in m["frames"]]
    assert served["source"] == {"fps": m["source"]["fps"]}
    track = served["objects"]["tracks"][0]
    assert track["id"] == 1 and len(track["frames"]) == 40
    assert track["frames"][3] == {
        k: frames[3][k] for k in ("index", "sprite", "panorama_xy", "panorama_bbox")
    }
    assert served["build"] == {k: m["build"][k] for k in ("created", "dmpano_version")}


def test_a_bundle_without_tiles_gets_them_for_the_session(tmp_path, bundle, dist):
    b = tmp_path / "old"
    shutil.copytree(bundle, b)
    shutil.rmtree(b / "tiles")
    m = json.loads((b / "manifest.json").read_text())
    del m["panorama"]["tiles"]
    (b / "manifest.json").write_text(json.dumps(m))
    site = assemble(b, dist)
    try:
        served = json.loads(site.resolve("/p/old/manifest.json"))
        tiles = served["panorama"]["tiles"]
        assert isinstance(site.resolve(f"/p/old/{tiles['base_url']}/base.jpg"), Path)
        assert not (b / "tiles").exists()  # the bundle itself is untouched
    finally:
        site.close()


@pytest.mark.parametrize("which", ["base.jpg", "a tile of the finest level"])
def test_a_bundle_missing_a_tile_is_refused_with_its_name(tmp_path, bundle, dist, which):
    b = tmp_path / "b"
    shutil.copytree(bundle, b)
    tiles = json.loads((b / "manifest.json").read_text())["panorama"]["tiles"]
    folder = b / tiles["base_url"]
    if which == "base.jpg":
        gone = folder / tiles["base"]["image"]
    else:
        k = len(tiles["levels"]) - 1
        gone = sorted((folder / str(k)).glob("*.jpg"))[-1]
    gone.unlink()
    name = gone.relative_to(b).as_posix()
    with pytest.raises(InputError, match=f"names {re.escape(name)}, which does not exist"):
        assemble(b, dist)


def test_the_commands(tmp_path, bundle, dist):
    env = {**os.environ, "DMPANO_VIEWER_DIST": str(dist), "PYTHONPATH": str(ROOT / "src")}
    out = tmp_path / "site"
    r = subprocess.run(
        [sys.executable, "-m", "dmpano", "export", str(bundle), "-o", str(out)],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert (out / "p" / "hall-1" / "manifest.json").is_file()
    r = subprocess.run(
        [sys.executable, "-m", "dmpano", "export", str(tmp_path), "-o", str(tmp_path / "x")],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode != 0 and "neither a bundle" in r.stderr
    p = subprocess.Popen(
        [sys.executable, "-m", "dmpano", "view", str(bundle), "--port", "0"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = p.stdout.readline()
        assert "http://127.0.0.1:" in line, line
        port = int(line.split("http://127.0.0.1:")[1].split("/")[0])
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        conn.request("GET", "/site.json")
        assert json.loads(conn.getresponse().read())["start"] == "hall-1"
        conn.close()
    finally:
        p.terminate()
        p.communicate(timeout=20)
