"""The viewer's Watch layer in a real browser (``dmpano view BUNDLE --events EVENTS_DIR``):
the events list, the watch's objects on its own timeline, the changes outlined.

The events are a real ``dmpano watch`` of a later synthetic sweep of the bundle's
panorama (a walker, a patch of the scene changed), plus two changes across the seam
added by hand (see viewer_fixtures.add_seam_changes). Assertions go through the page's
``window.dmpano`` hook (``dmpano.watch``, ``dmpano.dynamic``) and screenshots, which land
in the test's tmp folder (and in $DMPANO_SHOTS when set). Skipped as
test_viewer_browser.py is, without Chromium, Playwright or the built viewer (conftest.py's
``browser``).
"""

from __future__ import annotations

import json
import math
import shutil
import threading
from pathlib import Path

import numpy as np
import pytest

from dmpano.view.site import assemble
from test_viewer_browser import AXE, Page, axe_violations, wait_for, yaw_diff

from conftest import skip_browser
from viewer_fixtures import add_seam_changes, build_bundle, watch_later_sweep

pytestmark = pytest.mark.browser


class ServedWatch:
    """A bundle's site with a watch's events, served on 127.0.0.1 in a thread."""

    def __init__(self, bundle: Path, events: Path):
        from dmpano.view.server import make_server

        self.site = assemble(bundle, events=events)
        self.server = make_server(self.site)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/"
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def close(self):
        self.server.shutdown()
        self.server.server_close()
        self.site.close()


@pytest.fixture(scope="module")
def watched(tmp_path_factory) -> tuple[Path, Path]:
    """(bundle, events folder): a small bundle and a watch of a later sweep of it."""
    work = tmp_path_factory.mktemp("watch")
    bundle = build_bundle(work, "hall")
    events = watch_later_sweep(work, bundle)
    add_seam_changes(events, bundle)
    return bundle, events


@pytest.fixture(scope="module")
def served(watched):
    s = ServedWatch(*watched)
    yield s
    s.close()


@pytest.fixture
def page(browser, served, tmp_path):
    p = Page(browser, served.url, tmp_path)
    yield p
    p.close()


def doc_of(watched) -> dict:
    return json.loads((watched[1] / "events.json").read_text())


def pano_of(watched) -> dict:
    return json.loads((watched[0] / "manifest.json").read_text())["panorama"]


def yaw_of(pano: dict, x: float) -> float:
    """Bundle yaw (degrees) of panorama column x of a full turn."""
    return 360 * (x + 0.5) / pano["width"]


def first_of(doc: dict, kind: str, seam: bool | None = None) -> dict:
    """The first event of ``kind``; for a change, one across the seam or not."""
    for e in doc["events"]:
        x0, _, x1, _ = e["panorama_rect"]
        across = x0 < 0 or x1 >= doc["panorama"]["width"]
        if e["kind"] == kind and (seam is None or across == seam):
            return e
    raise AssertionError(f"the watch reported no {kind} event (seam {seam}): {doc['events']}")


def activate(page: Page, e: dict, pano: dict) -> None:
    """Press event ``e``'s button and wait until the view has turned to its place."""
    page.page.click(f"#events button[data-event='{e['id']}']")
    x0, _, x1, _ = e["panorama_rect"]
    want = yaw_of(pano, (x0 + x1) / 2) % 360
    wait_for(
        page.page,
        f"Math.abs(((dmpano.yawDeg() - {want}) % 360 + 540) % 360 - 180) < 0.5",
        timeout=10,
    )


def red(img: np.ndarray) -> np.ndarray:
    """Where a screenshot shows the outline's red."""
    b, g, r = (img[..., k].astype(int) for k in range(3))
    return (r > 200) & (g < 110) & (b < 110)


def test_the_events_list_has_one_keyboard_button_per_event(page, watched):
    doc = doc_of(watched)
    assert len(doc["events"]) >= 4  # the watch's object and change, the two seam changes
    buttons = page.js(
        "[...document.querySelectorAll('#events .dmp-event')]"
        ".map(b => ({id: Number(b.dataset.event), text: b.textContent, tag: b.tagName}))"
    )
    assert [b["id"] for b in buttons] == [e["id"] for e in doc["events"]]
    for b, e in zip(buttons, doc["events"], strict=True):
        assert b["tag"] == "BUTTON"
        assert b["text"].startswith(f"{e['kind']} #{e['id']}, ")
        assert f"{e['first_s']:.2f}–{e['last_s']:.2f} s" in b["text"]
    assert page.js("dmpano.watch.currentLayer()") == "watch"
    # the watch's own timeline: every frame of the watched video, at its rate
    assert page.js("dmpano.dynamic.range()") == [0, doc["frames"] - 1]
    assert page.js("dmpano.dynamic.framesPerSecond()") == doc["fps"]
    assert page.js("dmpano.dynamic.playbackName()") == "Time of the watched video"
    page.shot("watch_list")
    # Tab reaches every event's button, in the list's order; Enter goes to the event
    met = []
    for _ in range(60):
        page.page.keyboard.press("Tab")
        k = page.js("document.activeElement.dataset.event || null")
        if k is not None and int(k) not in met:
            met.append(int(k))
        if len(met) == len(buttons):
            break
    assert met == [b["id"] for b in buttons]
    page.page.keyboard.press("Enter")
    wait_for(page.page, f"dmpano.watch.target() && dmpano.watch.target().id === {met[-1]}")
    last = doc["events"][-1]
    assert page.js("dmpano.dynamic.time()") == last["first_frame"]
    assert page.js(f"document.querySelector('[data-event=\"{met[-1]}\"]').ariaCurrent") == "true"
    assert page.errors == [] and page.js("dmpano.errors") == []


def test_an_object_event_sets_the_clock_turns_the_view_and_shows_its_sprite(page, watched):
    doc, pano = doc_of(watched), pano_of(watched)
    e = first_of(doc, "object")
    assert e["frames"] and e["frames"][0]["index"] == e["first_frame"], e["frames"][:1]
    # from elsewhere: the view turned away, the clock at 0
    page.js(f"dmpano.rotateTo({yaw_of(pano, e['panorama_rect'][0]) + 150})")
    page.js("dmpano.dynamic.setTime(0)")
    assert page.js("dmpano.dynamic.positions()") == []
    activate(page, e, pano)
    assert page.js("dmpano.dynamic.time()") == e["first_frame"]
    assert page.js("dmpano.dynamic.isPlaying()") is False
    assert page.js("dmpano.watch.timeS()") == pytest.approx(e["first_frame"] / doc["fps"])
    x0, y0, x1, y1 = e["panorama_rect"]
    target = page.js("dmpano.watch.target()")
    assert abs(yaw_diff(target["yawDeg"], yaw_of(pano, (x0 + x1) / 2))) < 1e-6
    want_pitch = -math.degrees(math.atan(((y0 + y1) / 2 - pano["horizon_row"]) / pano["focal_px"]))
    assert target["pitchDeg"] == pytest.approx(want_pitch)
    # its sprite, the crop of its first frame, at the crop's place (once decoded)
    shown = wait_for(page.page, f"dmpano.dynamic.positions().find(p => p.id === {e['id']}) || null")
    f = e["frames"][0]
    assert shown["index"] == f["index"] and shown["sprite"] == f["sprite"]
    assert shown["panorama_bbox"] == pytest.approx(f["panorama_bbox"])
    page.settle(0.5)
    on = page.shot("watch_object").astype(int)
    page.js(f"dmpano.viewer.getPlugin('markers').hideMarker('sprite:{e['id']}')")
    page.settle(0.5)
    off = page.shot("watch_object_hidden").astype(int)
    bx0, by0, bx1, by1 = f["panorama_bbox"]
    a = page.js(f"dmpano.screenOfPano({bx0}, {by0})")
    b = page.js(f"dmpano.screenOfPano({bx1}, {by1})")
    region = (slice(round(a["y"]), round(b["y"]) + 1), slice(round(a["x"]), round(b["x"]) + 1))
    drawn = np.abs(on - off).max(axis=2) > 40
    assert drawn[region].sum() > 40, drawn[region].sum()  # the sprite is drawn there ...
    assert drawn.sum() < 2 * drawn[region].sum() + 50  # ... and nowhere else
    # it plays on the watch's timeline, from where the event put the clock
    page.js(f"dmpano.viewer.getPlugin('markers').showMarker('sprite:{e['id']}')")
    page.js("dmpano.dynamic.play()")
    wait_for(page.page, f"dmpano.dynamic.time() > {e['first_frame'] + 3}")
    page.js("dmpano.dynamic.pause()")
    assert page.errors == []


def test_a_change_event_turns_the_view_to_its_outline(page, watched):
    doc, pano = doc_of(watched), pano_of(watched)
    e = first_of(doc, "change", seam=False)
    page.js(f"dmpano.rotateTo({yaw_of(pano, e['panorama_rect'][0]) + 120})")
    activate(page, e, pano)
    assert page.js("dmpano.dynamic.time()") == e["first_frame"]
    page.settle(0.5)
    img = page.shot("watch_change")
    outlines = {m["id"]: m for m in page.js("dmpano.watch.changeMarkers()")}
    changes = [c["id"] for c in doc["events"] if c["kind"] == "change"]
    assert sorted(outlines) == sorted(changes)  # every change is outlined
    m = outlines[e["id"]]
    assert m["now"] is True  # there at the clock's time: drawn bolder
    assert m["rect"] == e["panorama_rect"]
    # in view, centred, and drawn in red where the markers plugin put it
    x0, y0, x1, y1 = e["panorama_rect"]
    box = m["screen"]
    assert box is not None
    tl = page.js(f"dmpano.screenOfPano({x0}, {y0})")
    br = page.js(f"dmpano.screenOfPano({x1}, {y1})")
    assert abs(box["left"] - tl["x"]) < 4 and abs(box["right"] - br["x"]) < 4, (box, tl, br)
    assert abs(box["top"] - tl["y"]) < 4 and abs(box["bottom"] - br["y"]) < 4, (box, tl, br)
    assert abs((box["left"] + box["right"]) / 2 - 500) < 15
    r = red(img)
    left, right = round(box["left"]) + 1, round(box["right"]) - 2
    rows = slice(round(box["top"]) + 4, round(box["bottom"]) - 4)
    assert r[rows, left - 2 : left + 3].any(axis=1).mean() > 0.9  # its left side
    assert r[rows, right - 2 : right + 3].any(axis=1).mean() > 0.9  # its right side
    assert not r[rows, round(box["right"]) + 20 :].any()  # nothing red beside it
    # its line in the list is marked as there now, as are the others there then
    now = page.js("[...document.querySelectorAll('.dmp-event-now')].map(b => +b.dataset.event)")
    t = e["first_frame"]
    assert now == [c["id"] for c in doc["events"] if c["first_frame"] <= t <= c["last_frame"]]
    assert e["id"] in now
    assert page.errors == []


def test_changes_across_the_seam_are_outlined_to_their_extent(page, watched):
    doc, pano = doc_of(watched), pano_of(watched)
    w = pano["width"]
    seams = [e for e in doc["events"] if e["panorama_rect"][0] < 0 or e["panorama_rect"][2] >= w]
    assert {e["panorama_rect"][0] < 0 for e in seams} == {True, False}  # both ways over
    for e in seams:
        activate(page, e, pano)
        page.settle(0.5)
        img = page.shot(f"watch_seam_{e['id']}")
        m = next(m for m in page.js("dmpano.watch.changeMarkers()") if m["id"] == e["id"])
        x0, y0, x1, y1 = e["panorama_rect"]
        # the polygon the markers plugin holds, followed point to point: it spans the
        # rectangle's width in yaw, across yaw 0, the short way round
        yaws = np.unwrap(np.radians([p[0] for p in m["points"]]))
        span = math.degrees(yaws.max() - yaws.min())
        assert span == pytest.approx(360 * (x1 - x0) / w, abs=0.05), span
        assert math.degrees(yaws[0]) % 360 == pytest.approx(yaw_of(pano, x0) % 360, abs=0.01)
        raw = [p[0] % 360 for p in m["points"]]
        assert min(raw) < 10 and max(raw) > 350  # points on both sides of the seam
        # its top and bottom are sampled along their rows (circles of latitude), not cut
        # straight between the corners: no step wider than a degree and a bit
        assert np.degrees(np.abs(np.diff(yaws))).max() < 1.1
        # rows follow the cylinder: each point's pitch is its row's
        pitches = sorted({round(p[1], 4) for p in m["points"]})
        want = sorted(
            round(-math.degrees(math.atan((y - pano["horizon_row"]) / pano["focal_px"])), 4)
            for y in (y0, y1)
        )
        assert pitches == want
        # on screen: one outline as wide as the rectangle, drawn in red on both sides of
        # the seam (not the rest of the turn, not cut at yaw 0)
        box = m["screen"]
        tl = page.js(f"dmpano.screenOfPano({x0}, {y0})")
        br = page.js(f"dmpano.screenOfPano({x1}, {y1})")
        seam = page.js(f"dmpano.screenOfPano(-0.5, {(y0 + y1) / 2})")
        assert tl["x"] < seam["x"] < br["x"]
        assert abs(box["left"] - tl["x"]) < 4 and abs(box["right"] - br["x"]) < 4, (box, tl, br)
        assert box["right"] - box["left"] < 500
        r = red(img)
        rows = slice(round(box["top"]) + 4, round(box["bottom"]) - 4)
        for x in (round(box["left"]) + 1, round(box["right"]) - 2):
            assert r[rows, x - 2 : x + 3].any(axis=1).mean() > 0.9, (e["id"], x)
        # its top and bottom rows run through the seam's column
        sx = round(seam["x"])
        for y in (round(box["top"]) + 1, round(box["bottom"]) - 2):
            assert r[y - 3 : y + 4, sx - 1 : sx + 2].any(), (e["id"], y)
    assert page.errors == []


def test_the_layers_switch_and_the_address_keeps_the_watch(page, watched):
    doc = doc_of(watched)
    page.page.click("#events button[data-layer='bundle']")
    assert page.js("dmpano.watch.currentLayer()") == "bundle"
    assert page.js("dmpano.watch.changeMarkers()") == []
    assert page.js("dmpano.dynamic.playbackName()") == "Time of the moving objects"
    assert page.js("document.querySelector('[data-layer=\"bundle\"]').ariaPressed") == "true"
    # this bundle has no objects of its own: no timeline
    assert page.js("document.getElementById('dynamic').hidden") is True
    page.shot("watch_bundle_layer")
    # an event brings the watch back
    e = first_of(doc, "change", seam=False)
    page.page.click(f"#events button[data-event='{e['id']}']")
    assert page.js("dmpano.watch.currentLayer()") == "watch"
    assert len(page.js("dmpano.watch.changeMarkers()")) == sum(
        c["kind"] == "change" for c in doc["events"]
    )
    # the address follows (debounced) with the layer and the watch's time
    has_t = f"location.search.includes('t={e['first_frame']}.0')"
    url = wait_for(page.page, f"{has_t} && location.search")
    assert "layer=watch" in url
    assert page.errors == []


def test_a_missing_crop_is_named_in_a_banner(browser, watched, tmp_path):
    bundle, events = watched
    doc = doc_of(watched)
    e = first_of(doc, "object")
    copy = tmp_path / "events"
    shutil.copytree(events, copy)
    gone = e["frames"][1]["sprite"]
    (copy / gone).unlink()
    s = ServedWatch(bundle, copy)
    p = Page(browser, s.url, tmp_path)
    try:
        wait_for(p.page, "dmpanoProblems.missing.length > 0")
        state = p.js("dmpanoProblems.state()")
        assert [m["file"] for m in state["missing"]] == [f"events/{gone}"]
        assert state["missing"][0]["detail"] == "HTTP 404" and state["fatal"] is None
        assert f"events/{gone}" in state["text"] and "dmpano watch" in state["text"]
        p.shot("watch_missing_crop")
        # the rest plays on
        p.page.click(f"#events button[data-event='{e['id']}']")
        assert p.js("dmpano.dynamic.time()") == e["first_frame"]
        wait_for(p.page, f"dmpano.dynamic.positions().some(q => q.id === {e['id']})")
        assert [x for x in p.errors if "404" not in x] == []  # the browser logs the 404
    finally:
        p.close()
        s.close()


@pytest.mark.parametrize("size", [(1000, 600), (390, 844)], ids=["desktop", "phone"])
def test_the_watch_layer_passes_axe_and_fits_the_screen(browser, served, tmp_path, size):
    if not AXE.is_file():
        skip_browser(f"axe-core is not installed ({AXE}); run `make setup`")
    context = browser.new_context(viewport={"width": size[0], "height": size[1]}, bypass_csp=True)
    try:
        page = context.new_page()
        page.goto(served.url)
        wait_for(page, "!!(window.dmpano && window.dmpano.ready)")
        page.wait_for_timeout(500)
        bad = axe_violations(page)
        box = page.locator("#events").bounding_box()
        page.screenshot(path=str(tmp_path / f"watch_axe_{size[0]}.png"))
        assert bad == [], json.dumps(bad, indent=1)
        assert box and box["x"] >= 0 and box["x"] + box["width"] <= size[0], box
        assert box["y"] >= 0 and box["y"] + box["height"] <= size[1], box
    finally:
        context.close()
