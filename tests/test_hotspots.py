"""Authored hot spots (issue 6, §6): hotspots.json, its validation and `dmpano hotspot`."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import jsonschema
import pytest

from dmpano.bundle import Bundle
from dmpano.bundle.hotspots import (
    HOTSPOTS_NAME,
    empty_document,
    hotspots_problem,
    load_hotspots,
    save_hotspots,
)
from dmpano.bundle.jsonfile import is_http_url, load_schema, relative_path_problem, slug
from dmpano.bundle.yaw import pitch_to_y, x_to_yaw, y_to_pitch, yaw_to_x
from dmpano.cli import main
from dmpano.errors import BundleError

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def bundle(tour_bundles, tmp_path) -> Path:
    """A private copy of a small 360° bundle."""
    dest = tmp_path / "hall"
    shutil.copytree(tour_bundles("hall"), dest)
    return dest


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def link(hid="kiosk", xy=(10.0, 20.0), **extra) -> dict:
    return {
        "id": hid,
        "kind": "link",
        "panorama_xy": list(xy),
        "title": "T",
        "description": "",
        "url": "https://a.b",
    } | extra


PANO = {"width": 1000, "height": 200, "wraps": True, "focal_px": 159.15, "horizon_row": 99.5}


# ---- schema and rules -------------------------------------------------------------------


def test_schema_is_valid_and_docs_copy_identical():
    schema = load_schema("hotspots.schema.json")
    jsonschema.Draft202012Validator.check_schema(schema)
    canonical = (ROOT / "src" / "dmpano" / "bundle" / "hotspots.schema.json").read_bytes()
    assert (ROOT / "docs" / "hotspots.schema.json").read_bytes() == canonical


@pytest.mark.parametrize(
    ("hotspots", "needle"),
    [
        ([link(), link()], "$.hotspots[1].id: duplicate id 'kiosk'"),
        ([link(hid="Kiosk")], "$.hotspots[0].id: expected a string matching"),
        ([link(url="javascript:alert(1)")], "$.hotspots[0].url: expected an http"),
        ([link(url="data:text/html,x")], "$.hotspots[0].url: expected an http"),
        ([link(url="https://")], "$.hotspots[0].url: expected an http"),
        ([link(url="ftp://a.b/c")], "$.hotspots[0].url: expected an http"),
        ([link(xy=(1000.0, 5.0))], "$.hotspots[0].panorama_xy: [1000.0, 5.0] is outside"),
        ([link(xy=(5.0, -1.0))], "$.hotspots[0].panorama_xy:"),
        ([{k: v for k, v in link().items() if k != "url"}], "$.hotspots[0].url: missing"),
        (
            [
                {
                    "id": "m",
                    "kind": "media",
                    "panorama_xy": [1, 1],
                    "title": "",
                    "description": "",
                    "media": "../x.mp4",
                    "media_type": "video",
                }
            ],
            "$.hotspots[0].media: \"../x.mp4\" has '..'",
        ),
        (
            [
                {
                    "id": "m",
                    "kind": "media",
                    "panorama_xy": [1, 1],
                    "title": "",
                    "description": "",
                    "media": "/etc/passwd",
                    "media_type": "audio",
                }
            ],
            '$.hotspots[0].media: "/etc/passwd" has an absolute path',
        ),
        (
            [
                {
                    "id": "m",
                    "kind": "media",
                    "panorama_xy": [1, 1],
                    "title": "",
                    "description": "",
                    "media": "javascript:x",
                    "media_type": "audio",
                }
            ],
            "$.hotspots[0].media: expected a file inside the bundle or an http(s) URL",
        ),
        (
            [
                {
                    "id": "m",
                    "kind": "media",
                    "panorama_xy": [1, 1],
                    "title": "",
                    "description": "",
                    "media": "media/a.mp3",
                }
            ],
            "$.hotspots[0].media_type: missing",
        ),
        (
            [
                {
                    "id": "t",
                    "kind": "travel",
                    "panorama_xy": [1, 1],
                    "title": "",
                    "description": "",
                    "target": "nowhere",
                }
            ],
            "$.hotspots[0].target: 'nowhere' is not a panorama of the tour (its panoramas: hall, "
            "yard)",
        ),
        (
            [
                {
                    "id": "t",
                    "kind": "travel",
                    "panorama_xy": [1, 1],
                    "title": "",
                    "description": "",
                    "target": "yard",
                    "target_yaw_deg": 360,
                }
            ],
            "$.hotspots[0].target_yaw_deg: expected a number < 360",
        ),
    ],
)
def test_rules(hotspots, needle):
    doc = empty_document() | {"hotspots": hotspots}
    problem = hotspots_problem(doc, panorama=PANO, target_ids={"hall", "yard"})
    assert problem is not None and problem.startswith(needle), problem


def test_valid_documents_pass(tmp_path):
    (tmp_path / "media").mkdir()
    (tmp_path / "media" / "a.mp3").write_bytes(b"x")
    doc = empty_document() | {
        "hotspots": [
            link(xy=(-0.5, 199.5)),
            {
                "id": "m",
                "kind": "media",
                "panorama_xy": [999.5, 0],
                "title": "",
                "description": "",
                "media": "media/a.mp3",
                "media_type": "audio",
            },
            {
                "id": "w",
                "kind": "media",
                "panorama_xy": [3, 4],
                "title": "",
                "description": "",
                "media": "https://x.org/v.webm",
                "media_type": "video",
            },
            {
                "id": "t",
                "kind": "travel",
                "panorama_xy": [1, 1],
                "title": "",
                "description": "",
                "target": "yard",
                "target_yaw_deg": 12.5,
            },
        ]
    }
    assert hotspots_problem(doc, panorama=PANO, root=tmp_path, target_ids={"yard"}) is None
    # without the tour the target is not checked; a missing media file is
    assert hotspots_problem(doc, panorama=PANO, root=tmp_path) is None
    (tmp_path / "media" / "a.mp3").unlink()
    problem = hotspots_problem(doc, panorama=PANO, root=tmp_path)
    assert problem.startswith("$.hotspots[1].media: media/a.mp3 does not exist"), problem


def test_url_and_path_helpers():
    assert is_http_url("https://example.org/a?b=1") and is_http_url("HTTP://x.y")
    for bad in ("javascript:alert(1)", "//x.org", "x.org", "https://a b.org", "file:///etc", ""):
        assert not is_http_url(bad), bad
    assert relative_path_problem("media/a.mp4") is None
    for bad in ("../a", "media/../../a", "/a", "C:/a", "a\\b", "a//b", "./a", ""):
        assert relative_path_problem(bad) is not None, bad
    assert slug("Main Hall (East)") == "main-hall-east" and slug("%%", "x") == "x"


def test_yaw_convention():
    # wrapping: yaw = 360 x / width
    assert x_to_yaw(PANO, 250.0) == pytest.approx(90.0)
    assert yaw_to_x(PANO, -90.0) == pytest.approx(750.0)
    assert x_to_yaw(PANO, 1000.0) == pytest.approx(0.0)
    # partial: yaw = degrees(x / focal_px)
    part = PANO | {"wraps": False, "focal_px": 200.0}
    assert x_to_yaw(part, 200.0 * math.pi / 2) == pytest.approx(90.0)
    assert yaw_to_x(part, 30.0) == pytest.approx(200.0 * math.radians(30.0))
    # pitch on the cylinder, positive up
    assert pitch_to_y(part, 45.0) == pytest.approx(99.5 - 200.0)
    assert y_to_pitch(part, pitch_to_y(part, -12.0)) == pytest.approx(-12.0)


# ---- load / save ------------------------------------------------------------------------


def test_round_trip(bundle):
    assert load_hotspots(bundle) == []  # no file: no hot spot
    (bundle / "media").mkdir()
    (bundle / "media" / "clip.mp4").write_bytes(b"\0")
    hotspots = [
        link(description="a kiosk — ünïcode"),
        {
            "id": "clip",
            "kind": "media",
            "panorama_xy": [300.0, 60.0],
            "title": "Clip",
            "description": "",
            "media": "media/clip.mp4",
            "media_type": "video",
        },
        {
            "id": "go",
            "kind": "travel",
            "panorama_xy": [600.0, 70.0],
            "title": "Yard",
            "description": "",
            "target": "yard",
            "target_yaw_deg": 260.0,
        },
    ]
    file = save_hotspots(bundle, hotspots, target_ids={"yard"})
    assert file == bundle / HOTSPOTS_NAME
    doc = json.loads(file.read_text(encoding="utf-8"))
    assert doc["format"] == "dmpano-hotspots" and doc["version"] == 1
    assert load_hotspots(bundle, target_ids={"yard"}) == hotspots
    assert load_hotspots(Bundle.open(bundle)) == hotspots


def test_save_refuses_and_leaves_the_file(bundle):
    save_hotspots(bundle, [link()])
    before = (bundle / HOTSPOTS_NAME).read_bytes()
    with pytest.raises(
        BundleError, match=r"\$\.hotspots\[1\]\.id: duplicate id 'kiosk'.*nothing was written"
    ):
        save_hotspots(bundle, [link(), link()])
    assert (bundle / HOTSPOTS_NAME).read_bytes() == before


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("{not json", "is not valid JSON"),
        ('{"format": "dmpano-hotspots", "version": 1, "hotspots": [{"id": 1}]}', "$.hotspots[0]"),
        ('{"format": "dmpano-hotspots", "version": 2, "hotspots": []}', "version 2 is newer"),
        ('{"format": "x", "version": 1, "hotspots": []}', "$.format: expected 'dmpano-hotspots'"),
        (
            '{"format": "dmpano-hotspots", "version": 1, "hotspots": [], "n": NaN}',
            "NaN is not valid JSON",
        ),
    ],
)
def test_load_errors_are_one_line(bundle, text, needle):
    (bundle / HOTSPOTS_NAME).write_text(text, encoding="utf-8")
    with pytest.raises(BundleError) as info:
        load_hotspots(bundle)
    msg = str(info.value)
    assert needle in msg and "\n" not in msg and str(bundle / HOTSPOTS_NAME) in msg, msg
    assert "fix" in msg


# ---- the CLI ----------------------------------------------------------------------------


def test_cli_add_list_remove(bundle, tmp_path, capsys):
    pano = Bundle.open(bundle).manifest["panorama"]
    clip = tmp_path / "Song One.mp3"
    clip.write_bytes(b"ID3 fake")
    code, out, err = run_cli(
        capsys,
        "hotspot",
        "add",
        bundle,
        "--url",
        "https://example.org/k",
        "--at",
        "100,80",
        "--title",
        "Kiosk",
        "--description",
        "opens 9-5",
    )
    assert code == 0 and out == "" and "kiosk" in err
    code, _, _ = run_cli(
        capsys, "hotspot", "add", bundle, "--media", clip, "--yaw", "90", "--pitch", "10", "-q"
    )
    assert code == 0
    code, _, _ = run_cli(
        capsys,
        "hotspot",
        "add",
        bundle,
        "--target",
        "yard",
        "--yaw",
        "-45",
        "--target-yaw",
        "370",
        "--id",
        "to-yard",
        "-q",
    )
    assert code == 0
    hs = {h["id"]: h for h in load_hotspots(bundle)}
    assert list(hs) == ["kiosk", "media", "to-yard"]
    assert hs["kiosk"] == {
        "id": "kiosk",
        "kind": "link",
        "panorama_xy": [100.0, 80.0],
        "title": "Kiosk",
        "description": "opens 9-5",
        "url": "https://example.org/k",
    }
    # --yaw 90 on a 360° panorama: a quarter of the width; --pitch 10: above the horizon
    m = hs["media"]
    assert m["panorama_xy"][0] == pytest.approx(pano["width"] / 4)
    assert m["panorama_xy"][1] == pytest.approx(
        pano["horizon_row"] - pano["focal_px"] * math.tan(math.radians(10))
    )
    assert m["media"] == "media/song-one.mp3" and m["media_type"] == "audio"
    assert (bundle / m["media"]).read_bytes() == b"ID3 fake"
    t = hs["to-yard"]
    assert t["panorama_xy"][0] == pytest.approx(pano["width"] * 315 / 360)
    assert t["target"] == "yard" and t["target_yaw_deg"] == pytest.approx(10.0)
    code, out, _ = run_cli(capsys, "hotspot", "list", bundle)
    assert code == 0
    for word in ("kiosk", "media/song-one.mp3", "to-yard", "90.0", "315.0"):
        assert word in out, out
    code, _, err = run_cli(capsys, "hotspot", "remove", bundle, "kiosk")
    assert code == 0 and "removed" in err
    assert [h["id"] for h in load_hotspots(bundle)] == ["media", "to-yard"]


@pytest.fixture
def tour_dir(tmp_path, bundle):
    d = tmp_path / "tour"
    assert main(["tour", "create", str(d), "-q"]) == 0
    assert main(["tour", "add", str(d), str(bundle), "--id", "hall", "-q"]) == 0
    return d


BAD_ADDS = {
    "bad id": (["--url", "https://a.b", "--at", "1,1", "--id", "Bad Id"], "--id: expected an id"),
    "duplicate id": (
        ["--url", "https://a.b", "--at", "1,1", "--id", "kiosk"],
        "--id: 'kiosk' is taken",
    ),
    "javascript url": (["--url", "javascript:alert(1)", "--at", "1,1"], "--url: expected an http"),
    "javascript media": (
        ["--media", "javascript:alert(1)", "--at", "1,1"],
        "--media: expected a file or an http(s) URL",
    ),
    "missing media": (
        ["--media", "nope/clip.mp4", "--at", "1,1"],
        "--media: nope/clip.mp4 does not exist",
    ),
    "unknown media type": (
        ["--media", "https://a.b/x.bin", "--at", "1,1"],
        "--media-type: cannot tell",
    ),
    "outside": (
        ["--url", "https://a.b", "--at", "99999,1"],
        "panorama_xy: [99999.0, 1.0] is outside",
    ),
    "bad at": (["--url", "https://a.b", "--at", "1;1"], "--at: expected X,Y"),
    "unknown target": (
        ["--target", "nowhere", "--yaw", "10", "--tour", "TOUR"],
        "--target: 'nowhere' is not a panorama of the tour",
    ),
    "target yaw on link": (
        ["--url", "https://a.b", "--at", "1,1", "--target-yaw", "3"],
        "--target-yaw: only with --target",
    ),
}


@pytest.mark.parametrize("case", list(BAD_ADDS))
def test_cli_bad_add_is_one_line_and_changes_nothing(bundle, tour_dir, capsys, case):
    argv, needle = BAD_ADDS[case]
    argv = [str(tour_dir) if a == "TOUR" else a for a in argv]
    assert (
        main(
            [
                "hotspot",
                "add",
                str(bundle),
                "--url",
                "https://k.org",
                "--at",
                "5,5",
                "--id",
                "kiosk",
                "-q",
            ]
        )
        == 0
    )
    before = (bundle / HOTSPOTS_NAME).read_bytes()
    media_before = (
        sorted(p.name for p in (bundle / "media").glob("*")) if (bundle / "media").exists() else []
    )
    code, _, err = run_cli(capsys, "hotspot", "add", bundle, *argv)
    assert code == 2, err
    assert err.startswith("dmpano: error: ") and err.count("\n") == 1 and needle in err, err
    assert (bundle / HOTSPOTS_NAME).read_bytes() == before
    after = (
        sorted(p.name for p in (bundle / "media").glob("*")) if (bundle / "media").exists() else []
    )
    assert after == media_before


def test_cli_errors_on_missing_bundle_and_corrupt_file(bundle, tmp_path, capsys):
    code, _, err = run_cli(
        capsys, "hotspot", "add", tmp_path / "nope", "--url", "https://a.b", "--at", "1,1"
    )
    assert code == 2 and err.count("\n") == 1 and "does not exist" in err
    (bundle / HOTSPOTS_NAME).write_text("[1, 2", encoding="utf-8")
    for argv in (
        ["add", bundle, "--url", "https://a.b", "--at", "1,1"],
        ["list", bundle],
        ["remove", bundle, "x"],
    ):
        code, _, err = run_cli(capsys, "hotspot", *argv)
        assert code == 2 and err.count("\n") == 1 and "is not valid JSON" in err, err
        assert (bundle / HOTSPOTS_NAME).read_text(encoding="utf-8") == "[1, 2"
    (bundle / HOTSPOTS_NAME).write_text(
        json.dumps(
            empty_document()
            | {
                "hotspots": [
                    link(),
                    link(hid="bad", media="../../x", kind="media", media_type="audio"),
                ]
            }
        ),
        encoding="utf-8",
    )
    code, _, err = run_cli(capsys, "hotspot", "list", bundle)
    assert code == 2 and "$.hotspots[1].media" in err and "'..'" in err, err


def test_cli_yaw_on_a_partial_panorama(tour_bundles, tmp_path, capsys):
    """A partial panorama: yaw is degrees(x / focal_px) from the left edge; a yaw past its
    right edge is refused."""
    dest = tmp_path / "part"
    shutil.copytree(tour_bundles("part-a"), dest)
    pano = Bundle.open(dest).manifest["panorama"]
    assert not pano["wraps"]
    assert main(["hotspot", "add", str(dest), "--url", "https://a.b", "--yaw", "30", "-q"]) == 0
    (h,) = load_hotspots(dest)
    assert h["panorama_xy"][0] == pytest.approx(math.radians(30) * pano["focal_px"])
    assert h["panorama_xy"][1] == pytest.approx(pano["horizon_row"])
    too_far = f"{pano['span_deg'] + 5:.1f}"
    code, _, err = run_cli(capsys, "hotspot", "add", dest, "--url", "https://a.b", "--yaw", too_far)
    assert code == 2 and "is outside the panorama" in err and "--yaw" in err, err


def test_cli_remove_unknown_id(bundle, capsys):
    code, _, err = run_cli(capsys, "hotspot", "remove", bundle, "ghost")
    assert code == 2 and "no hot spot 'ghost'" in err and err.count("\n") == 1
    assert not (bundle / HOTSPOTS_NAME).exists()
