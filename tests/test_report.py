"""The build report (``report.html``) against the manifest it reports on.

Small synthetic sweeps (192x144) are built once per module; the poor build, the zoom
segments and the moving objects are fabricated into copies of their manifests (the
shape agreed for ``objects`` and ``zoom_spots``), so their drawing is tested before the
stages that fill them exist.
"""

from __future__ import annotations

import base64
import json
import logging
import re
import shutil
import time
from html.parser import HTMLParser
from pathlib import Path

import cv2
import numpy as np
import pytest

from dmpano.bundle import Bundle
from dmpano.cli import main, options_markdown
from dmpano.errors import ParameterError
from dmpano.io import open_frames
from dmpano.pipeline import build
from dmpano.report import REPORT_NAME, ReportConfig, report_data, write_report
from dmpano.report.data import SERIES
from dmpano.synth import SweepConfig, bundled_panorama, write_sweep

SMALL = dict(width=192, height=144, focal_px=192.0, seed=1)
CLOSING = SweepConfig(**SMALL, pan_speed_deg=2.5, max_pan_deg_per_frame=3.0)
PARTIAL = SweepConfig(**SMALL, pan_deg=150.0, overlap_deg=0.0, pan_speed_deg=2.5)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """``closing`` (from its mp4) and ``partial`` (from its frame folder): (bundle, wall s)."""
    root = tmp_path_factory.mktemp("report")
    out = {}
    for name, cfg, rel in (("closing", CLOSING, "sweep.mp4"), ("partial", PARTIAL, "frames")):
        sweep = root / f"sweep_{name}"
        write_sweep(
            bundled_panorama(), sweep, cfg, video="mp4v", verify_video=False, cylinder=False
        )
        t0 = time.perf_counter()
        bundle = build(sweep / rel, root / name)
        out[name] = (bundle.path, time.perf_counter() - t0)
    return out


def copy_bundle(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


class _Page(HTMLParser):
    """The parts of the page the tests read: the data block, element texts by id, images,
    the pair sections, banners, script and link elements."""

    def __init__(self, text: str) -> None:
        super().__init__()
        self.data = None
        self.by_id: dict[str, str] = {}
        self.imgs: list[str] = []
        self.pairs: list[int] = []
        self.banners: list[tuple[str, str]] = []
        self.scripts: list[dict] = []
        self.links: list[dict] = []
        self._open: list[tuple[str, str | None, list[str]]] = []
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.imgs.append(a.get("src", ""))
        if tag == "script":
            self.scripts.append(a)
        if tag in ("link", "iframe", "object", "embed"):
            self.links.append(a)
        classes = (a.get("class") or "").split()
        if tag == "div" and "pair" in classes and a.get("id", "").startswith("pair-"):
            self.pairs.append(int(a["data-index"]))
        if tag in ("img", "meta", "br", "link", "path", "use", "rect", "line"):
            return
        self._open.append((tag, a.get("id") or a.get("class"), []))

    def handle_endtag(self, tag):
        while self._open:
            t, key, parts = self._open.pop()
            text = "".join(parts)
            if self._open:
                self._open[-1][2].append(text)
            if key == "dmpano-report-data":
                self.data = json.loads(text)
            elif key is not None and key.split()[0] == "banner":
                self.banners.append((key.split()[1], text))
            elif key is not None:
                self.by_id.setdefault(key, text)
            if t == tag:
                break

    def handle_data(self, data):
        if self._open:
            self._open[-1][2].append(data)


def read_page(bundle: Path) -> tuple[str, _Page]:
    text = (bundle / REPORT_NAME).read_text(encoding="utf-8")
    return text, _Page(text)


def svg_vertices(text: str, key: str) -> int:
    """Vertices of the plotted line ``series-<key>`` (M and L commands of its path)."""
    m = re.search(rf'<g id="series-{key}">\s*<path d="([^"]*)"', text)
    assert m, f"no plotted line series-{key}"
    return len(re.findall(r"[ML]", m.group(1)))


def expected_worst(manifest: dict, k: int) -> list[int]:
    ok = [f for f in manifest["frames"] if f["status"] == "ok"]
    ok.sort(key=lambda f: -f["residual_sad"])
    return [f["index"] for f in ok[:k]]


# --- a good build ---------------------------------------------------------------------------


def test_report_shows_what_the_manifest_holds(built):
    path, _ = built["closing"]
    manifest = Bundle.open(path).manifest
    text, page = read_page(path)
    data = page.data
    frames = manifest["frames"]
    # the plotted series are the manifest's numbers, frame by frame
    s = data["series"]
    assert s["index"] == [f["index"] for f in frames]
    for f, tu, alpha, res, conf in zip(
        frames, s["tu"], s["alpha_deg"], s["residual_sad"], s["confidence"], strict=True
    ):
        if f["status"] != "ok":
            assert tu is None and res is None
            continue
        assert tu == f["params"]["tu"]
        assert alpha == pytest.approx(np.degrees(f["params"]["alpha"]), rel=1e-12)
        assert res == f["residual_sad"] and conf == f["confidence"]
    # ... and the SVG holds exactly those points, one vertex per registered pair
    n_ok = sum(f["status"] == "ok" for f in frames)
    assert n_ok == len(frames) - 1
    for key, _ in SERIES:
        assert svg_vertices(text, key) == n_ok, key
    # the frames shown: the manifest's top-k residuals (no correction, no failure here)
    k = ReportConfig().worst_frames
    assert data["worst"] == expected_worst(manifest, k)
    assert sorted(page.pairs) == sorted(data["worst"])
    assert data["failed"] == [] and data["corrected"] == []
    assert page.banners[0][0] == "ok"
    # the head-tail closure as printed
    closure = manifest["panorama"]["closure"]
    assert closure["frame"] is not None
    assert page.by_id["closure-before"] == f"{closure['residual_before_px']:.2f}"
    assert page.by_id["closure-after"] == f"{closure['residual_after_px']:.2f}"
    assert "closure-pair" in text
    # the shown frames and the closing frame are outlined where they lie in the panorama
    marks = {m["index"]: m for m in data["panorama_marks"]}
    assert sorted(marks) == sorted([*data["worst"], closure["frame"]])
    assert marks[closure["frame"]]["kind"] == "closure"
    bundle = Bundle.open(path)
    for i in data["worst"]:
        t = bundle.position(i)
        centre = bundle.frame_to_panorama(t, np.array([[95.5, 71.5]]))[0]
        assert marks[i]["kind"] == "worst"
        assert marks[i]["centre"] == pytest.approx(centre.tolist(), abs=1e-6)
    assert "panorama-marks" in page.by_id
    # the re-computed head-tail match is the build's (same frames, same matcher)
    idx = json.loads((path / "report" / "index.json").read_text())
    assert idx["closure"]["match_residual_sad"] == pytest.approx(closure["residual_sad"], abs=0.05)
    # thumbnails for every shown pair, stored for `dmpano report` and inlined (5 images each)
    for i in data["worst"]:
        for kind in ("prev", "cur", "flow", "diff_before", "diff_after"):
            assert (path / "report" / f"pair_{i:05d}_{kind}.jpg").is_file()
    assert len(page.imgs) == 5 * (k + 1) + 2  # pairs, closure, conic mosaic, panorama
    # ... and they are those frames: the thumbnail of frame i (and of its predecessor) is
    # the source's frame i scaled down, far from a frame a few steps away
    source = open_frames(manifest["source"]["path"])
    for i in data["worst"]:
        for kind, j in (("cur", i), ("prev", i - 1)):
            thumb = cv2.imread(str(path / "report" / f"pair_{i:05d}_{kind}.jpg")).astype(float)
            size = thumb.shape[1::-1]
            same = cv2.resize(source.read_frame(j).image, size, interpolation=cv2.INTER_AREA)
            other = cv2.resize(source.read_frame(j - 6).image, size, interpolation=cv2.INTER_AREA)
            assert np.abs(thumb - same).mean() < 8.0  # JPEG at quality 75
            assert np.abs(thumb - other).mean() > 2.5 * np.abs(thumb - same).mean()
    inline = {base64.b64decode(src.split(",", 1)[1]) for src in page.imgs}
    stored = {p.read_bytes() for p in (path / "report").glob("*.jpg")}
    assert stored <= inline  # the page inlines the stored thumbnails byte for byte
    # self-contained: every image inline, no script that runs, nothing fetched
    assert all(src.startswith("data:image/jpeg;base64,") for src in page.imgs)
    assert page.scripts == [{"type": "application/json", "id": "dmpano-report-data"}]
    assert page.links == []
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:|//)""", text)
    size = (path / REPORT_NAME).stat().st_size
    assert size < 1_000_000, size


def test_time_and_memory_per_stage(built):
    path, wall = built["closing"]
    manifest = Bundle.open(path).manifest
    build_ = manifest["build"]
    secs, mem = build_["seconds_per_stage"], build_["peak_rss_mb_per_stage"]
    stages = ["motion", "objects", "closure", "mosaic", "zoom", "write", "report"]
    assert list(secs) == stages and list(mem) == stages
    # the stages' times add up to no more than the build took (each is a part of it)
    assert sum(secs.values()) <= wall
    # a peak resident size is at least what the interpreter and numpy take, and plausible
    assert all(30 < mb < 4000 for mb in mem.values()), mem
    _, page = read_page(path)
    shown = {s["stage"]: s for s in page.data["stages"]}
    for st in ("motion", "objects", "closure", "mosaic", "write"):  # before the report's own
        assert shown[st]["seconds"] == secs[st] and shown[st]["peak_rss_mb"] == mem[st]
    assert page.data["versions"]["numpy"] == np.__version__
    assert page.data["versions"]["opencv"].startswith(cv2.__version__.split(".")[0])


def test_partial_pan_report_says_so(built):
    path, _ = built["partial"]
    manifest = Bundle.open(path).manifest
    pano = manifest["panorama"]
    assert not pano["wraps"]
    text, page = read_page(path)
    level, banner = page.banners[0]
    assert level == "warning"
    assert f"partial panorama: the pan covers about {pano['span_deg']:.0f}°" in banner
    assert "ok" not in [lv for lv, _ in page.banners]
    assert page.by_id["closure-before"] == "—" and page.by_id["closure-after"] == "—"
    assert "closure-pair" not in text
    assert "partial panorama" in page.by_id["outputs"]
    assert page.data["worst"] == expected_worst(manifest, ReportConfig().worst_frames)


# --- a poor build, zoom segments and moving objects (fabricated) -----------------------------


def fabricate_poor(bundle: Path) -> dict:
    """Failed pairs, corrections, a zoom spot and a moving object written into a copy of a
    bundle's manifest (as the stages would write them), with the images they name."""
    mf = bundle / "manifest.json"
    m = json.loads(mf.read_text())
    frames = m["frames"]
    failed = {20: "no_overlap", 21: "no_overlap", 22: "no_overlap", 35: "low_texture"}
    for t, status in failed.items():
        f = frames[t]
        f.update(
            status=status,
            reason=f"fabricated {status} at {t}",
            to_prev=np.eye(3).tolist(),
            params={"tu": 0.0, "tv": 0.0, "alpha": 0.0, "s": 1.0},
            confidence=0.0,
        )
    for t in (40, 41, 50):
        frames[t]["corrected"] = True
    pano = cv2.imread(str(bundle / "panorama.jpg"))
    cv2.imwrite(str(bundle / "dynamic_mosaic.jpg"), pano)
    (bundle / "zoom" / "1").mkdir(parents=True)
    cv2.imwrite(str(bundle / "zoom" / "1" / "level_1.jpg"), pano[:, :200])
    m["zoom_spots"] = [
        {
            "id": 1,
            "first": 30,
            "last": 38,
            "panorama_rect": [10.0, 10.0, 110.0, 80.0],
            "levels": [
                {
                    "frame": 34,
                    "scale": 1.5,
                    "image": "zoom/1/level_1.jpg",
                    "width": 200,
                    "height": pano.shape[0],
                    "rect_in_parent": [10.0, 10.0, 110.0, 80.0],
                    "rect_in_panorama": [10.0, 10.0, 110.0, 80.0],
                }
            ],
        }
    ]
    track = [
        {
            "index": i,
            "contour": [[10, 10], [30, 10], [30, 40]],
            "bbox": [10, 10, 30, 40],
            "sprite": f"objects/1/{i:05d}.png",
            "sprite_origin": [10, 10],
            "panorama_xy": [100.0 + i, 50.0],
            "panorama_bbox": [90.0 + i, 40.0, 110.0 + i, 60.0],
        }
        for i in (5, 6, 7, 12)
    ]
    m["objects"] = {"tracks": [{"id": 3, "frames": track}], "dynamic_mosaic": "dynamic_mosaic.jpg"}
    (bundle / "objects" / "1").mkdir(parents=True, exist_ok=True)
    for entry in track:  # a bundle must hold the sprites it names
        cv2.imwrite(str(bundle / entry["sprite"]), np.zeros((30, 20, 4), np.uint8))
    mf.write_text(json.dumps(m))
    Bundle.open(bundle)  # still a valid bundle
    return m


def test_poor_build_shows_failures_corrections_zooms_objects(built, tmp_path, capsys):
    path = copy_bundle(built["closing"][0], tmp_path / "poor")
    m = fabricate_poor(path)
    assert main(["report", str(path), "--max-failed", "3", "--max-corrections", "2"]) == 0
    assert str(path / REPORT_NAME) in capsys.readouterr().err
    text, page = read_page(path)
    data = page.data
    # the banner: failures first, with the counts by status and the reason
    level, banner = page.banners[0]
    assert level == "error"
    assert f"4 of {len(m['frames']) - 1} pairs failed (low_texture 1, no_overlap 3)" in banner
    assert "at frames 20-22, 35" in banner and "fabricated no_overlap" in banner
    assert any(lv == "info" and "match correction fired on 3 pairs" in b for lv, b in page.banners)
    # every failure listed with its reason; the first three shown with images
    assert [(f["index"], f["status"]) for f in data["failed"]] == [
        (20, "no_overlap"),
        (21, "no_overlap"),
        (22, "no_overlap"),
        (35, "low_texture"),
    ]
    assert "fabricated low_texture at 35" in page.by_id["failed-pairs"]
    assert data["corrected"] == [40, 41, 50]
    worst = expected_worst(m, ReportConfig().worst_frames)
    assert data["worst"] == worst
    assert sorted(page.pairs) == sorted({*worst, 20, 21, 22, 40, 41})
    assert "frames-note" not in page.by_id  # the source video is there: every pair has images
    kinds = {m["index"]: m["kind"] for m in data["panorama_marks"]}
    assert kinds[20] == kinds[22] == "failed" and kinds[40] == kinds[41] == "corrected"
    # failed pairs are gaps in the plotted series (not a stopped camera)
    assert svg_vertices(text, "tu") == len(m["frames"]) - 1 - 4
    for i in (20, 21, 22, 35):
        assert data["series"]["tu"][i] is None
    # zoom segments and moving objects as agreed in the brief
    assert data["zoom_segments"] == [{"id": 1, "first": 30, "last": 38, "levels": 1}]
    assert data["object_frames"] == {"3": [5, 6, 7, 12]}
    assert "object 3" in text  # its row in the event strip
    outputs = page.by_id["outputs"]
    assert "dynamic mosaic (§4)" in outputs and "zoom spot 1 level 0" in outputs


def test_report_without_the_source_uses_stored_thumbnails(built, tmp_path):
    path = copy_bundle(built["closing"][0], tmp_path / "moved")
    stored = sorted(p.name for p in (path / "report").iterdir())
    code = main(["report", str(path), "--worst-frames", "7", "--source", str(tmp_path / "gone")])
    assert code == 0
    text, page = read_page(path)
    m = Bundle.open(path).manifest
    worst = expected_worst(m, 7)
    assert page.data["worst"] == worst
    assert sorted(page.pairs) == sorted(worst)
    # the 5 pairs of the build keep their images; the 2 new ones are listed without
    assert "frames-note" in page.by_id and "gone is not found" in page.by_id["frames-note"]
    assert text.count("images not available") == 2
    assert len(page.imgs) == 5 * 5 + 5 + 2
    assert sorted(p.name for p in (path / "report").iterdir()) == stored  # nothing new made


def test_rewrite_is_atomic_and_repeatable(built, tmp_path):
    path = copy_bundle(built["partial"][0], tmp_path / "again")
    _, before = read_page(path)
    write_report(path)
    _, after = read_page(path)
    # the same page again from the stored thumbnails; now it also shows the time the
    # build's report step took (recorded after that page was written)
    assert after.imgs == before.imgs and after.pairs == before.pairs
    assert after.data["series"] == before.data["series"]
    assert [s["stage"] for s in after.data["stages"]][-1] == "report"
    assert after.data["stages"][:-1] == before.data["stages"]
    assert [p.name for p in path.iterdir() if p.name.startswith(".")] == []


# --- a report that fails does not fail the build ------------------------------------------


def test_report_error_is_logged_and_the_bundle_stays_valid(built, tmp_path, monkeypatch, caplog):
    import dmpano.report

    def broken(*a, **k):
        raise RuntimeError("boom in the report")

    monkeypatch.setattr(dmpano.report, "write_report", broken)
    src = Path(json.loads((built["partial"][0] / "manifest.json").read_text())["source"]["path"])
    with caplog.at_level(logging.ERROR, logger="dmpano.pipeline"):
        bundle = build(src, tmp_path / "b")
    assert Bundle.open(tmp_path / "b").manifest["panorama"]["wraps"] is False
    assert any("boom in the report" in r.getMessage() for r in caplog.records)
    page = (bundle.path / REPORT_NAME).read_text()
    assert "boom in the report" in page and "report-error" in page
    assert "report" not in bundle.manifest["build"]["seconds_per_stage"]


# --- size on a long clip, configuration ------------------------------------------------


def test_size_stays_small_for_a_600_frame_clip(built, tmp_path, texture):
    """The largest page the defaults make: 600 frames, the most pairs shown (5 worst, 6
    corrections, 6 failures, the closure), 640x480 frames."""
    path = copy_bundle(built["closing"][0], tmp_path / "long")
    shutil.rmtree(path / "report")
    m = json.loads((path / "manifest.json").read_text())
    rng = np.random.default_rng(0)
    frames = []
    for i in range(600):
        f = dict(m["frames"][1 + i % (len(m["frames"]) - 1)])
        f["index"] = i
        f["residual_sad"] = float(rng.uniform(1, 5))
        frames.append(f)
    frames[0]["status"] = "first"
    for t in range(100, 112):
        frames[t]["corrected"] = True
    for t in range(200, 210):
        frames[t].update(status="no_overlap", reason="fabricated")
    m["frames"] = frames
    m["panorama"]["closure"]["frame"] = 590
    h, w = 480, 640

    big = cv2.resize(texture, (w + 160, h))

    def read(i):  # textured frames of the clip's size, panning 3 px a frame
        x = (3 * i) % 160
        return np.ascontiguousarray(big[:, x : x + w])

    m["source"]["width"], m["source"]["height"] = w, h
    write_report(path, frames=read, manifest=m)
    text, page = read_page(path)
    assert len(page.pairs) == 5 + 6 + 6
    assert svg_vertices(text, "residual_sad") == 599 - 10
    size = (path / REPORT_NAME).stat().st_size
    print(f"600-frame report: {size / 1e6:.2f} MB")
    assert size < 3_000_000, size


def test_report_config_checked_and_documented(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nope")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["report", str(tmp_path), "--worst-frames", "-2"]) == 2
    assert "--worst-frames: expected an integer in [0, 100]" in capsys.readouterr().err
    with pytest.raises(ParameterError, match="worst_frames"):
        ReportConfig(worst_frames=-1)
    with pytest.raises(ParameterError, match="thumb_width"):
        ReportConfig(thumb_width=8)
    docs = (Path(__file__).parents[1] / "docs" / "cli.md").read_text(encoding="utf-8")
    assert options_markdown(ReportConfig) in docs, "docs/cli.md is out of date; run `make docs`"


def test_data_block_needs_no_images():
    """``report_data`` works from a manifest alone: the worst pairs, the choice, the banner."""
    frames = [
        {"index": i, "status": "ok", "residual_sad": r, "corrected": i == 4, "reason": "",
         "params": {"tu": 1.0, "tv": 0.0, "alpha": 0.0, "s": 1.0}, "confidence": 0.5}
        for i, r in enumerate([0.0, 1.0, 9.0, 1.2, 9.0, 1.0, 1.1, 1.5])
    ]  # fmt: skip
    frames[0]["status"] = "first"
    frames[7].update(status="low_texture", reason="flat")
    m = {
        "frames": frames,
        "panorama": {"wraps": True, "span_deg": 360.0, "focal_px": 100.0,
                     "closure": {"frame": 3, "residual_before_px": 2.0, "residual_after_px": 0.1}},
        "build": {"seconds_per_stage": {"motion": 1.0}},
    }  # fmt: skip
    d = report_data(m, ReportConfig(worst_frames=2, large_residual_ratio=2.5))
    assert d["worst"] == [2, 4]  # ties: earlier first
    assert [(c["index"], c["why"]) for c in d["chosen"]] == [
        (2, ["worst residual #1"]),
        (4, ["worst residual #2", "corrected"]),
        (7, ["failed: low_texture"]),
    ]
    levels = [p["level"] for p in d["problems"]]
    assert levels == ["error", "warning", "info"]  # failure, large residuals, correction
    assert "at frames 2, 4" in d["problems"][1]["detail"]


def test_a_scale_change_without_a_zoom_spot_is_reported():
    """Frames read as zoomed and left out of the panorama that no zoom spot takes in (the
    images did not confirm the zoom: a walk forward) are named in a warning; frames of a
    zoom spot are not."""
    from dmpano.report.data import problems

    frames = [{"index": i, "status": "ok", "residual_sad": 1.0, "corrected": False,
               "reason": "", "in_panorama": True} for i in range(12)]  # fmt: skip
    frames[0]["status"] = "first"
    for f in frames[3:6] + frames[8:11]:
        f.update(in_panorama=False, zoom_scale=1.3)
    m = {"frames": frames, "zoom_spots": [{"first": 2, "last": 6}],
         "panorama": {"wraps": True, "span_deg": 360.0, "focal_px": 100.0,
                      "closure": {"frame": 3, "residual_before_px": 2.0,
                                  "residual_after_px": 0.1}}}  # fmt: skip
    (said,) = [p for p in problems(m, ReportConfig()) if "no zoom spot" in p["title"]]
    assert said["level"] == "warning" and said["title"].startswith("3 frames")
    assert "at frames 8-10:" in said["detail"]
    m["zoom_spots"].append({"first": 7, "last": 11})
    assert not [p for p in problems(m, ReportConfig()) if "no zoom spot" in p["title"]]


def test_peak_memory_per_stage_is_reset_between_stages():
    """A stage that allocates 160 MB and frees it, then a stage that allocates nothing: with
    the reset the second stage's peak excludes the first's allocation; without it (what
    run_pipeline does when called on its own) it is the peak so far. Run in a fresh
    process: in a long test session the kernel's resident-set counters (kept per thread,
    folded in lazily) can lag behind a 160 MB allocation."""
    import subprocess
    import sys

    code = """
import json
import numpy as np
from dmpano.pipeline import PeakMemory
out = {}
if PeakMemory.peak_mb() is None:
    out["skip"] = "no peak memory on this platform"
for reset in (True, False):
    mem = PeakMemory(reset=reset)
    if reset and not mem.resettable:
        out["skip"] = "/proc/self/clear_refs cannot be written here"
        break
    big = np.ones(20_000_000)  # 160 MB, every page touched
    del big  # freed within its stage: the peak stays
    mem.done("big")
    mem.done("small")
    out[str(reset)] = mem.stages
print(json.dumps(out))
"""
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    out = json.loads(proc.stdout)
    if "skip" in out:
        pytest.skip(out["skip"])
    with_reset, without = out["True"], out["False"]
    assert with_reset["small"] < with_reset["big"] - 120, with_reset
    assert without["small"] >= without["big"], without
