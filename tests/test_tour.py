"""Tours (issue 6, §6): tour.json, `dmpano tour`, and travel links proposed by matching."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import jsonschema
import numpy as np
import pytest

from dmpano.bundle import Bundle
from dmpano.bundle.autolink import (
    AutolinkConfig,
    _circular_peak,
    _ratio_matches,
    bundle_features,
    match_bundles,
    match_features,
    panorama_features,
)
from dmpano.bundle.hotspots import HOTSPOTS_NAME, save_hotspots
from dmpano.bundle.jsonfile import load_schema
from dmpano.bundle.tour import (
    TOUR_NAME,
    empty_tour,
    load_tour,
    save_tour,
    tour_document,
    tour_problem,
)
from dmpano.bundle.yaw import signed_deg
from dmpano.cli import main, options_markdown, replace_between_markers
from dmpano.errors import BundleError

from conftest import TOUR_SWEEPS, shared_path

ROOT = Path(__file__).resolve().parents[1]

#: the true yaw offset between hall and hall-turned: a world direction seen at yaw y in
#: hall (panorama x = 0 is the first frame's direction) is at y - 90 in hall-turned
TRUE_OFFSET = TOUR_SWEEPS["hall-turned"][1] - TOUR_SWEEPS["hall"][1]
#: the same for the two partial panoramas (yaw = degrees(x / focal_px) from the left edge)
TRUE_PARTIAL_OFFSET = TOUR_SWEEPS["part-b"][1] - TOUR_SWEEPS["part-a"][1]


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def write_map(path: Path, w: int = 80, h: int = 60) -> Path:
    img = np.full((h, w, 3), 200, np.uint8)
    cv2.rectangle(img, (5, 5), (w - 6, h - 6), (40, 40, 40), 2)
    assert cv2.imwrite(str(path), img)
    return path


@pytest.fixture
def two(tour_bundles, tmp_path) -> tuple[Path, Path]:
    """Private copies of hall and hall-turned, inside tmp_path/bundles."""
    out = []
    for name in ("hall", "hall-turned"):
        dest = tmp_path / "bundles" / name
        shutil.copytree(tour_bundles(name), dest)
        out.append(dest)
    return out[0], out[1]


@pytest.fixture
def tour(tmp_path, two) -> Path:
    """TOUR_DIR with hall and yard (= hall-turned), a map, no links."""
    d = tmp_path / "tour"
    assert main(["tour", "create", str(d), "--title", "Campus", "-q"]) == 0
    assert main(["tour", "map", str(d), str(write_map(tmp_path / "plan.png")), "-q"]) == 0
    assert (
        main(["tour", "add", str(d), str(two[0]), "--id", "hall", "--map-xy", "10,20", "-q"]) == 0
    )
    assert main(["tour", "add", str(d), str(two[1]), "--id", "yard", "--title", "Yard", "-q"]) == 0
    return d


# ---- schema and rules -------------------------------------------------------------------


def test_schema_is_valid_and_docs_copy_identical():
    schema = load_schema("tour.schema.json")
    jsonschema.Draft202012Validator.check_schema(schema)
    canonical = (ROOT / "src" / "dmpano" / "bundle" / "tour.schema.json").read_bytes()
    assert (ROOT / "docs" / "tour.schema.json").read_bytes() == canonical


def _doc(**changes) -> dict:
    doc = empty_tour("t") | {
        "start": "hall",
        "map": {"image": "map.png", "width": 80, "height": 60},
        "panoramas": [
            {"id": "hall", "bundle": "b/hall", "title": "", "description": "", "map_xy": [10, 20]},
            {"id": "yard", "bundle": "/abs/yard", "title": "", "description": "", "map_xy": None},
        ],
        "links": [
            {
                "from": "hall",
                "to": "yard",
                "yaw_deg": 80.0,
                "target_yaw_deg": None,
                "auto": False,
                "score": None,
            }
        ],
    }
    return doc | changes


def _link(**kw) -> dict:
    return {
        "from": "hall",
        "to": "yard",
        "yaw_deg": 1.0,
        "target_yaw_deg": 2.0,
        "auto": True,
        "score": 0.5,
    } | kw


@pytest.mark.parametrize(
    ("changes", "needle"),
    [
        ({"start": "nowhere"}, "$.start: 'nowhere' is not a panorama of the tour"),
        ({"start": None}, "$.start: null but the tour has panoramas"),
        ({"links": [_link(to="ghost")]}, "$.links[0].to: 'ghost' is not a panorama"),
        ({"links": [_link(to="hall")]}, "$.links[0]: a link from 'hall' to itself"),
        ({"links": [_link(), _link()]}, "$.links[1]: a second link from 'hall' to 'yard'"),
        ({"links": [_link(yaw_deg=360.0)]}, "$.links[0].yaw_deg: expected a number < 360"),
        ({"links": [_link(score=1.5)]}, "$.links[0].score"),
        (
            {"map": {"image": "../map.png", "width": 80, "height": 60}},
            "$.map.image: \"../map.png\" has '..'",
        ),
        (
            {"map": {"image": "map.png", "width": 8, "height": 6}},
            "$.panoramas[0].map_xy: [10, 20] is outside the 8x6 map",
        ),
        ({"title": None}, "$.title: expected string"),
        ({"version": 2}, "$.version: version 2 is newer"),
    ],
)
def test_rules(changes, needle):
    problem = tour_problem(_doc(**changes))
    assert problem is not None and problem.startswith(needle), problem


def test_rules_ids():
    doc = _doc()
    doc["panoramas"][1]["id"] = "hall"
    assert tour_problem(doc).startswith("$.panoramas[1].id: duplicate id 'hall'")
    doc["panoramas"][1]["id"] = "Yard"
    assert tour_problem(doc).startswith("$.panoramas[1].id: expected a string matching")
    assert tour_problem(_doc()) is None
    assert tour_problem(empty_tour()) is None


# ---- the CLI and load_tour --------------------------------------------------------------


def test_cli_round_trip(tour, two, capsys):
    code, _, _ = run_cli(
        capsys, "tour", "link", tour, "hall", "yard", "--yaw", "-10", "--target-yaw", "370"
    )
    assert code == 0
    doc = json.loads((tour / TOUR_NAME).read_text(encoding="utf-8"))
    assert doc == {
        "format": "dmpano-tour",
        "version": 1,
        "title": "Campus",
        "start": "hall",
        "map": {"image": "map.png", "width": 80, "height": 60},
        "panoramas": [
            {"id": "hall", "bundle": "../bundles/hall", "title": "hall", "map_xy": [10.0, 20.0]},
            {"id": "yard", "bundle": "../bundles/hall-turned", "title": "Yard", "map_xy": None},
        ],
        "links": [
            {
                "from": "hall",
                "to": "yard",
                "yaw_deg": 350.0,
                "target_yaw_deg": 10.0,
                "auto": False,
                "score": None,
            }
        ],
    }
    assert (tour / "map.png").is_file()
    loaded = load_tour(tour)
    assert tour_document(loaded) == doc
    assert tour_document(load_tour(tour / TOUR_NAME)) == doc
    assert loaded["_dir"] == tour.resolve()
    assert [p["_bundle_path"] for p in loaded["panoramas"]] == [two[0].resolve(), two[1].resolve()]
    assert all(
        isinstance(p["_bundle"], Bundle) and p["_hotspots"] == [] for p in loaded["panoramas"]
    )
    code, out, _ = run_cli(capsys, "tour", "list", tour)
    assert code == 0
    for word in ("Campus", "map.png (80x60)", "../bundles/hall-turned", "350.0", "10, 20"):
        assert word in out, out
    # replacing the link, then removing a panorama takes its links and moves the start
    assert main(["tour", "link", str(tour), "hall", "yard", "--yaw", "5", "-q"]) == 0
    assert [x["yaw_deg"] for x in load_tour(tour)["links"]] == [5.0]
    assert main(["tour", "remove", str(tour), "hall", "-q"]) == 0
    doc = json.loads((tour / TOUR_NAME).read_text(encoding="utf-8"))
    assert [p["id"] for p in doc["panoramas"]] == ["yard"] and doc["links"] == []
    assert doc["start"] == "yard"


BAD = {
    "duplicate id": (["add", "TOUR", "B0", "--id", "hall"], "--id: 'hall' is already a panorama"),
    "bad id": (["add", "TOUR", "B0", "--id", "Hall!"], "--id: expected an id"),
    "missing bundle": (["add", "TOUR", "NOPE"], "does not exist"),
    "map xy outside": (
        ["add", "TOUR", "B0", "--id", "x", "--map-xy", "500,5"],
        "$.panoramas[2].map_xy: [500.0, 5.0] is outside the 80x60 map",
    ),
    "unknown link end": (
        ["link", "TOUR", "hall", "ghost", "--yaw", "3"],
        "TO: 'ghost' is not a panorama",
    ),
    "link to itself": (
        ["link", "TOUR", "hall", "hall", "--yaw", "3"],
        "a link from 'hall' to itself",
    ),
    "remove unknown": (["remove", "TOUR", "ghost"], "ID: 'ghost' is not a panorama"),
    "missing map image": (["map", "TOUR", "NOPE"], "IMAGE: "),
    "create existing": (["create", "TOUR"], "tour.json exists; pass --force"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_cli_bad_input_is_one_line_and_changes_nothing(tour, two, tmp_path, capsys, case):
    argv, needle = BAD[case]
    subs = {"TOUR": tour, "B0": two[0], "NOPE": tmp_path / "nope"}
    before = (tour / TOUR_NAME).read_bytes()
    code, _, err = run_cli(capsys, "tour", *[subs.get(a, a) for a in argv])
    assert code == 2, err
    assert err.startswith("dmpano: error: ") and err.count("\n") == 1 and needle in err, err
    assert (tour / TOUR_NAME).read_bytes() == before


def test_cli_map_too_small_for_a_position_changes_nothing(tour, tmp_path, capsys):
    before = (tour / TOUR_NAME).read_bytes(), (tour / "map.png").read_bytes()
    small = write_map(tmp_path / "small.png", 8, 6)  # hall sits at (10, 20)
    code, _, err = run_cli(capsys, "tour", "map", tour, small)
    assert code == 2 and "$.panoramas[0].map_xy: [10.0, 20.0] is outside the 8x6 map" in err
    assert err.count("\n") == 1
    assert ((tour / TOUR_NAME).read_bytes(), (tour / "map.png").read_bytes()) == before


def test_corrupt_or_missing_tour(tour, tmp_path, capsys):
    (tour / TOUR_NAME).write_text('{"format": "dmpano-tour",', encoding="utf-8")
    for action in (["list"], ["add", tmp_path / "x"], ["remove", "hall"], ["autolink"]):
        code, _, err = run_cli(capsys, "tour", action[0], tour, *action[1:])
        assert code == 2 and err.count("\n") == 1 and "is not valid JSON" in err, err
    assert (tour / TOUR_NAME).read_text(encoding="utf-8") == '{"format": "dmpano-tour",'
    code, _, err = run_cli(capsys, "tour", "list", tmp_path / "elsewhere")
    assert code == 2 and "does not exist; create the tour with `dmpano tour create" in err


def test_load_tour_opens_every_bundle_and_checks_travel_hotspots(tour, two):
    save_hotspots(
        two[1],
        [
            {
                "id": "back",
                "kind": "travel",
                "panorama_xy": [5, 5],
                "title": "",
                "description": "",
                "target": "gone",
            }
        ],
    )
    with pytest.raises(BundleError) as info:
        load_tour(tour)
    msg = str(info.value)
    assert "$.panoramas[1].bundle (yard)" in msg and "$.hotspots[0].target: 'gone'" in msg, msg
    assert "\n" not in msg
    save_hotspots(
        two[1],
        [
            {
                "id": "back",
                "kind": "travel",
                "panorama_xy": [5, 5],
                "title": "",
                "description": "",
                "target": "hall",
            }
        ],
    )
    assert load_tour(tour)["panoramas"][1]["_hotspots"][0]["target"] == "hall"
    # removing hall now would leave that hot spot dangling: refused
    before = (tour / TOUR_NAME).read_bytes()
    assert main(["tour", "remove", str(tour), "hall"]) == 2
    assert (tour / TOUR_NAME).read_bytes() == before
    (two[1] / HOTSPOTS_NAME).unlink()
    shutil.rmtree(two[0])
    with pytest.raises(BundleError, match=r"\$\.panoramas\[0\]\.bundle \(hall\): .*does not exist"):
        load_tour(tour)


def test_save_tour_refuses_invalid_and_leaves_the_file(tour):
    before = (tour / TOUR_NAME).read_bytes()
    doc = load_tour(tour)
    doc["links"] = [_link(to="ghost")]
    with pytest.raises(BundleError, match=r"\$\.links\[0\]\.to: 'ghost'.*nothing was written"):
        save_tour(tour, doc)
    assert (tour / TOUR_NAME).read_bytes() == before


def test_docs_list_every_autolink_option():
    text = (ROOT / "docs" / "cli.md").read_text(encoding="utf-8")
    table = options_markdown(AutolinkConfig)
    assert replace_between_markers(text, "autolink-options", table) == text, (
        "docs/cli.md: the autolink options table is out of date; run `make docs`"
    )


# ---- automatic travel links -------------------------------------------------------------


def test_densest_direction():
    # a partial panorama with a couple of points (narrower than the smoothing kernel)
    assert abs(_circular_peak(np.array([3.2, 4.1]), wraps=False) - 3.7) < 1.0
    # around the seam of a 360° panorama
    peak = _circular_peak(np.array([358.5, 359.5, 0.5, 1.5, 1.0, 200.0]), wraps=True)
    assert abs(signed_deg(peak - 0.5)) < 1.0
    spread = np.concatenate([np.linspace(0, 359, 200), np.full(30, 123.4)])
    assert abs(_circular_peak(spread, wraps=True) - 123.5) < 1.0


@pytest.mark.parametrize("n", [0, 1, 2, 3, 16, 60])
def test_match_features_never_fails_on_few_or_random_features(n):
    """Random descriptors at random directions: a proposal saying no, whatever the count."""
    from dmpano.bundle.autolink import ImageFeatures

    rng = np.random.default_rng(n)

    def feats(k, wraps):
        yaw = rng.uniform(0, 360 if wraps else 40, k)
        dirs = np.column_stack([yaw, rng.uniform(-10, 10, k)])
        return [ImageFeatures("panorama", dirs, rng.random((k, 128), dtype=np.float32))]

    for wa in (True, False):
        for wb in (True, False):
            p = match_features(feats(n, wa), feats(n + 5, wb), wraps_a=wa, wraps_b=wb)
            assert not p.accepted and 0 <= p.score <= 1 and p.inliers <= p.matches


def _offset_error(p) -> float:
    """|measured - true| of the yaw offset between the two views of the matched region."""
    return abs(signed_deg(p.yaw_deg - p.target_yaw_deg - TRUE_OFFSET))


@pytest.mark.parametrize("detector", ["sift", "orb"])
def test_autolink_direction_against_the_truth(tour_bundles, detector):
    """Same place, swept from start yaws 90° apart: the matched region's direction in one
    and in the other differ by the true 90° (both ways)."""
    p = match_bundles(
        tour_bundles("hall"), tour_bundles("hall-turned"), AutolinkConfig(detector=detector)
    )
    print(
        f"{detector}: yaw {p.yaw_deg:.2f} -> {p.target_yaw_deg:.2f}, "
        f"error {_offset_error(p):.3f}°, {p.reason}"
    )
    assert p.accepted and p.score > 0.6 and p.inliers > 200, p.reason
    assert _offset_error(p) < 1.0
    assert abs(p.scale - 1) < 0.02
    q = match_bundles(
        tour_bundles("hall-turned"), tour_bundles("hall"), AutolinkConfig(detector=detector)
    )
    assert q.accepted and abs(signed_deg(q.target_yaw_deg - q.yaw_deg - TRUE_OFFSET)) < 1.0


def test_autolink_partial_panoramas(tour_bundles):
    """Two partial pans (no wrap; yaw from the left edge) overlapping by about 150°."""
    a, b = Bundle.open(tour_bundles("part-a")), Bundle.open(tour_bundles("part-b"))
    assert not a.wraps and not b.wraps
    for detector in ("sift", "orb"):
        p = match_bundles(a, b, AutolinkConfig(detector=detector))
        err = abs(p.yaw_deg - p.target_yaw_deg - TRUE_PARTIAL_OFFSET)
        print(f"{detector}: yaw {p.yaw_deg:.2f} -> {p.target_yaw_deg:.2f}, error {err:.3f}°")
        assert p.accepted and err < 1.5, p.reason
        # the matched region lies in the overlap of the two pans, seen in both images
        for yaw, bundle in ((p.yaw_deg, a), (p.target_yaw_deg, b)):
            span = bundle.manifest["panorama"]["span_deg"]
            assert 0 <= yaw <= span


def test_autolink_refuses_a_synthetic_texture(tour_bundles):
    """hall against a 360° panorama of random blobs (rich texture, another scene)."""
    rng = np.random.default_rng(5)
    h, w = 160, 1200
    tex = np.zeros((h, w, 3), np.uint8)
    for _ in range(900):
        c = tuple(int(v) for v in rng.integers(20, 255, 3))
        centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        axes = (int(rng.integers(2, 14)), int(rng.integers(2, 14)))
        cv2.ellipse(tex, centre, axes, float(rng.uniform(0, 180)), 0, 360, c, -1)
    tex = cv2.GaussianBlur(tex, (3, 3), 0)
    pano = {
        "width": w,
        "height": h,
        "wraps": True,
        "focal_px": w / (2 * np.pi),
        "horizon_row": 79.5,
    }
    hall = Bundle.open(tour_bundles("hall"))
    for detector in ("sift", "orb"):
        cfg = AutolinkConfig(detector=detector)
        fb = [panorama_features(tex, pano, cfg)]
        assert len(fb[0].dirs) > 500  # plenty of features, just not of this place
        p = match_features(bundle_features(hall, cfg), fb, wraps_a=True, wraps_b=True, config=cfg)
        print(f"{detector}: {p.reason}")
        assert not p.accepted and p.score < cfg.min_score / 2 and p.inliers < cfg.min_inliers


@pytest.mark.shared
def test_autolink_refuses_different_places(tour_bundles):
    """examplepano against puydesancy: matches scatter, no link, and far from one: under
    half the inliers a link needs. (Not the score's half: of ORB's 20-31 matches, 2-4
    agree by chance, 0.06-0.2 of them, as builds that differ in the sixth digit of the
    focal length give.)"""
    for detector in ("sift", "orb"):
        cfg = AutolinkConfig(detector=detector)
        p = match_bundles(tour_bundles("hall"), tour_bundles("ridge"), cfg)
        print(f"{detector}: {p.reason}")
        assert not p.accepted and p.score < cfg.min_score and p.inliers < cfg.min_inliers / 2


def test_autolink_uses_the_zoom_levels(tour_bundles, tmp_path):
    """A zoom level (a 2x view of part of the panorama) is matched too, its features placed
    in the panorama through rect_in_panorama: they agree with the panorama's."""
    dest = tmp_path / "zoomed"
    shutil.copytree(tour_bundles("hall-turned"), dest)
    b = Bundle.open(dest)
    pano = b.panorama_image()
    h = pano.shape[0]
    x0, x1, y0, y1 = 700, 940, 30, h - 12  # rocks and trees
    level = cv2.resize(pano[y0:y1, x0:x1], None, fx=2, fy=2, interpolation=cv2.INTER_CUBIC)
    (dest / "zoom" / "1").mkdir(parents=True)
    cv2.imwrite(str(dest / "zoom" / "1" / "level_1.jpg"), level, [cv2.IMWRITE_JPEG_QUALITY, 95])
    rect = [x0 - 0.5, y0 - 0.5, x1 - 0.5, y1 - 0.5]
    manifest = json.loads((dest / "manifest.json").read_text(encoding="utf-8"))
    frame = manifest["frames"][10]["index"]
    manifest["zoom_spots"] = [
        {
            "id": 1,
            "first": frame,
            "last": frame,
            "panorama_rect": rect,
            "levels": [
                {
                    "frame": frame,
                    "scale": 2.0,
                    "image": "zoom/1/level_1.jpg",
                    "width": level.shape[1],
                    "height": level.shape[0],
                    "rect_in_parent": rect,
                    "rect_in_panorama": rect,
                }
            ],
        }
    ]
    (dest / "manifest.json").write_text(json.dumps(manifest), encoding="utf-8")
    # the level's features land where the same points are in its own panorama
    feats = bundle_features(Bundle.open(dest))
    assert [f.name for f in feats] == ["panorama", "zoom/1/level_1.jpg"]
    ia, ib = _ratio_matches(feats[1], feats[0], AutolinkConfig())
    d = feats[1].dirs[ia] - feats[0].dirs[ib]
    close = np.hypot(*d.T) < 1.0
    print(f"zoom level vs own panorama: {close.sum()} of {len(d)} matches within 1°")
    assert close.sum() >= 30 and close.mean() > 0.7
    assert np.abs(np.median(d[close], axis=0)).max() < 0.1  # degrees: no shift
    p = match_bundles(tour_bundles("hall"), dest)
    zoom_inliers = p.inliers_by_image.get("panorama ~ zoom/1/level_1.jpg", 0)
    print(p.inliers_by_image, p.reason)
    assert p.accepted and zoom_inliers >= 30
    assert _offset_error(p) < 1.0
    without = match_bundles(tour_bundles("hall"), dest, AutolinkConfig(zoom_levels=False))
    assert "panorama ~ zoom/1/level_1.jpg" not in without.inliers_by_image
    assert without.inliers < p.inliers


def test_cli_autolink_and_measured_link(tour, capsys):
    assert main(["tour", "link", str(tour), "yard", "hall", "--yaw", "12", "-q"]) == 0  # by hand
    code, _, err = run_cli(capsys, "tour", "autolink", tour, "--dry-run")
    assert code == 0 and "link" in err
    assert len(load_tour(tour)["links"]) == 1  # dry run: unchanged
    code, _, err = run_cli(capsys, "tour", "autolink", tour)
    assert code == 0 and "1 automatic links written" in err, err
    links = {(x["from"], x["to"]): x for x in load_tour(tour)["links"]}
    assert links[("yard", "hall")] == {
        "from": "yard",
        "to": "hall",
        "yaw_deg": 12.0,
        "target_yaw_deg": None,
        "auto": False,
        "score": None,
    }
    auto = links[("hall", "yard")]
    assert auto["auto"] is True and auto["score"] > 0.6
    assert abs(signed_deg(auto["yaw_deg"] - auto["target_yaw_deg"] - TRUE_OFFSET)) < 1.0
    # `tour link` without --yaw measures the direction the same way
    assert main(["tour", "link", str(tour), "yard", "hall", "-q"]) == 0
    link = {(x["from"], x["to"]): x for x in load_tour(tour)["links"]}[("yard", "hall")]
    assert link["auto"] is True
    assert abs(signed_deg(link["target_yaw_deg"] - link["yaw_deg"] - TRUE_OFFSET)) < 1.0


@pytest.mark.shared
def test_cli_link_without_yaw_refuses_unrelated_places(tour, tour_bundles, capsys):
    assert main(["tour", "add", str(tour), str(tour_bundles("ridge")), "-q"]) == 0
    before = (tour / TOUR_NAME).read_bytes()
    code, _, err = run_cli(capsys, "tour", "link", tour, "hall", "ridge")
    assert code == 2 and "found no common region" in err and err.count("\n") == 1, err
    assert (tour / TOUR_NAME).read_bytes() == before


@pytest.fixture(scope="module")
def real_pair(tmp_path_factory):
    """The two real clips of one viewpoint on two days (winter, sample-cut), built with
    every third frame: partial panoramas of about 100° and 180°."""
    from dmpano.pipeline import build

    root = tmp_path_factory.mktemp("real")
    out = []
    for name in ("winter.mp4", "sample-cut.mp4"):
        src = shared_path("videos", name)
        out.append(build(src, root / Path(name).stem, step=3))
    return out


@pytest.mark.slow
@pytest.mark.shared
def test_autolink_real_clips_of_one_viewpoint(real_pair, tour_bundles):
    """No ground truth here: the link is proposed, both directions of the pair describe the
    same correspondence (a -> b and b -> a agree within a degree), and neither clip links
    to another place."""
    a, b = real_pair
    for detector in ("sift", "orb"):
        cfg = AutolinkConfig(detector=detector)
        p, q = match_bundles(a, b, cfg), match_bundles(b, a, cfg)
        print(f"{detector}: {p.yaw_deg:.2f} -> {p.target_yaw_deg:.2f} (x{p.scale:.3f}), {p.reason}")
        assert p.accepted and q.accepted and p.score > 0.5 and q.score > 0.5
        # a's model predicts where b -> a found its region
        predicted = p.target_yaw_deg + p.scale * (q.target_yaw_deg - p.yaw_deg)
        assert abs(predicted - q.yaw_deg) < 1.0, (predicted, q.yaw_deg)
        for real in (a, b):
            assert not match_bundles(real, tour_bundles("hall"), cfg).accepted
