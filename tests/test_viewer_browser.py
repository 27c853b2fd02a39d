"""The viewer in a real browser (Debian's Chromium driven by Playwright), against a tour built
from small synthetic sweeps (see viewer_fixtures.py).

Skipped, with the reason, when Chromium, the ``playwright`` package or the built viewer
(``viewer/dist``, made by ``make setup``) is missing. Assertions go through the page's
``window.dmpano`` test hook (viewer state in the bundle's conventions) and its events;
screenshots land in the test's tmp folder (and a few in $DMPANO_SHOTS when set).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import shutil
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from dmpano.view.site import assemble

from conftest import skip_browser as _skip
from viewer_fixtures import HOSTILE, LINK_URL, make_tour, unpadded_copy

pytestmark = pytest.mark.browser

# the session's Chromium is conftest.py's `browser` fixture (shared with
# test_viewer_watch.py: Playwright runs one sync session per process)


@pytest.fixture(scope="session")
def tour(tmp_path_factory) -> Path:
    return make_tour(tmp_path_factory.mktemp("viewer"))


class Served:
    """A site served on 127.0.0.1 in a thread."""

    def __init__(self, source):
        from dmpano.view.server import make_server

        self.site = assemble(source)
        self.server = make_server(self.site)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def close(self):
        self.server.shutdown()
        self.server.server_close()
        self.site.close()


@pytest.fixture(scope="session")
def served(tour):
    s = Served(tour)
    yield s
    s.close()


def wait_for(page, expr: str, timeout: float = 20.0):
    """Poll a JS expression until truthy (the page's CSP forbids Playwright's own eval-based
    waiting); returns its value."""
    end = time.monotonic() + timeout
    while True:
        value = page.evaluate(expr)
        if value:
            return value
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {expr}")
        time.sleep(0.05)


class Page:
    """A fresh page on the site with its console errors collected."""

    def __init__(self, browser, url, tmp_path, width=1000, height=600):
        self.context = browser.new_context(viewport={"width": width, "height": height})
        self.page = self.context.new_page()
        self.errors: list[str] = []
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        self.page.on("pageerror", lambda e: self.errors.append(f"pageerror: {e}"))
        self.tmp = tmp_path
        self.page.goto(url)
        wait_for(self.page, "!!(window.dmpano && window.dmpano.ready)")

    def js(self, expr: str):
        return self.page.evaluate(expr)

    def shot(self, name: str) -> np.ndarray:
        path = self.tmp / f"{name}.png"
        data = self.page.screenshot(path=str(path))
        shots = os.environ.get("DMPANO_SHOTS")
        if shots:
            Path(shots).mkdir(parents=True, exist_ok=True)
            shutil.copy(path, Path(shots) / path.name)
        return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)

    def settle(self, seconds: float = 0.4):
        time.sleep(seconds)

    def click_pano(self, x: float, y: float):
        pos = self.js(f"dmpano.screenOfPano({x}, {y})")
        size = self.page.viewport_size
        assert pos is not None, "the point is not in view"
        assert 0 <= pos["x"] < size["width"] and 0 <= pos["y"] < size["height"], pos
        self.page.mouse.click(pos["x"], pos["y"])

    def close(self):
        self.context.close()


@pytest.fixture
def page(browser, served, tmp_path):
    p = Page(browser, served.url, tmp_path)
    yield p
    p.close()


def manifest(tour: Path, name: str = "hall") -> dict:
    return json.loads((tour / "bundles" / name / "manifest.json").read_text())


def yaw_diff(a: float, b: float) -> float:
    """Signed a - b in (-180, 180]."""
    return (a - b + 180) % 360 - 180


def test_page_loads_without_console_errors(page):
    page.settle(1.0)
    img = page.shot("loaded")
    assert page.errors == []
    assert page.js("dmpano.errors") == []
    assert page.js("dmpano.current()") == "hall"
    # the panorama is drawn: the middle of the view is not black
    h, w = img.shape[:2]
    assert img[h // 3 : 2 * h // 3, w // 3 : 2 * w // 3].mean() > 40


def test_view_stays_inside_the_cylinder(page, tour):
    m = manifest(tour)
    lo, hi = m["panorama"]["tiles"]["pitch_range_deg"]
    assert page.js("dmpano.vFovDeg()") <= hi - lo
    # pitching far up is clamped so that the top of the view stays inside the band
    page.js("dmpano.rotateTo(0, 80)")
    page.settle()
    top = page.js("dmpano.pitchDeg()") + page.js("dmpano.vFovDeg()") / 2
    assert top <= hi + 0.01


def test_drag_changes_the_yaw(page):
    y0 = page.js("dmpano.yawDeg()")
    page.page.mouse.move(700, 300)
    page.page.mouse.down()
    for x in range(700, 399, -20):
        page.page.mouse.move(x, 300)
    page.page.mouse.up()
    page.settle(0.8)
    y1 = page.js("dmpano.yawDeg()")
    # dragging the image to the left turns the view to the right (larger yaw)
    assert yaw_diff(y1, y0) > 10


def test_arrow_keys_turn_the_view(page):
    y0 = page.js("dmpano.yawDeg()")
    page.page.mouse.click(500, 200)  # focus the viewer (a click on the panorama)
    page.page.keyboard.down("ArrowRight")
    time.sleep(0.6)
    page.page.keyboard.up("ArrowRight")
    page.settle(0.5)
    assert yaw_diff(page.js("dmpano.yawDeg()"), y0) > 3
    z0 = page.js("dmpano.zoom()")
    page.page.mouse.move(500, 250)
    page.page.mouse.wheel(0, -400)
    page.settle(0.6)
    assert page.js("dmpano.zoom()") > z0 + 3  # the wheel zooms in


def test_panning_past_360_wraps(page):
    page.js("dmpano.rotateTo(340)")
    page.settle()
    yaws = [page.js("dmpano.yawDeg()")]
    for _ in range(3):
        page.page.mouse.move(700, 300)
        page.page.mouse.down()
        for x in range(700, 399, -30):
            page.page.mouse.move(x, 300)
        page.page.mouse.up()
        page.settle(0.6)
        yaws.append(page.js("dmpano.yawDeg()"))
    steps = [yaw_diff(b, a) for a, b in itertools.pairwise(yaws)]
    assert all(s > 5 for s in steps), yaws
    assert sum(steps) > 20 + 0.5, yaws  # went through yaw 0 ...
    assert all(0 <= y < 360 for y in yaws) and yaws[-1] < 180, yaws  # ... and wrapped
    page.js("dmpano.rotateTo(0)")
    page.settle(0.8)
    img = page.shot("seam_yaw0")
    h, w = img.shape[:2]
    # the seam is at the centre: no black column there
    band = img[h // 3 : 2 * h // 3, w // 2 - 3 : w // 2 + 3]
    assert band.mean() > 40


def test_zoom_spot_click_shows_higher_resolution_levels(page, tour):
    spot = manifest(tour)["zoom_spots"][0]
    x0, y0, x1, y1 = spot["panorama_rect"]
    w = manifest(tour)["panorama"]["width"]
    # the spot out of view: none of its levels
    page.js(f"dmpano.rotateTo({360 * x0 / w - 90})")
    page.settle()
    assert page.js("dmpano.zoomSpots.shownLevels()") == []
    # the view's centre just left of the spot, the spot in view: its levels show (this
    # small panorama is magnified on screen at any zoom), not only once centred
    page.js(f"dmpano.rotateTo({360 * x0 / w - 8})")
    wait_for(page.page, "dmpano.zoomSpots.shownLevels().length >= 1")
    page.shot("zoom_before")
    page.click_pano((x0 + x1) / 2, (y0 + y1) / 2)
    levels = wait_for(
        page.page, "dmpano.zoomSpots.shownLevels().length >= 2 && dmpano.zoomSpots.shownLevels()"
    )
    page.settle(0.8)
    page.shot("zoom_after")
    by_level = {lv["level"]: lv for lv in levels}
    for i, lv in enumerate(spot["levels"]):
        got = by_level[i]
        assert got["spot"] == spot["id"]
        assert got["naturalWidth"] == lv["width"]
        # more pixels than the panorama has over the same rectangle
        assert got["naturalWidth"] > 1.5 * got["rectWidth"]
    # the view went to the spot
    assert page.js("dmpano.zoom()") > 10
    # zooming back out removes the levels
    page.js("dmpano.viewer.zoom(0)")
    page.js("dmpano.rotateTo(0)")
    wait_for(page.page, "dmpano.zoomSpots.shownLevels().length === 0")


def test_centring_the_view_on_a_zoom_spot_shows_its_levels(page, tour):
    m = manifest(tour)
    spot = m["zoom_spots"][0]
    x0, _, x1, _ = spot["panorama_rect"]
    # the screen samples this small panorama more finely than it holds, at any zoom:
    # with the view's centre inside the spot, every level is wanted
    assert page.js("dmpano.zoomSpots.neededScale()") > max(lv["scale"] for lv in spot["levels"])
    assert page.js("dmpano.zoomSpots.shownLevels()") == []
    page.js(f"dmpano.rotateTo({360 * ((x0 + x1) / 2 + 0.5) / m['panorama']['width']})")
    levels = wait_for(
        page.page, "dmpano.zoomSpots.shownLevels().length >= 2 && dmpano.zoomSpots.shownLevels()"
    )
    assert sorted(lv["level"] for lv in levels) == [0, 1]


def test_sprites_play_along_the_manifest_tracks(page, tour):
    wait_for(page.page, "dmpano.dynamic.allLoaded()")  # a frame shows once decoded
    frames = manifest(tour)["objects"]["tracks"][0]["frames"]
    assert page.js("dmpano.dynamic.range()") == [frames[0]["index"], frames[-1]["index"]]
    for k in (0, 4, 9):
        f = frames[k]
        t = f["index"] + 1 if k + 1 < len(frames) else f["index"]
        page.js(f"dmpano.dynamic.setTime({t})")
        pos = page.js("dmpano.dynamic.positions()")
        assert len(pos) == 1 and pos[0]["id"] == 1
        assert pos[0]["index"] == f["index"]
        assert pos[0]["panorama_bbox"] == pytest.approx(f["panorama_bbox"])
    # across a gap longer than the tracker bridges (a track joined after the object was
    # met again) the sprite is hidden, not frozen at its old place
    page.js(f"dmpano.dynamic.setTime({frames[-2]['index'] + 6})")
    assert page.js("dmpano.dynamic.positions()") == []
    page.js(f"dmpano.dynamic.setTime({frames[-1]['index']})")
    assert [p["index"] for p in page.js("dmpano.dynamic.positions()")] == [frames[-1]["index"]]
    # on screen: the sprite (a red disc) is drawn at its panorama position
    f = frames[9]
    page.js(f"dmpano.dynamic.setTime({f['index']})")
    cx, cy = f["panorama_xy"]
    w = manifest(tour)["panorama"]["width"]
    page.js(f"dmpano.rotateTo({360 * (cx + 0.5) / w})")
    page.settle(0.8)
    img = page.shot("sprite")
    pt = page.js(f"dmpano.screenOfPano({cx}, {cy})")
    b, g, r = img[round(pt["y"]), round(pt["x"])].astype(int)
    assert r > 180 and g < 220 and b < 90, (b, g, r)
    # playing advances the clock and moves the sprite
    page.js(f"dmpano.dynamic.setTime({frames[0]['index']})")
    x_before = page.js("dmpano.dynamic.positions()[0].panorama_xy[0]")
    page.js("dmpano.dynamic.setSpeed(1); dmpano.dynamic.play()")
    page.settle(0.8)
    page.js("dmpano.dynamic.pause()")
    assert page.js("dmpano.dynamic.time()") > frames[0]["index"] + 5
    assert page.js("dmpano.dynamic.positions()[0].panorama_xy[0]") > x_before
    # the controls: play / pause button, time slider, speed
    pg = page.page
    pg.click(".dmp-play")
    assert page.js("dmpano.dynamic.isPlaying()") is True
    pg.click(".dmp-play")
    assert page.js("dmpano.dynamic.isPlaying()") is False
    pg.locator(".dmp-time").fill(str(frames[6]["index"]))
    assert page.js("dmpano.dynamic.time()") == frames[6]["index"]
    assert page.js("dmpano.dynamic.positions()[0].index") == frames[6]["index"]
    pg.select_option(".dmp-speed", "2")
    assert page.js("dmpano.dynamic.getSpeed()") == 2
    # clicking the sprite follows it
    f = frames[5]
    page.js(f"dmpano.dynamic.setTime({f['index']})")
    page.js(f"dmpano.rotateTo({360 * (f['panorama_xy'][0] + 0.5) / w + 8})")
    page.settle(0.8)
    page.click_pano(*f["panorama_xy"])
    wait_for(page.page, "dmpano.dynamic.followedId() === 1")
    g = frames[8]
    page.js(f"dmpano.dynamic.setTime({g['index']})")
    page.settle(0.5)
    want = 360 * (g["panorama_xy"][0] + 0.5) / w
    assert abs(yaw_diff(page.js("dmpano.yawDeg()"), want)) < 0.5


def _hotspot(tour, hid):
    doc = json.loads((tour / "bundles" / "hall" / "hotspots.json").read_text())
    return next(h for h in doc["hotspots"] if h["id"] == hid)


def _face(page, tour, h):
    w = manifest(tour)["panorama"]["width"]
    page.js(f"dmpano.rotateTo({360 * (h['panorama_xy'][0] + 0.5) / w})")
    page.settle(0.8)


def test_link_hotspot_opens_its_url(page, tour):
    h = _hotspot(tour, "kiosk")
    page.context.route(
        "https://example.org/**",
        lambda route: route.fulfill(status=200, content_type="text/plain", body="ok"),
    )
    _face(page, tour, h)
    with page.context.expect_page() as popup:
        page.click_pano(*h["panorama_xy"])
    assert popup.value.url == LINK_URL
    assert page.js("dmpano.events.filter(e => e.type === 'link').map(e => e.url)") == [LINK_URL]
    # the javascript: link was dropped before it reached the page
    site = json.loads(
        page.js("JSON.stringify(dmpano.viewer.getPlugin('markers').getMarkers().map(m => m.id))")
    )
    assert "hotspot:kiosk" in site and "hotspot:bad-link" not in site


def test_media_hotspot_plays(page, tour):
    h = _hotspot(tour, "radio")
    _face(page, tour, h)
    page.click_pano(*h["panorama_xy"])
    wait_for(
        page.page,
        "dmpano.media.element && !dmpano.media.element.paused && "
        "dmpano.media.element.currentTime > 0.2",
    )
    assert page.js("dmpano.media.element.tagName") == "AUDIO"
    assert page.js("dmpano.media.element.src").endswith("/p/hall/media/tone.wav")
    page.shot("media")


def test_an_export_opened_as_a_file_says_how_to_open_it(browser, tour, tmp_path):
    from dmpano.view.export import export_site

    site = assemble(tour)
    try:
        out = export_site(site, tmp_path / "site")
    finally:
        site.close()
    context = browser.new_context(viewport={"width": 1000, "height": 600})
    try:
        page = context.new_page()
        page.goto((out / "index.html").resolve().as_uri())
        text = wait_for(page, "document.getElementById('title').textContent")
        assert "served over HTTP" in text and "python3 -m http.server" in text
        page.screenshot(path=str(tmp_path / "file_url.png"))
    finally:
        context.close()


def test_the_info_button_shows_the_build_summary_and_links_the_report(page, tour):
    m = manifest(tour)
    page.page.click(".psv-custom-button[title^='About this panorama']")
    wait_for(page.page, "dmpano.info.isOpen() && dmpano.info.reportUrl")
    text = page.js("document.getElementById('info').textContent")
    assert f"{len(m['frames'])} frames" in text and "closed 360° turn" in text
    assert f"{m['panorama']['width']} × {m['panorama']['height']} px" in text
    n = len(m["objects"]["tracks"])
    assert f"{n} moving object{'' if n == 1 else 's'}," in text
    href = page.js("document.querySelector('#info a').href")
    assert href.endswith("/p/hall/report.html")
    status = page.js(f"fetch({json.dumps(href)}).then(r => r.status)")
    assert status == 200
    page.shot("info")
    # the panel follows the panorama (yard's title and report), and the button closes it
    hall_title = page.js("document.querySelector('.dmp-info-title').textContent")
    page.js("dmpano.goto('yard')")
    wait_for(page.page, "dmpano.current() === 'yard'")
    wait_for(page.page, "(dmpano.info.reportUrl || '').endsWith('p/yard/report.html')")
    yard_title = page.js("document.querySelector('.dmp-info-title').textContent")
    assert yard_title != hall_title and yard_title == "Yard"
    page.page.click(".psv-custom-button[title^='About this panorama']")
    wait_for(page.page, "!dmpano.info.isOpen()")
    assert page.errors == []


def test_travel_closes_the_media_panel(page, tour):
    h = _hotspot(tour, "radio")
    _face(page, tour, h)
    page.click_pano(*h["panorama_xy"])
    wait_for(page.page, "dmpano.media.element && !dmpano.media.element.paused")
    page.js("dmpano.goto('yard')")
    wait_for(page.page, "dmpano.current() === 'yard'")
    assert page.js("document.getElementById('media').hidden") is True
    assert page.js("dmpano.media.element") is None
    assert page.js("document.querySelectorAll('#media audio, #media video').length") == 0


def test_fullscreen_takes_the_whole_application(page):
    page.page.click(".psv-fullscreen-button")
    wait_for(page.page, "document.fullscreenElement === document.body")
    page.settle(0.5)
    page.shot("fullscreen")
    # the title and hall's object timeline are still on screen, over the panorama
    for sel in ("#title", "#dynamic"):
        box = page.page.locator(sel).bounding_box()
        assert box is not None and box["width"] > 0 and box["height"] > 0, sel
    assert page.js("document.getElementById('dynamic').hidden") is False
    assert page.js("dmpano.viewer.isFullscreenEnabled()") is True
    page.page.click(".psv-fullscreen-button")
    wait_for(page.page, "document.fullscreenElement === null")
    assert page.errors == []


def test_a_strided_track_holds_its_sprite_until_its_next_registered_frame(browser, tour, tmp_path):
    """With the frame stride a slow pan's objects are found on the registered frames only,
    a few input frames apart, the frames between interpolated: the sprite holds until the
    next registered frame, where it used to vanish after MAX_SKIP + 1 input frames."""
    copy = tmp_path / "tour"
    shutil.copytree(tour, copy)
    path = copy / "bundles" / "hall" / "manifest.json"
    m = json.loads(path.read_text())
    track = m["objects"]["tracks"][0]
    kept = track["frames"][:10:2]  # sprites 6 frames apart (the tour's are 3 apart)
    assert [f["index"] for f in kept] == list(range(kept[0]["index"], kept[-1]["index"] + 1, 6))
    track["frames"] = kept
    registered = {f["index"] for f in kept}
    for fr in m["frames"]:
        if kept[0]["index"] < fr["index"] < kept[-1]["index"] and fr["index"] not in registered:
            fr["status"], fr["in_panorama"] = "interpolated", False
    path.write_text(json.dumps(m))
    site = Served(copy)
    p = Page(browser, site.url, tmp_path)
    try:
        wait_for(p.page, "dmpano.dynamic.allLoaded()")
        f = kept[1]
        p.js(f"dmpano.dynamic.setTime({f['index'] + 5})")
        assert [q["index"] for q in p.js("dmpano.dynamic.positions()")] == [f["index"]]
        p.js(f"dmpano.dynamic.setTime({f['index'] + 6})")
        assert [q["index"] for q in p.js("dmpano.dynamic.positions()")] == [kept[2]["index"]]
        assert p.errors == []
    finally:
        p.close()
        site.close()


def test_space_plays_and_pauses_the_objects(page):
    assert page.js("dmpano.dynamic.isPlaying()") is False
    page.page.keyboard.press(" ")
    wait_for(page.page, "dmpano.dynamic.isPlaying()")
    t0 = page.js("dmpano.dynamic.time()")
    page.settle(0.6)
    assert page.js("dmpano.dynamic.time()") != t0  # it plays
    page.page.keyboard.press(" ")
    wait_for(page.page, "!dmpano.dynamic.isPlaying()")


def test_travel_hotspot_switches_panorama_and_map(page, tour):
    h = _hotspot(tour, "to-yard")
    assert page.js("dmpano.mapCenter()") == {"x": 100, "y": 150}
    _face(page, tour, h)
    page.click_pano(*h["panorama_xy"])
    wait_for(page.page, "dmpano.current() === 'yard'")
    page.settle(1.5)
    page.shot("travel_yard")
    assert page.js("dmpano.mapCenter()") == {"x": 300, "y": 150}
    assert abs(yaw_diff(page.js("dmpano.yawDeg()"), h["target_yaw_deg"])) < 1.0
    # yard has no objects: the playback bar is hidden, hall's sprite is gone
    assert page.js("dmpano.dynamic.positions()") == []
    assert page.js("document.getElementById('dynamic').hidden") is True
    assert page.errors == []


def test_hostile_title_stays_text(page, tour):
    page.settle(0.5)
    assert page.js("window.__pwned") is None
    assert page.js("document.getElementById('title').textContent") == HOSTILE
    assert page.js("document.querySelectorAll('img[src=\"x\"]').length") == 0
    caption = page.js("document.querySelector('.psv-caption-content').textContent")
    assert HOSTILE in caption
    # the hot spot's tooltip shows the title as text too
    _face(page, tour, _hotspot(tour, "kiosk"))
    page.js("dmpano.viewer.getPlugin('markers').showMarkerTooltip('hotspot:kiosk')")
    page.settle(0.3)
    tip = page.js("document.querySelector('.psv-tooltip-content').textContent")
    assert HOSTILE in tip and "<b>not bold</b>" in tip
    assert page.js("document.querySelectorAll('.psv-tooltip-content b').length") == 0
    page.shot("hostile")


@pytest.mark.slow
def test_time_to_first_view_of_a_12000_pixel_panorama(browser, tour, tmp_path):
    """Not a timing assertion: prints the time to the first view (target < 1.5 s)."""
    from viewer_fixtures import big_bundle

    bundle = big_bundle(tour / "bundles" / "yard", tmp_path / "big", width=12000)
    served = Served(bundle)
    try:
        times, sharp = [], []
        doc = json.loads((bundle / "manifest.json").read_text())
        levels = doc["panorama"]["tiles"]["levels"]
        for _ in range(3):
            p = Page(browser, served.url, tmp_path, width=1280, height=720)
            times.append(p.js("dmpano.firstViewMs"))
            assert p.errors == []
            p.settle(1.5)
            # when the last tile of the view had arrived (resource timing, ms from navigation)
            sharp.append(
                p.js(
                    "Math.max(...performance.getEntriesByType('resource')"
                    ".filter(e => e.name.includes('/tiles/')).map(e => e.responseEnd))"
                )
            )
            p.shot("big_12000")
            p.close()
        print(
            f"\ntime to first view, 12000 px panorama ({len(levels)} tile levels): "
            + ", ".join(f"{t:.0f} ms" for t in times)
            + "; view's tiles all loaded at "
            + ", ".join(f"{t:.0f} ms" for t in sharp)
        )
        assert all(math.isfinite(t) and t > 0 for t in times)
    finally:
        served.close()


def test_gallery_lists_the_tour(page):
    names = page.js(
        "[...document.querySelectorAll('.psv-gallery-item')].map(e => e.dataset.psvGalleryItem)"
    )
    assert sorted(names) == ["hall", "yard"]


#: whether the address's yaw is YAW degrees (to 0.05°, modulo 360)
URL_YAW_IS = (
    "(() => { const y = Number(new URLSearchParams(location.search).get('yaw'));"
    " return location.search.includes('yaw=') && Math.abs((((y - (YAW)) % 360) + 540) % 360 - 180)"
    " < 0.05; })()"
)


def test_a_deep_link_opens_its_view_and_the_url_follows_the_view(browser, served, tmp_path):
    # the tour starts on hall, facing yaw 0; the link names yard and a view of it (these
    # small panoramas hold no more pixels than the widest view shows: no zoom, no pitch)
    p = Page(browser, served.url + "?pano=yard&yaw=40", tmp_path)
    try:
        wait_for(p.page, "dmpano.current() === 'yard'")
        assert p.js("dmpano.mapCenter()") == {"x": 300, "y": 150}
        assert abs(yaw_diff(p.js("dmpano.yawDeg()"), 40.0)) < 0.5
        p.shot("deep_link_yard")
        # the address follows the view (debounced), ready to be copied
        p.js("dmpano.rotateTo(-75)")
        wait_for(p.page, URL_YAW_IS.replace("YAW", "-75"))
        q = p.js("Object.fromEntries(new URLSearchParams(location.search))")
        assert q["pano"] == "yard" and abs(yaw_diff(float(q["yaw"]), -75.0)) < 0.05
        assert p.errors == []
    finally:
        p.close()
    # that address opens the same view again; the same after # (a batch's older links)
    for url in (
        served.url + "?" + "&".join(f"{k}={v}" for k, v in q.items()),
        served.url + "#pano=yard",
    ):
        p = Page(browser, url, tmp_path)
        try:
            wait_for(p.page, "dmpano.current() === 'yard'")
            if "?" in url:
                assert abs(yaw_diff(p.js("dmpano.yawDeg()"), -75.0)) < 0.5
        finally:
            p.close()
    # the objects' time: hall's sprites at input frame 6
    p = Page(browser, served.url + "?pano=hall&t=6", tmp_path)
    try:
        wait_for(p.page, "dmpano.current() === 'hall'")
        assert p.js("dmpano.dynamic.time()") == 6
    finally:
        p.close()
    # an id that is no panorama, or values that are no numbers: the tour's start, as usual
    p = Page(browser, served.url + "?pano=nowhere&yaw=abc&zoom=", tmp_path)
    try:
        wait_for(p.page, "dmpano.current() === 'hall'")
        assert abs(yaw_diff(p.js("dmpano.yawDeg()"), 0.0)) < 0.5
        assert p.errors == []
    finally:
        p.close()


@pytest.fixture(scope="module")
def big(tour, tmp_path_factory) -> Path:
    """yard's panorama resampled to 12000 pixels: room to zoom and to look up and down."""
    from viewer_fixtures import big_bundle

    return big_bundle(tour / "bundles" / "yard", tmp_path_factory.mktemp("big") / "b")


def test_a_deep_link_sets_pitch_and_zoom_and_the_url_keeps_them(browser, big, tmp_path):
    served = Served(big)
    try:
        p = Page(browser, served.url + "?yaw=40&pitch=2&zoom=30", tmp_path)
        try:
            assert abs(yaw_diff(p.js("dmpano.yawDeg()"), 40.0)) < 0.5
            assert abs(p.js("dmpano.pitchDeg()") - 2.0) < 0.5
            assert abs(p.js("dmpano.zoom()") - 30.0) < 0.5
            fov = p.js("dmpano.vFovDeg()")
            p.js("dmpano.rotateTo(-75, 1)")
            wait_for(p.page, "location.search.includes('pitch=1.00')")
            q = p.js("Object.fromEntries(new URLSearchParams(location.search))")
            assert abs(float(q["pitch"]) - 1.0) < 0.05 and abs(float(q["zoom"]) - 30.0) < 0.5
            assert p.errors == []
        finally:
            p.close()
        p = Page(browser, served.url + "?" + "&".join(f"{k}={v}" for k, v in q.items()), tmp_path)
        try:  # the same view again, the same field of view
            assert abs(yaw_diff(p.js("dmpano.yawDeg()"), -75.0)) < 0.5
            assert abs(p.js("dmpano.pitchDeg()") - 1.0) < 0.5
            assert abs(p.js("dmpano.vFovDeg()") - fov) < 0.05
        finally:
            p.close()
    finally:
        served.close()


@pytest.fixture(scope="module")
def partial(tmp_path_factory):
    from viewer_fixtures import build_bundle

    b = build_bundle(tmp_path_factory.mktemp("partial"), "pan", seed=3, pan_deg=120.0)
    s = Served(b)
    yield b, s
    s.close()


def test_a_partial_panorama_is_bounded_to_its_span(browser, partial, tmp_path):
    bundle, served = partial
    m = json.loads((bundle / "manifest.json").read_text())
    assert not m["panorama"]["wraps"]
    span = m["panorama"]["tiles"]["yaw_range_deg"][1]
    p = Page(browser, served.url, tmp_path)
    try:
        assert p.errors == []
        assert abs(p.js("dmpano.yawDeg()") - span / 2) < 1.0  # opens at the middle
        hfov = p.js("dmpano.viewer.dataHelper.vFovToHFov(dmpano.vFovDeg())")
        for direction in (1, -1):
            for _ in range(4):
                p.page.mouse.move(500, 300)
                p.page.mouse.down()
                for x in range(500, 500 + direction * 400, direction * 40):
                    p.page.mouse.move(x, 300)
                p.page.mouse.up()
                p.settle(0.5)
                yaw = p.js("dmpano.yawDeg()")
                # the view's edges stay inside [0, span]
                assert hfov / 2 - 0.5 <= yaw <= span - hfov / 2 + 0.5, (yaw, span, hfov)
            p.shot(f"partial_{'left' if direction > 0 else 'right'}")
        assert p.errors == []
    finally:
        p.close()


def test_a_tour_link_travels_and_sets_the_arrival_yaw(page, tour):
    doc = json.loads((tour / "tour.json").read_text())
    link = next(lk for lk in doc["links"] if lk["from"] == "hall")
    # the link's arrow points where the tour says the other panorama is
    arrows = page.js(
        "dmpano.viewer.getPlugin('virtual-tour').getCurrentNode().links"
        ".map(l => ({to: l.nodeId, yaw: l.position.yaw}))"
    )
    assert [a["to"] for a in arrows] == ["yard"]
    assert abs(yaw_diff(math.degrees(arrows[0]["yaw"]) - 180, link["yaw_deg"])) < 1e-6
    # what a click on the arrow does (the plugin's own handler): follow the link
    page.js(
        "(() => { const t = dmpano.viewer.getPlugin('virtual-tour');"
        " t.setCurrentNode('yard', null, t.getCurrentNode().links[0]); })()"
    )
    wait_for(page.page, "dmpano.current() === 'yard'")
    page.settle(1.0)
    assert abs(yaw_diff(page.js("dmpano.yawDeg()"), link["target_yaw_deg"])) < 1.0
    assert page.js("dmpano.mapCenter()") == {"x": 300, "y": 150}
    assert page.errors == []


@pytest.fixture(scope="module")
def built_dmp(tmp_path_factory):
    """A bundle built by the whole pipeline from a 384x288 sweep with two walkers and a 2x
    zoom: the objects and the zoom spot are the stages' own, not fabricated."""
    from dmpano import build
    from dmpano.synth import SweepConfig, bundled_panorama, write_sweep

    work = tmp_path_factory.mktemp("built")
    cfg = SweepConfig(pan_speed_deg=2.5, n_sprites=2, zoom_segments=((0.5, 2.0),), seed=1)
    write_sweep(bundled_panorama(), work / "sweep", cfg, cylinder=False)
    out = work / "dmp"
    build(work / "sweep" / "sweep.mp4", out)
    s = Served(out)
    yield out, s
    s.close()


@pytest.mark.slow
def test_a_built_bundle_plays_its_own_objects_and_zoom_levels(browser, built_dmp, tmp_path):
    bundle, served = built_dmp
    m = json.loads((bundle / "manifest.json").read_text())
    tracks, spots = m["objects"]["tracks"], m["zoom_spots"]
    assert tracks and spots, (len(tracks), len(spots))
    p = Page(browser, served.url, tmp_path)
    try:
        assert p.errors == []
        wait_for(p.page, "dmpano.dynamic.allLoaded()")  # a frame shows once decoded
        long = max(tracks, key=lambda t: len(t["frames"]))
        f = long["frames"][len(long["frames"]) // 2]
        p.js(f"dmpano.dynamic.setTime({f['index']})")
        pos = {q["id"]: q for q in p.js("dmpano.dynamic.positions()")}
        assert long["id"] in pos
        assert pos[long["id"]]["panorama_bbox"] == pytest.approx(f["panorama_bbox"])
        w = m["panorama"]["width"]
        p.js(f"dmpano.rotateTo({360 * (f['panorama_xy'][0] + 0.5) / w})")
        p.settle(0.8)
        p.shot("built_sprite")
        # the zoom spot: clicking it shows a level of higher resolution than the panorama
        spot = spots[0]
        x0, y0, x1, y1 = spot["panorama_rect"]
        p.js(f"dmpano.rotateTo({360 * ((x0 + x1) / 2 + 0.5) / w})")
        p.settle(0.8)
        p.click_pano((x0 + x1) / 2, (y0 + y1) / 2)
        p.settle(1.0)
        p.shot("built_zoom")
        assert p.errors == []
    finally:
        p.close()


def _level_mismatch(browser, bundle: Path, tmp_path: Path, name: str) -> float:
    """The zoom spot's levels over the panorama: the mean difference (grey levels) between
    the view with them and without them, both blurred to a few pixels (the levels' finer
    detail is no difference), where they change the view: a misplaced, hard-edged or
    differently exposed level shows there."""
    m = json.loads((bundle / "manifest.json").read_text())
    spot = m["zoom_spots"][0]
    x0, _, x1, _ = spot["panorama_rect"]
    s = Served(bundle)
    p = Page(browser, s.url, tmp_path)
    try:
        p.js(f"dmpano.rotateTo({360 * ((x0 + x1) / 2 + 0.5) / m['panorama']['width']}, 0)")
        p.js("dmpano.viewer.zoom(40)")
        n = len(spot["levels"])
        wait_for(p.page, f"dmpano.zoomSpots.shownLevels().length === {n}")
        p.settle(1.0)
        on = p.shot(f"levels_{name}_on").astype(np.float32)
        ids = [f"zoomlvl:{spot['id']}:{i}" for i in range(n)]
        hide = "(id) => dmpano.viewer.getPlugin('markers').hideMarker(id)"
        p.js(f"{json.dumps(ids)}.forEach({hide})")
        p.settle(1.0)
        off = p.shot(f"levels_{name}_off").astype(np.float32)
        assert p.errors == []
    finally:
        p.close()
        s.close()
    where = np.abs(on - off).mean(axis=2) > 1
    assert where.mean() > 0.2  # the levels cover much of the view
    blur = [cv2.GaussianBlur(x, (0, 0), 4) for x in (on, off)]
    return float(np.abs(blur[0] - blur[1]).mean(axis=2)[where].mean())


@pytest.mark.slow
def test_zoom_levels_sit_seamlessly_on_the_panorama(browser, built_dmp, tmp_path):
    """The built bundle's zoom levels (their views: levelled, feathered, colour-matched)
    change the view only in detail; the same levels laid the old way (the frame stretched
    over its rectangle) visibly do."""
    bundle, _ = built_dmp
    old = tmp_path / "old"
    shutil.copytree(bundle, old)
    doc = json.loads((old / "manifest.json").read_text())
    for spot in doc["zoom_spots"]:
        for level in spot["levels"]:
            del level["view"]
    (old / "manifest.json").write_text(json.dumps(doc))
    ours = _level_mismatch(browser, bundle, tmp_path, "views")
    stretched = _level_mismatch(browser, old, tmp_path, "stretched")
    assert stretched > 8.0, stretched  # the check sees a misplaced level
    assert ours < 4.0, ours


# --- the error overlay (issue 16, item 10) ------------------------------------------------


@pytest.fixture(scope="module")
def exported(tour, tmp_path_factory) -> Path:
    """The tour's site written as a static folder (each test breaks a copy of it)."""
    from dmpano.view.export import export_site

    site = assemble(tour)
    try:
        return export_site(site, tmp_path_factory.mktemp("exported") / "site")
    finally:
        site.close()


class StaticServer:
    """A plain static web server (no dmpano checks) on a folder, in a thread."""

    def __init__(self, root: Path):
        import functools
        import http.server

        class Quiet(http.server.SimpleHTTPRequestHandler):
            def log_message(self, *args):
                pass

        handler = functools.partial(Quiet, directory=str(root))
        self.server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/"
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def close(self):
        self.server.shutdown()
        self.server.server_close()


def broken_site(exported: Path, tmp_path: Path, damage) -> tuple[Path, str]:
    """A copy of the exported site with ``damage(copy, start_bundle_folder)`` applied; the
    copy and the start bundle's URL prefix."""
    root = tmp_path / "site"
    shutil.copytree(exported, root)
    start = json.loads((root / "site.json").read_text())
    first = next(p for p in start["panoramas"] if p["id"] == start["start"])
    damage(root, root / first["bundle"])
    return root, first["bundle"]


def open_broken(browser, root: Path, tmp_path: Path, name: str) -> dict:
    """``root`` opened in a browser: the page's ``dmpanoProblems`` state once it reports a
    problem, whether the overlay shows, the page errors, and a screenshot in tmp_path."""
    served = StaticServer(root)
    context = browser.new_context(viewport={"width": 1000, "height": 600})
    try:
        page = context.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(served.url)
        wait_for(page, "window.dmpanoProblems.fatal || window.dmpanoProblems.missing.length")
        time.sleep(0.5)  # the rest of the view's requests
        state = page.evaluate("window.dmpanoProblems.state()")
        state["visible"] = page.evaluate("!document.getElementById('error').hidden")
        state["pageerrors"] = errors
        page.screenshot(path=str(tmp_path / f"{name}.png"))
        state["ready"] = page.evaluate("!!(window.dmpano && window.dmpano.ready)")
        return state
    finally:
        context.close()
        served.close()


def test_missing_tiles_are_named_and_the_panorama_stays(browser, exported, tmp_path):
    def damage(root, bundle):
        for tile in (bundle / "tiles").rglob("*_*.jpg"):
            tile.unlink()  # every tile, the base image kept

    root, bundle = broken_site(exported, tmp_path, damage)
    state = open_broken(browser, root, tmp_path, "missing_tiles")
    assert state["fatal"] is None and state["visible"], state
    assert state["missing"] and all(m["detail"] == "HTTP 404" for m in state["missing"])
    assert all(m["file"].startswith(bundle + "tiles/") for m in state["missing"]), state
    assert "could not be loaded" in state["text"] and "dmpano build" in state["text"]
    assert state["missing"][0]["file"] in state["text"]
    assert state["ready"]  # the base image still shows


def test_a_missing_base_image_stops_with_its_name(browser, exported, tmp_path):
    def damage(root, bundle):
        next((bundle / "tiles").rglob("base.jpg")).unlink()

    root, bundle = broken_site(exported, tmp_path, damage)
    state = open_broken(browser, root, tmp_path, "missing_base")
    fatal = state["fatal"]
    assert fatal is not None and state["visible"], state
    assert fatal["file"].startswith(bundle) and fatal["file"].endswith("/base.jpg"), fatal
    assert "HTTP 404" in fatal["message"] and "dmpano build" in fatal["fix"]
    assert fatal["file"] in state["text"]


def test_a_corrupt_manifest_is_named_not_a_raw_syntax_error(browser, exported, tmp_path):
    def damage(root, bundle):
        (bundle / "manifest.json").write_text('{"format": "dmpano-bundle", "frames": [')

    root, bundle = broken_site(exported, tmp_path, damage)
    state = open_broken(browser, root, tmp_path, "corrupt_manifest")
    fatal = state["fatal"]
    assert fatal == {
        "message": fatal["message"],
        "file": bundle + "manifest.json",
        "fix": fatal["fix"],
    }, state
    assert "not valid JSON" in fatal["message"] and "dmpano build" in fatal["fix"]
    assert "This panorama cannot be shown" in state["text"] and fatal["file"] in state["text"]
    assert not any("SyntaxError" in e for e in state["pageerrors"]), state["pageerrors"]


def test_a_missing_site_json_says_how_to_open_an_export(browser, exported, tmp_path):
    root, _ = broken_site(exported, tmp_path, lambda root, bundle: None)
    (root / "site.json").unlink()
    state = open_broken(browser, root, tmp_path, "missing_site_json")
    fatal = state["fatal"]
    assert fatal["file"] == "site.json" and "HTTP 404" in fatal["message"], state
    assert "dmpano export" in fatal["fix"] and "dmpano view" in fatal["fix"]


# --- accessibility (issue 16, item 11) ----------------------------------------------------

AXE = Path(__file__).resolve().parents[1] / "viewer" / "node_modules" / "axe-core" / "axe.min.js"


def axe_violations(page) -> list[dict]:
    """axe-core's serious and critical violations on the page (its rules: names, roles,
    contrast, focus)."""
    page.add_script_tag(path=str(AXE))
    found = page.evaluate(
        "axe.run(document, {resultTypes: ['violations']}).then(r => r.violations.map(v => ({"
        "id: v.id, impact: v.impact, help: v.help,"
        " nodes: v.nodes.map(n => n.target.join(' ')).slice(0, 5)})))"
    )
    return [v for v in found if v["impact"] in ("serious", "critical")]


@pytest.mark.parametrize("size", [(1000, 600), (390, 844)], ids=["desktop", "phone"])
def test_axe_finds_no_serious_violation(browser, served, tmp_path, size):
    if not AXE.is_file():
        _skip(f"axe-core is not installed ({AXE}); run `make setup`")
    context = browser.new_context(viewport={"width": size[0], "height": size[1]}, bypass_csp=True)
    try:
        page = context.new_page()
        page.goto(served.url)
        wait_for(page, "!!(window.dmpano && window.dmpano.ready)")
        time.sleep(0.5)
        bad = axe_violations(page)
        page.screenshot(path=str(tmp_path / "axe.png"))
        assert bad == [], json.dumps(bad, indent=1)
    finally:
        context.close()


def _tab_to(page, label_prefix: str, presses: int = 80) -> list[str]:
    """Press Tab until the focused element's accessible name starts with ``label_prefix``;
    the names met on the way (the last one the match)."""
    met = []
    for _ in range(presses):
        page.page.keyboard.press("Tab")
        name = page.js(
            "(document.activeElement && (document.activeElement.getAttribute('aria-label')"
            " || document.activeElement.title || document.activeElement.tagName)) || ''"
        )
        met.append(name)
        if name.startswith(label_prefix):
            return met
    raise AssertionError(f"Tab never reached {label_prefix!r}; met {met}")


def test_the_keyboard_reaches_and_opens_hot_spots_and_zoom_spots(page, tour):
    h = _hotspot(tour, "radio")
    _face(page, tour, h)
    met = _tab_to(page, "Play media: ")
    assert met[-1] == f"Play media: {h.get('title', h['id'])}"
    # a visible focus ring: the focused marker draws an outline
    outline = page.js("getComputedStyle(document.activeElement).outlineStyle")
    assert outline != "none"
    page.shot("focus_hotspot")
    page.page.keyboard.press("Enter")
    wait_for(page.page, "dmpano.media.element && !dmpano.media.element.paused")
    assert page.js("dmpano.events.filter(e => e.type === 'media').map(e => e.id)") == [h["id"]]

    spot = manifest(tour)["zoom_spots"][0]
    w = manifest(tour)["panorama"]["width"]
    page.js(
        f"dmpano.rotateTo({360 * (spot['panorama_rect'][0] + spot['panorama_rect'][2]) / 2 / w})"
    )
    page.js("dmpano.media.close()")
    page.settle(0.8)
    _tab_to(page, f"Zoom into spot {spot['id']}")
    assert page.js("dmpano.zoom()") == 0
    page.page.keyboard.press("Enter")
    # Enter zooms into the spot, as a click does, and its levels show
    wait_for(page.page, "dmpano.zoom() > 10 && dmpano.zoomSpots.shownLevels().length >= 1")


def test_the_keyboard_reaches_the_map_spots(page):
    assert page.js("dmpano.current()") == "hall"
    met = _tab_to(page, "Map: go to ")
    # one button per panorama on the map; focusing it lights its spot on the map
    names = [n for n in met if n.startswith("Map: go to ")]
    while len(names) < 2:
        page.page.keyboard.press("Tab")
        names.append(page.js("document.activeElement.getAttribute('aria-label') || ''"))
    node = page.js("document.activeElement.dataset.node")
    assert node == "yard", names
    assert page.js("getComputedStyle(document.activeElement).clipPath") in ("none", "")
    page.shot("focus_map_spot")
    page.page.keyboard.press("Enter")
    wait_for(page.page, "dmpano.current() === 'yard'")


def test_the_time_controls_are_named(page):
    names = page.js(
        "[...document.querySelectorAll('#dynamic button, #dynamic input, #dynamic select')]"
        ".map(e => e.getAttribute('aria-label'))"
    )
    assert names == ["Play the moving objects", "Time of the moving objects", "Playback speed"]
    page.page.keyboard.press("Space")
    assert page.js("document.querySelector('#dynamic button').getAttribute('aria-label')") == (
        "Pause the moving objects"
    )


# --- an honest zoom (issue 16, item 5) ----------------------------------------------------


def _cap_deg(height_px: float, pixels_per_radian: float) -> float:
    """The narrowest vertical field (degrees) showing one data pixel per screen pixel."""
    return math.degrees(height_px / pixels_per_radian)


def test_the_zoom_stops_at_the_finest_data_under_the_view(browser, big, served, tour, tmp_path):
    # the base: the tiles' finest level, W pixels for 360°
    s = Served(big)
    p = Page(browser, s.url, tmp_path)
    try:
        tiles = json.loads((big / "manifest.json").read_text())["panorama"]["tiles"]
        finest = tiles["levels"][-1]["width"] / (2 * math.pi)
        p.js("dmpano.viewer.zoom(100)")
        p.settle()
        assert p.js("dmpano.vFovDeg()") == pytest.approx(_cap_deg(600, finest), rel=1e-3)
        assert p.js("dmpano.vFovDeg()") > 4  # PSV's own limit: 4.5x upsampled here
        p.shot("zoom_cap_base")
    finally:
        p.close()
        s.close()

    # the tour's small panoramas hold no more than their widest view shows (a 150 px tall
    # view, so that a zoom spot's levels hold more)
    p = Page(browser, served.url, tmp_path, width=600, height=150)
    try:
        m = manifest(tour)
        widest = p.js("dmpano.viewer.config.maxFov")
        p.js("dmpano.viewer.zoom(100)")
        p.settle()
        assert p.js("dmpano.vFovDeg()") == pytest.approx(widest, abs=0.02)  # no zoom
        # inside a zoom spot its best level sets the limit
        spot = m["zoom_spots"][0]
        x0, _, x1, _ = spot["panorama_rect"]
        w, focal = m["panorama"]["width"], m["panorama"]["focal_px"]
        p.js(f"dmpano.rotateTo({360 * (x0 + x1) / 2 / w})")
        p.settle(0.8)
        ratio = max(
            lv["width"] / (lv["rect_in_panorama"][2] - lv["rect_in_panorama"][0])
            for lv in spot["levels"]
        )
        want = _cap_deg(150, ratio * focal)
        assert want < widest  # the spot's best level is finer than the widest view
        p.js("dmpano.viewer.zoom(100)")
        p.settle()
        assert p.js("dmpano.vFovDeg()") == pytest.approx(want, rel=1e-2)
        p.shot("zoom_cap_spot")
        # out of the spot, the base's limit again: the view widens
        p.js(f"dmpano.rotateTo({360 * (x0 + x1) / 2 / w + 90})")
        p.settle(0.8)
        assert p.js("dmpano.vFovDeg()") == pytest.approx(widest, abs=0.02)
        assert p.errors == []
    finally:
        p.close()


# --- first paint (issue 16, item 1) -------------------------------------------------------


def test_the_loading_screen_paints_from_the_page_alone(browser, served, tmp_path):
    context = browser.new_context(viewport={"width": 1000, "height": 600})
    try:
        page = context.new_page()
        page.route("**/app.js", lambda route: None)  # the script never comes
        page.goto(served.url, wait_until="commit")
        shown = wait_for(
            page,
            "(() => { const el = document.getElementById('loading');"
            " return !!el && !el.hidden && getComputedStyle(el).display === 'flex'"
            " && el.textContent; })()",
        )
        assert shown == "Loading the panorama…"
        page.screenshot(path=str(tmp_path / "loading.png"))
    finally:
        context.close()
    p = Page(browser, served.url, tmp_path)  # with the script, it goes at the first view
    try:
        assert p.js("document.getElementById('loading').hidden") is True
    finally:
        p.close()
    context = browser.new_context(viewport={"width": 1000, "height": 600})
    try:  # the script refused: the page says which file and what to do
        page = context.new_page()
        page.route("**/app.js", lambda route: route.fulfill(status=404, body="not found"))
        page.goto(served.url)
        text = wait_for(page, "document.getElementById('title').textContent")
        assert "app.js could not be loaded" in text and "dmpano export" in text
        assert page.evaluate("document.getElementById('loading').hidden") is True
    finally:
        context.close()


@pytest.mark.slow
def test_first_view_at_1_5_mbit_s(browser, built_dmp, tmp_path):
    """At 1.5 Mbit/s and 150 ms the page draws its loading screen before the script has
    arrived, and the first view comes with a manifest a fraction of the bundle's. Prints
    the times and the bytes (not asserted: speed lives in bench/ and the README)."""
    bundle, served = built_dmp
    context = browser.new_context(viewport={"width": 1000, "height": 600})
    try:
        page = context.new_page()
        cdp = context.new_cdp_session(page)
        cdp.send("Network.enable")
        cdp.send(
            "Network.emulateNetworkConditions",
            {"offline": False, "latency": 150, "downloadThroughput": 1.5e6 / 8,
             "uploadThroughput": 1.5e6 / 8},
        )  # fmt: skip
        page.goto(served.url)
        wait_for(page, "!!(window.dmpano && window.dmpano.ready)", timeout=120)
        t = page.evaluate(
            "(() => { const view = dmpano.firstViewAt;"
            " const fcp = performance.getEntriesByType('paint')"
            "   .find(e => e.name === 'first-contentful-paint');"
            " const res = performance.getEntriesByType('resource');"
            " const app = res.find(e => e.name.endsWith('/app.js'));"
            " const man = res.find(e => e.name.endsWith('/manifest.json'));"
            " const before = res.filter(e => e.responseEnd <= view);"
            " return {view, fcp: fcp ? fcp.startTime : null, app: app.responseEnd,"
            "  bytes: before.reduce((a, e) => a + e.transferSize, 0),"
            "  decoded: before.reduce((a, e) => a + e.decodedBodySize, 0),"
            "  manifest: man.decodedBodySize, files: before.length}; })()"
        )
        page.screenshot(path=str(tmp_path / "throttled.png"))
    finally:
        context.close()
    full = (bundle / "manifest.json").stat().st_size
    print(
        f"\n1.5 Mbit/s, 150 ms: first paint {t['fcp']:.0f} ms, app.js in at {t['app']:.0f} ms, "
        f"first view {t['view']:.0f} ms; {t['bytes'] / 1e3:.0f} kB fetched before it "
        f"({t['files']} files, {t['decoded'] / 1e3:.0f} kB decoded); the viewer's manifest "
        f"{t['manifest'] / 1e3:.0f} kB of the bundle's {full / 1e3:.0f} kB"
    )
    assert t["fcp"] is not None and t["fcp"] < t["app"]  # drawn before the script arrived
    assert t["bytes"] < 0.6 * t["decoded"]  # text went compressed
    assert t["manifest"] * 3 < full


def _sprite_pixels(img: np.ndarray) -> int:
    """Pixels of the fixture's sprite colours (red to orange) in the centre of a shot."""
    h, w = img.shape[:2]
    c = img[h // 2 - 100 : h // 2 + 100, w // 2 - 100 : w // 2 + 100].astype(int)
    b, g, r = c[..., 0], c[..., 1], c[..., 2]
    return int(np.count_nonzero((r > 200) & (b < 80) & (r - b > 150) & (g > 20)))


def test_sprites_stay_visible_while_playing(page, tour):
    """Issue 16 item 4: each frame's sprite is swapped in only once decoded (before, it was
    re-created invisible until its image loaded: 0 of 12 playback shots showed it)."""
    wait_for(page.page, "dmpano.dynamic.allLoaded()")
    frames = manifest(tour)["objects"]["tracks"][0]["frames"]
    page.js(f"dmpano.dynamic.setTime({frames[0]['index']})")
    page.js("dmpano.dynamic.follow(1); dmpano.dynamic.setSpeed(0.25); dmpano.dynamic.play()")
    page.settle(0.5)
    counts = []
    due = "dmpano.dynamic.positions().length > 0"  # not in the track's gap (hidden there)
    while len(counts) < 12:
        before = page.js(due)
        shot = page.shot(f"playing_{len(counts)}")
        if before and page.js(due):
            counts.append(_sprite_pixels(shot))
        page.settle(0.12)
    page.js("dmpano.dynamic.pause()")
    # the same kind of view without the sprite: in the track's gap it is hidden
    page.js(f"dmpano.dynamic.setTime({frames[-2]['index'] + 6})")
    assert page.js("dmpano.dynamic.positions()") == []
    page.settle(0.3)
    background = _sprite_pixels(page.shot("no_sprite"))
    seen = sum(c > 1500 for c in counts)
    assert background < 300, background
    assert seen >= 11, counts  # at least 90 % of the shots


def test_arrows_point_to_objects_and_zoom_spots_out_of_view(page, tour):
    wait_for(page.page, "dmpano.dynamic.allLoaded()")
    m = manifest(tour)
    w = m["panorama"]["width"]
    frames = m["objects"]["tracks"][0]["frames"]
    f = frames[4]
    page.js(f"dmpano.dynamic.setTime({f['index']})")
    # the view turned away from the object (at 0.18 of the turn) and the zoom spot
    page.js(f"dmpano.rotateTo({360 * f['panorama_xy'][0] / w + 180})")
    page.settle(0.6)
    shown = {a["key"]: a for a in page.js("dmpano.edges.shown()")}
    assert "object:1" in shown and shown["object:1"]["text"].count("object 1") == 1
    spot = m["zoom_spots"][0]
    assert f"zoom:{spot['id']}" in shown
    page.shot("edge_arrows")
    # a click on the object's arrow turns the view to it; its arrow goes
    page.page.click(".dmp-edge:has-text('object 1')")
    wait_for(page.page, "!dmpano.edges.shown().some(a => a.key === 'object:1')", timeout=10)
    page.settle(0.9)
    want = 360 * (f["panorama_xy"][0] + 0.5) / w
    assert abs(yaw_diff(page.js("dmpano.yawDeg()"), want)) < 1.0
    # the zoom spot's arrow is a named button; Enter on it zooms into the spot
    labels = page.js(
        "[...document.querySelectorAll('.dmp-edge')].map(b => b.getAttribute('aria-label'))"
    )
    assert any(a.startswith(f"zoom spot {spot['id']}, ") for a in labels), labels
    page.page.focus(f".dmp-edge:has-text('zoom spot {spot['id']}')")
    page.page.keyboard.press("Enter")
    wait_for(page.page, "dmpano.zoomSpots.shownLevels().length >= 1", timeout=10)


# --- tile seams (issue 16, item 7) --------------------------------------------------------


def _border_contrast(page: Page, yaws: list[float], offset: int, name: str) -> float:
    """Mean over the views centred at ``yaws`` (degrees, each a tile border) of the largest
    colour step across the screen columns (and rows: the horizon is a border too) at
    ``offset`` pixels from the centre, over the median step nearby: about 1.3 where
    nothing special is, more where a line is drawn."""
    out = []
    for yaw in yaws:
        page.js(f"dmpano.rotateTo({yaw}, 0)")
        page.settle(1.0)
        img = page.shot(f"seam_{name}_{yaw:g}_{offset}").astype(float)
        h, w = img.shape[:2]
        for axis, centre in ((1, w // 2 - 1), (0, h // 2 - 1)):
            band = img[h // 4 : 3 * h // 4] if axis == 1 else img[:, w // 4 : 3 * w // 4]
            step = np.abs(np.diff(band, axis=axis)).mean(axis=(1 - axis, 2))
            c = centre + offset
            near = np.r_[step[c - 30 : c - 3], step[c + 4 : c + 30]]
            out.append(step[c - 1 : c + 2].max() / np.median(near))
    return float(np.mean(out))


def test_tile_borders_draw_no_line(browser, tour, tmp_path):
    m = manifest(tour)
    level = m["panorama"]["tiles"]["levels"][-1]
    assert level["padding"] > 0 and level["rows"] == 2  # a border along the horizon too
    # tile borders every 360/cols degrees of viewer yaw (bundle yaw + 180)
    yaws = [(180 + 360 * k / level["cols"]) % 360 for k in range(1, level["cols"])]
    bundles = {"padded": tour / "bundles" / "hall"}
    bundles["unpadded"] = unpadded_copy(bundles["padded"], tmp_path / "unpadded")
    got = {}
    for name, bundle in bundles.items():
        s = Served(bundle)
        p = Page(browser, s.url, tmp_path)
        try:
            p.js("dmpano.viewer.zoom(100)")  # the finest level, magnified
            got[name] = (_border_contrast(p, yaws, 0, name), _border_contrast(p, yaws, 37, name))
            assert p.errors == []
        finally:
            p.close()
            s.close()
    (pad_at, pad_off), (old_at, old_off) = got["padded"], got["unpadded"]
    # the check sees the old lines (it can fail) ...
    assert old_at > 1.6 * old_off, got
    # ... and across a padded border the step is as inside a tile
    assert pad_at < 1.15 * pad_off, got
