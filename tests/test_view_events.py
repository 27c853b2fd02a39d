"""A watch's events on the viewer site (``dmpano view/export BUNDLE --events EVENTS_DIR``):
what is served and exported, and the one-line refusals (no browser here; see
test_viewer_watch.py)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from dmpano.errors import InputError, OutputError
from dmpano.view.export import export_site
from dmpano.view.site import assemble

from viewer_fixtures import build_bundle, hand_events

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bundle(tmp_path_factory) -> Path:
    return build_bundle(tmp_path_factory.mktemp("events"), "hall")


@pytest.fixture
def dist(tmp_path) -> Path:
    d = tmp_path / "dist"
    d.mkdir()
    (d / "index.html").write_text("<!doctype html><title>t</title>")
    return d


@pytest.fixture
def events(tmp_path, bundle) -> Path:
    hand_events(tmp_path / "ev", bundle)
    return tmp_path / "ev"


def test_the_site_serves_the_events_the_viewer_reads_and_nothing_else(
    tmp_path, bundle, dist, events
):
    (events / "crops" / "unnamed.png").write_bytes(b"not named by events.json")
    (events / "notes.txt").write_text("private")
    site = assemble(bundle, dist, events=events)
    try:
        doc = json.loads(site.site_json)
        assert doc["panoramas"][0]["events"] == "events/"
        served = json.loads(site.resolve("/events/events.json"))
        given = json.loads((events / "events.json").read_text())
        # the events, without the cameras, the frame boxes and the local paths
        assert "cameras" not in served and "bundle" not in served
        assert served["video"] == "later.mp4"
        assert [e["id"] for e in served["events"]] == [1, 2]
        obj = served["events"][0]
        assert obj["frames"][1] == {
            k: given["events"][0]["frames"][1][k]
            for k in ("index", "sprite", "panorama_xy", "panorama_bbox")
        }
        first = given["events"][0]["points"][0]
        assert obj["points"][0] == {"frame": 10, "panorama": first["panorama"]}
        assert served["events"][1]["panorama_rect"] == given["events"][1]["panorama_rect"]
        # the files it names, and no others
        for rel in ("change_map.png", "crops/event1_000010.png", "crops/event2_000032.png"):
            assert site.resolve(f"/events/{rel}") == (events / rel).resolve(), rel
        for bad in (
            "/events/crops/unnamed.png",
            "/events/notes.txt",
            "/events/",
            "/events/crops/../events.json",
            "/events/%2e%2e/hall/manifest.json",
            "/events/crops",
        ):
            assert site.resolve(bad) is None, bad
        urls = {u for u, _ in site.files() if u.startswith("/events/")}
        assert urls == {
            "/events/events.json",
            "/events/change_map.png",
            "/events/crops/event1_000010.png",
            "/events/crops/event1_000012.png",
            "/events/crops/event1_000014.png",
            "/events/crops/event2_000032.png",
        }
        out = export_site(site, tmp_path / "site")
        written = {p.relative_to(out / "events").as_posix() for p in (out / "events").rglob("*")}
        assert written == {u.removeprefix("/events/") for u in urls} | {
            "crops",
            "events.json.gz",
        }
        assert json.loads((out / "events" / "events.json").read_text()) == served
        # the export may not land in the events folder
        with pytest.raises(OutputError, match="inside"):
            export_site(site, events / "site")
    finally:
        site.close()


def test_events_of_another_bundle_are_refused(tmp_path, bundle, dist):
    m = json.loads((bundle / "manifest.json").read_text())
    w, h = m["panorama"]["width"], m["panorama"]["height"]
    hand_events(tmp_path / "ev", bundle, width=w + 300)
    with pytest.raises(InputError) as err:
        assemble(bundle, dist, events=tmp_path / "ev")
    msg = str(err.value)
    assert "\n" not in msg
    assert "was watched against another bundle" in msg and f"{w + 300}x{h} px" in msg
    assert f"{w}x{h}" in msg and f"`dmpano watch {bundle} VIDEO -o EVENTS_DIR`" in msg


def test_events_with_a_tour_are_refused(tmp_path, bundle, dist, events):
    tour = tmp_path / "tour"
    tour.mkdir()
    (tour / "tour.json").write_text("{}")  # refused before it is read
    for source in (tour, tour / "tour.json"):
        with pytest.raises(InputError) as err:
            assemble(source, dist, events=events)
        msg = str(err.value)
        assert msg.startswith(f"--events: {source} is a tour") and "\n" not in msg
        assert f"(here {str(bundle)!r})" in msg
        assert "`dmpano view BUNDLE --events EVENTS_DIR`" in msg


def test_a_missing_crop_is_a_warning_and_left_out(tmp_path, bundle, dist, events, capsys):
    (events / "crops" / "event1_000012.png").unlink()
    (events / "change_map.png").unlink()
    site = assemble(bundle, dist, events=events)
    try:
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("dmpano: warning: --events: 2 of the 5")
        assert "(change_map.png, ...)" in err and "dmpano watch" in err
        assert site.resolve("/events/crops/event1_000012.png") is None
        assert site.resolve("/events/crops/event1_000014.png") is not None
        served = json.loads(site.resolve("/events/events.json"))
        # the viewer still gets the crop's frame: it names the missing file in its banner
        sprites = [f["sprite"] for f in served["events"][0]["frames"]]
        assert "crops/event1_000012.png" in sprites
        assert served["change_map"] is None  # linked only when it is there
        out = export_site(site, tmp_path / "site")
        assert not (out / "events" / "crops" / "event1_000012.png").exists()
        assert (out / "events" / "crops" / "event1_000014.png").is_file()
    finally:
        site.close()


def _edit(events: Path, change) -> None:
    doc = json.loads((events / "events.json").read_text())
    change(doc)
    (events / "events.json").write_text(json.dumps(doc))


@pytest.mark.parametrize(
    ("damage", "expect"),
    [
        (lambda d: d.update(format="dmpano-bundle"), "is not the output of `dmpano watch`"),
        (lambda d: d.update(version=2), "version 2 is newer than this dmpano reads (1)"),
        (lambda d: d["events"][0].update(panorama_rect=[1, 2]), "$.events[0].panorama_rect"),
        (lambda d: d["events"][1].update(kind="alarm"), "$.events[1].kind"),
        (lambda d: d["events"][1].update(id=1), "$.events[1].id: the id 1 is used twice"),
        (lambda d: d.update(fps=0), "$.fps"),
        (
            lambda d: d["events"][0]["frames"][0].update(sprite="../../hall/manifest.json"),
            "$.events[0].frames[0].sprite: expected a path inside the folder",
        ),
        (
            lambda d: d["events"][0]["frames"][0].update(sprite="crops/x.json"),
            "$.events[0].frames[0].sprite: expected an image file",
        ),
        (lambda d: d["events"][0].update(last_frame=3), "$.events[0].last_frame"),
    ],
)
def test_a_damaged_events_json_is_named(bundle, dist, events, damage, expect):
    _edit(events, damage)
    with pytest.raises(InputError) as err:
        assemble(bundle, dist, events=events)
    msg = str(err.value)
    assert expect in msg and "\n" not in msg, msg
    assert msg.startswith("--events: ") and "dmpano" in msg.split(";")[-1], msg


def test_a_folder_that_is_no_watch_is_refused(tmp_path, bundle, dist):
    with pytest.raises(InputError, match=r"is not a folder; pass the folder written by"):
        assemble(bundle, dist, events=tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match=r"not the output of `dmpano watch` \(it has no events"):
        assemble(bundle, dist, events=tmp_path / "empty")
    (tmp_path / "empty" / "events.json").write_text('{"format": ')
    with pytest.raises(InputError, match=r"is not valid JSON .*; write it again with `dmpano"):
        assemble(bundle, dist, events=tmp_path / "empty")


def _dmpano(*args: str, dist: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "DMPANO_VIEWER_DIST": str(dist), "PYTHONPATH": str(ROOT / "src")}
    cmd = [sys.executable, "-m", "dmpano", *args]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)


def test_the_commands_take_events(tmp_path, bundle, dist, events):
    out = tmp_path / "site"
    r = _dmpano("export", str(bundle), "--events", str(events), "-o", str(out), dist=dist)
    assert r.returncode == 0, r.stderr
    assert (out / "events" / "events.json").is_file()
    assert (out / "events" / "crops" / "event1_000010.png").is_file()
    site = json.loads((out / "site.json").read_text())
    assert site["panoramas"][0]["events"] == "events/"
    # refusals: one line, exit 2, nothing written
    other = tmp_path / "other"
    hand_events(other, bundle, width=99)
    tour = tmp_path / "tour"
    tour.mkdir()
    shutil.copy(events / "events.json", tour / "tour.json")
    for args, says in (
        (["export", str(bundle), "--events", str(other), "-o", str(tmp_path / "x")], "another"),
        (["export", str(tour), "--events", str(events), "-o", str(tmp_path / "x")], "a tour"),
        (["view", str(tour), "--events", str(events), "--port", "0"], "a tour"),
    ):
        r = _dmpano(*args, dist=dist)
        assert r.returncode == 2, (args, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("dmpano: error: --events: "), r.stderr
        assert says in lines[0]
    assert not (tmp_path / "x").exists()
