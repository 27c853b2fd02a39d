"""dmpano.bundle: manifest schema, atomic writer, Bundle reader, equirect copy with XMP."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import cv2
import jsonschema
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpano.bundle import (
    FORMAT,
    VERSION,
    Bundle,
    BundleWriter,
    build_section,
    cylinder_to_equirect,
    read_xmp,
    validate_manifest,
    write_jpeg_with_xmp,
)
from dmpano.bundle.jsonfile import dumps_lines
from dmpano.bundle.manifest import manifest_schema
from dmpano.errors import BundleError, OutputError, ParameterError
from dmpano.geometry import Similarity, apply_homography
from dmpano.mosaic.cone import ConeGeometry

ROOT = Path(__file__).resolve().parents[1]
FW, FH = 64, 48  # frame size

# a tilted sweep (P'Q' turned against PQ: the sector has an apex) and a level one
TILTED = ((31.5, 0.0), (31.5, 47.0), (331.5, 6.0), (329.5, 53.0))
LEVEL = ((31.5, 0.0), (31.5, 47.0), (331.5, 2.0), (331.5, 49.0))


def translation(dx: float, dy: float) -> np.ndarray:
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def frame_entry(index: int, to_mosaic: np.ndarray, to_prev: np.ndarray) -> dict:
    theta = Similarity.from_pixel_matrix(to_prev, FW, FH)
    tu, tv, alpha, s = theta.as_tuple()
    return {
        "index": index,
        "to_prev": to_prev.tolist(),
        "status": "first" if index == 0 else "ok",
        "params": {"tu": tu, "tv": tv, "alpha": alpha, "s": s},
        "confidence": 0.0 if index == 0 else 0.8,
        "residual_sad": 0.0 if index == 0 else 3.5,
        "corrected": False,
        "to_mosaic": to_mosaic.tolist(),
        "in_panorama": True,
    }


def make_manifest(
    cone: ConeGeometry | None, mosaic_shape=(60, 340), equirect=None, step: int = 1
) -> dict:
    """A complete manifest: three frames (frame 2 is past the closure), cone or partial.

    Input frame numbers are ``0, step, 2 step``."""
    mats = [np.eye(3), translation(150.0, 3.0), translation(300.0, 5.0)]
    frames = [
        frame_entry(i * step, m, np.linalg.inv(mats[i - 1]) @ m if i else np.eye(3))
        for i, m in enumerate(mats)
    ]
    mh, mw = mosaic_shape
    mosaic = {"image": "mosaic_conic.jpg", "width": mw, "height": mh, "origin": [-2.0, -5.0]}
    if cone is not None:
        pano = {
            "image": "panorama.jpg",
            "width": cone.width,
            "height": cone.height,
            "wraps": True,
            "span_deg": 360.0,
            "focal_px": cone.focal,
            "horizon_row": (cone.height - 1) / 2.0,
            "cone": cone.to_dict(),
            "mosaic": mosaic,
            "equirect": equirect,
            "closure": {"frame": 2 * step, "residual_before_px": 4.0, "residual_after_px": 0.5},
        }
    else:
        pano = {
            "image": "panorama.jpg",
            "width": mw,
            "height": mh,
            "wraps": False,
            "span_deg": 200.0,
            "focal_px": 80.0,
            "horizon_row": 25.0,
            "cone": None,
            "mosaic": mosaic,
            "equirect": None,
            "closure": {"frame": None, "residual_before_px": None, "residual_after_px": None},
        }
    return {
        "format": FORMAT,
        "version": VERSION,
        "source": {
            "path": "sweep.mp4",
            "kind": "video",
            "frame_count": 3,
            "fps": 30.0,
            "width": FW,
            "height": FH,
        },
        "frames": frames,
        "panorama": pano,
        "objects": {"tracks": []},
        "zoom_spots": [],
        "hotspots": [],
        "build": build_section({"motion": 1.5, "mosaic": 0.25}, {"motion": {"levels": 3}}),
    }


def smooth_random(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A random BGR image without fine detail (so that JPEG keeps it close)."""
    small = rng.integers(0, 256, (h // 8 + 2, w // 8 + 2, 3), dtype=np.uint8)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def write_bundle(
    out: Path, cone: ConeGeometry | None, force: bool = False, seed: int = 0, step: int = 1
):
    """Write a small bundle with random images; return (manifest, panorama image)."""
    rng = np.random.default_rng(seed)
    mosaic = smooth_random(rng, 60, 340)
    with BundleWriter(out, force=force) as w:
        if cone is not None:
            pano = smooth_random(rng, cone.height, cone.width)
            f, hz = cone.focal, (cone.height - 1) / 2.0
            eq, gpano = cylinder_to_equirect(pano, f, hz)
            write_jpeg_with_xmp(w.path / "panorama_equirect.jpg", eq, gpano)
            equirect = {"image": "panorama_equirect.jpg", **gpano}
            doc = make_manifest(cone, equirect=equirect, step=step)
        else:
            pano = mosaic
            doc = make_manifest(None, step=step)
        w.write_image("panorama.jpg", pano)
        w.write_image("mosaic_conic.jpg", mosaic)
        w.write_json("manifest.json", doc)
    return doc, pano


@pytest.fixture(scope="module")
def tilted() -> ConeGeometry:
    g = ConeGeometry.from_segments(*TILTED)
    assert g.apex is not None
    return g


# ---- schema --------------------------------------------------------------------------


def test_schema_is_valid_and_docs_copy_identical():
    schema = manifest_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    canonical = (ROOT / "src" / "dmpano" / "bundle" / "manifest.schema.json").read_bytes()
    assert (ROOT / "docs" / "manifest.schema.json").read_bytes() == canonical
    assert json.loads(canonical) == schema


def test_valid_manifests_pass(tilted):
    validate_manifest(make_manifest(tilted))
    validate_manifest(make_manifest(ConeGeometry.from_segments(*LEVEL)))
    validate_manifest(make_manifest(None))
    doc = make_manifest(tilted)
    doc["future_key"] = {"x": 1}  # readers ignore unknown keys (versioning policy)
    doc["frames"][0]["reason"] = ""
    first, last = doc["frames"][0]["index"], doc["frames"][-1]["index"]
    level = {"scale": 1.0, "image": "zoom/1/level_0.jpg", "width": 4, "height": 3}
    level |= {"rect_in_parent": [0, 0, 4, 3], "rect_in_panorama": [0, 0, 4, 3]}
    doc["zoom_spots"].append(
        {
            "id": 1,
            "first": first,
            "last": last,
            "panorama_rect": [0, 0, 4, 3],
            "levels": [level | {"frame": first}, level | {"frame": last, "scale": 1.5}],
            "anything": [1, 2],
        }
    )
    validate_manifest(doc)


DEL = object()  # remove the key


MUTATIONS = [
    # (id, dotted location, new value (DEL: remove; callable: of the old value),
    #  expected JSON path in the message, expected words)
    ("missing status", "frames.1.status", DEL, "$.frames[1].status", "missing"),
    ("missing source", "source", DEL, "$.source", "missing"),
    ("missing created", "build.created", DEL, "$.build.created", "missing"),
    ("missing tracks", "objects.tracks", DEL, "$.objects.tracks", "missing"),
    ("missing theta", "panorama.cone.theta_rad", DEL, "$.panorama.cone.theta_rad", "missing"),
    ("newer version", "version", 2, "$.version", "newer"),
    ("version str", "version", "1", "$.version", "expected 1"),
    ("version bool", "version", True, "$.version", "expected 1"),
    ("other format", "format", "dmpano-motion", "$.format", "not a dmpano bundle"),
    ("matrix entry", "frames.0.to_prev.1.2", "x", "$.frames[0].to_prev[1][2]", "expected number"),
    ("matrix rows", "frames.0.to_mosaic", [[1, 0, 0]] * 2, "$.frames[0].to_mosaic", "at least 3"),
    ("wraps str", "panorama.wraps", "yes", "$.panorama.wraps", "expected boolean"),
    ("width float", "panorama.mosaic.width", 3.5, "$.panorama.mosaic.width", "expected integer"),
    ("fps zero", "source.fps", 0, "$.source.fps", "> 0"),
    ("confidence", "frames.2.confidence", 1.5, "$.frames[2].confidence", "<= 1"),
    ("image folder", "panorama.image", "../x.jpg", "$.panorama.image", "matching"),
    ("tracks dict", "objects.tracks", {}, "$.objects.tracks", "expected array"),
    ("frames empty", "frames", [], "$.frames", "at least 1"),
    # cross-field rules
    ("indices", "frames.2.index", 1, "$.frames[2].index", "increase"),
    ("pano width", "panorama.width", lambda w: w + 1, "$.panorama.width", "cone.width"),
    ("closure", "panorama.closure.frame", 3, "$.panorama.closure.frame", "not the index"),
    ("span", "panorama.span_deg", 300.0, "$.panorama.span_deg", "360"),
    ("to_mosaic", "frames.1.to_mosaic", None, "$.frames[1].to_mosaic", "in_panorama"),
]


@pytest.mark.parametrize(
    ("where", "value", "path", "words"), [m[1:] for m in MUTATIONS], ids=[m[0] for m in MUTATIONS]
)
def test_schema_rejects_with_field_named(tilted, where, value, path, words):
    doc = make_manifest(tilted)
    *parents, last = [int(k) if k.isdigit() else k for k in where.split(".")]
    target = doc
    for k in parents:
        target = target[k]
    if value is DEL:
        del target[last]
    else:
        target[last] = value(target[last]) if callable(value) else value
    with pytest.raises(BundleError) as err:
        validate_manifest(doc)
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith(f"manifest.json: {path}: "), msg
    assert words in msg, msg
    assert "dmpano build" in msg


def test_not_an_object():
    with pytest.raises(BundleError, match=r"\$: expected object, got array"):
        validate_manifest([])


def test_partial_rules():
    doc = make_manifest(None)
    doc["panorama"]["wraps"] = True
    with pytest.raises(BundleError, match=r"\$\.panorama\.cone: null but wraps"):
        validate_manifest(doc)
    doc = make_manifest(None)
    doc["panorama"]["width"] += 1
    with pytest.raises(BundleError, match=r"\$\.panorama\.width: a partial panorama"):
        validate_manifest(doc)


# ---- writer --------------------------------------------------------------------------


def _leftovers(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if p.name.startswith("."))


def test_write_and_reopen(tmp_path, tilted):
    out = tmp_path / "b"
    doc, pano = write_bundle(out, tilted)
    assert _leftovers(tmp_path) == []
    assert sorted(p.name for p in out.iterdir()) == [
        "manifest.json",
        "mosaic_conic.jpg",
        "panorama.jpg",
        "panorama_equirect.jpg",
    ]
    b = Bundle.open(out)
    assert b.path == out
    assert b.manifest == json.loads(json.dumps(doc))
    assert b.frames == 3
    assert b.cone == tilted
    assert b.frame(1)["status"] == "ok"
    img = b.panorama_image()
    assert img.shape == pano.shape and img.dtype == np.uint8
    assert np.abs(img.astype(int) - pano).mean() < 4  # JPEG: lossy but close
    assert b.panorama_image() is img  # cached
    assert b.mosaic_image().shape == (60, 340, 3)
    assert Bundle.open(out / "manifest.json").frames == 3


def test_existing_folder_refused_then_replaced(tmp_path, tilted):
    out = tmp_path / "b"
    write_bundle(out, None)
    with pytest.raises(OutputError, match=r"b exists; pass --force to replace it"):
        BundleWriter(out)
    (out / "stale.txt").write_text("old")
    write_bundle(out, tilted, force=True)
    assert not (out / "stale.txt").exists()
    assert Bundle.open(out).cone == tilted
    assert _leftovers(tmp_path) == []


def test_output_is_a_file(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match="not a folder"):
        BundleWriter(tmp_path / "f", force=True)


@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt])
def test_exception_leaves_nothing(tmp_path, tilted, exc):
    out = tmp_path / "b"
    with pytest.raises(exc), BundleWriter(out) as w:
        w.write_json("manifest.json", make_manifest(None))
        w.write_image("panorama.jpg", np.zeros((60, 340, 3), np.uint8))
        assert w.path.parent == tmp_path and w.path.name.startswith(".b.tmp-")
        raise exc()
    assert list(tmp_path.iterdir()) == []


def test_exception_with_force_keeps_old_bundle(tmp_path, tilted):
    out = tmp_path / "b"
    write_bundle(out, tilted)
    before = (out / "manifest.json").read_bytes()
    with pytest.raises(KeyboardInterrupt), BundleWriter(out, force=True) as w:
        w.write_image("panorama.jpg", np.zeros((8, 8, 3), np.uint8))
        raise KeyboardInterrupt
    assert (out / "manifest.json").read_bytes() == before
    assert _leftovers(tmp_path) == []


def test_invalid_or_missing_manifest_at_exit_leaves_nothing(tmp_path, tilted):
    out = tmp_path / "b"
    with pytest.raises(BundleError, match=r"no manifest\.json was written"), BundleWriter(out) as w:
        w.write_image("panorama.jpg", np.zeros((8, 8, 3), np.uint8))
    assert list(tmp_path.iterdir()) == []
    # valid schema but an image it names was never written
    missing = r"\$\.panorama\.mosaic\.image names mosaic_conic"
    with pytest.raises(BundleError, match=missing), BundleWriter(out) as w:
        w.write_image("panorama.jpg", np.zeros((60, 340, 3), np.uint8))
        w.write_json("manifest.json", make_manifest(None))
    assert list(tmp_path.iterdir()) == []
    # an invalid manifest is refused as soon as it is written
    doc = make_manifest(tilted)
    del doc["frames"][0]["params"]["s"]
    early = r"\$\.frames\[0\]\.params\.s: missing"
    with pytest.raises(BundleError, match=early), BundleWriter(out) as w:
        w.write_json("manifest.json", doc)
    assert list(tmp_path.iterdir()) == []
    # a manifest written behind write_json's back (or changed after it) is checked at exit
    late = r"invalid manifest\.json: " + early
    with pytest.raises(BundleError, match=late), BundleWriter(out) as w:
        w.write_image("panorama.jpg", np.zeros((60, 340, 3), np.uint8))
        w.write_image("mosaic_conic.jpg", np.zeros((60, 340, 3), np.uint8))
        w.write_json("manifest.json", make_manifest(None))
        bad = make_manifest(None)
        del bad["frames"][0]["params"]["s"]
        (w.path / "manifest.json").write_text(json.dumps(bad))
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(BundleError, match="not readable JSON"), BundleWriter(out) as w:
        (w.path / "manifest.json").write_text("{")
    assert list(tmp_path.iterdir()) == []


def test_write_json_converts_numpy_and_refuses_nan(tmp_path):
    with pytest.raises(RuntimeError), BundleWriter(tmp_path / "b") as w:
        p = w.write_json("extra.json", {"a": np.float32(1.5), "m": np.eye(2), "n": np.int64(3)})
        assert json.loads(p.read_text()) == {"a": 1.5, "m": [[1.0, 0.0], [0.0, 1.0]], "n": 3}
        with pytest.raises(ParameterError, match=r"\$\.x\[1\] is nan"):
            w.write_json("bad.json", {"x": [0.0, float("nan")]})
        with pytest.raises(ParameterError, match="name"):
            w.write_json("../escape.json", {})
        raise RuntimeError
    assert not (tmp_path / "escape.json").exists()


_JSON = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=6) | st.dictionaries(st.text(max_size=6), inner, max_size=6)
    ),
    max_leaves=60,
)


@settings(max_examples=300, deadline=None)
@given(doc=_JSON, depth=st.integers(0, 3))
def test_dumps_lines_is_the_document(doc, depth):
    """Whatever the layout, the text parses back to the document (strings with newlines,
    quotes and non-ASCII, nested empties, keys that look like JSON)."""
    assert json.loads(dumps_lines(doc, expand_depth=depth)) == doc


def test_dumps_lines_puts_a_frame_a_line():
    """A manifest's frames and sprites are a line each (a contour of 300 points stays on
    its line), its top two levels a member a line, and it is the C encoder's size."""
    contour = [[float(i), float(i) + 0.5] for i in range(300)]
    frames = [{"index": i, "params": {"s": 1.0}, "to_prev": np.eye(3).tolist()} for i in range(50)]
    sprites = [{"index": i, "contour": contour} for i in range(4)]
    doc = {
        "format": "x",
        "source": {"a": 1, "b": "é\n"},
        "frames": frames,
        "objects": {"tracks": [{"id": 1, "frames": sprites}]},
    }
    text = dumps_lines(doc)
    assert json.loads(text) == doc
    lines = text.split("\n")
    assert sum('"to_prev"' in ln for ln in lines) == 50  # each frame whole on one line
    assert sum('"contour"' in ln for ln in lines) == 4
    assert ' "source":{' in lines and '  "a":1,' in lines  # the top two levels opened
    compact = json.dumps(doc, separators=(",", ":"), ensure_ascii=False)
    assert len(text) < 1.1 * len(compact)
    with pytest.raises(TypeError):
        dumps_lines({"frames": [{"a": 1}], "k": {1: {"x": {}}}})  # a key JSON would rename


# ---- Bundle.open errors ----------------------------------------------------------------


def test_open_missing_folder_and_not_a_bundle(tmp_path):
    with pytest.raises(BundleError, match="does not exist"):
        Bundle.open(tmp_path / "nope")
    (tmp_path / "file").write_text("x")
    with pytest.raises(BundleError, match="is not a folder"):
        Bundle.open(tmp_path / "file")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BundleError, match=r"has no manifest\.json"):
        Bundle.open(tmp_path / "empty")


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ('{"format": "dmpano-bundle", ', "not valid JSON"),
        ('{"format": NaN}', "NaN is not valid JSON"),
        ("", "not valid JSON"),
    ],
)
def test_open_corrupt_json(tmp_path, tilted, text, words):
    out = tmp_path / "b"
    write_bundle(out, tilted)
    (out / "manifest.json").write_text(text)
    with pytest.raises(BundleError) as err:
        Bundle.open(out)
    msg = str(err.value)
    assert words in msg and "dmpano build" in msg and "\n" not in msg


def test_open_wrong_version_and_schema_error(tmp_path, tilted):
    out = tmp_path / "b"
    doc, _ = write_bundle(out, tilted)
    bad = copy.deepcopy(doc)
    bad["version"] = 7
    (out / "manifest.json").write_text(json.dumps(bad))
    with pytest.raises(BundleError, match=r"manifest\.json: \$\.version: bundle version 7"):
        Bundle.open(out)
    bad = copy.deepcopy(doc)
    bad["frames"][1]["corrected"] = "no"
    (out / "manifest.json").write_text(json.dumps(bad))
    with pytest.raises(BundleError, match=r"\$\.frames\[1\]\.corrected: expected boolean"):
        Bundle.open(out)


def test_open_missing_image(tmp_path, tilted):
    out = tmp_path / "b"
    write_bundle(out, tilted)
    (out / "panorama_equirect.jpg").unlink()
    with pytest.raises(BundleError, match=r"\$\.panorama\.equirect\.image names"):
        Bundle.open(out)


def test_panorama_image_size_mismatch(tmp_path, tilted):
    out = tmp_path / "b"
    write_bundle(out, tilted)
    cv2.imwrite(str(out / "panorama.jpg"), np.zeros((5, 7, 3), np.uint8))
    b = Bundle.open(out)  # lazy: the size is checked on load
    with pytest.raises(BundleError, match="is 7x5 but the manifest says"):
        b.panorama_image()


# ---- coordinates -----------------------------------------------------------------------


@pytest.mark.parametrize("segments", [TILTED, LEVEL], ids=["tilted", "level"])
def test_frame_to_panorama_agrees_with_cone(tmp_path, segments):
    cone = ConeGeometry.from_segments(*segments)
    write_bundle(tmp_path / "b", cone)
    b = Bundle.open(tmp_path / "b")
    rng = np.random.default_rng(1)
    xy = rng.uniform([0, 0], [FW - 1, FH - 1], (50, 2))
    for t in range(b.frames):
        to_mosaic = np.asarray(b.manifest["frames"][t]["to_mosaic"])
        expected = cone.mosaic_to_panorama(apply_homography(to_mosaic, xy))
        got = b.frame_to_panorama(t, xy)
        assert got.shape == (50, 2)
        assert np.all((got[:, 0] >= -0.5) & (got[:, 0] < cone.width - 0.5))
        dl = got[:, 0] - expected[:, 0]
        # equal up to whole turns
        assert np.allclose(dl / cone.width, np.round(dl / cone.width), atol=1e-9)
        assert np.allclose(got[:, 1], expected[:, 1], atol=1e-9)
        # back to the mosaic: the same point, possibly one turn away (the frame past closure)
        back = b.panorama_to_frame(t, got)
        assert np.allclose(back, xy, atol=1e-6)
    # frame 2 straddles P' (one turn later): its right part wraps to the start
    ends = [[0.0, 20.0], [FW - 1.0, 20.0]]
    lr = b.frame_to_panorama(2, ends)
    raw = cone.mosaic_to_panorama(apply_homography(b.to_mosaic(2), ends))
    assert raw[0, 0] < cone.width - 0.5 and np.isclose(lr[0, 0], raw[0, 0])
    assert raw[1, 0] > cone.width - 0.5 and np.isclose(lr[1, 0], raw[1, 0] - cone.width)
    # a single point (2,) is accepted
    assert b.frame_to_panorama(0, (10.0, 10.0)).shape == (1, 2)


def test_frame_to_panorama_partial(tmp_path):
    write_bundle(tmp_path / "b", None)
    b = Bundle.open(tmp_path / "b")
    assert b.cone is None
    xy = np.array([[0.0, 0.0], [10.0, 20.0]])
    got = b.frame_to_panorama(1, xy)
    # mosaic coordinates (frame 1 at +150, +3) minus the origin (-2, -5)
    assert np.allclose(got, xy + np.array([150.0 + 2.0, 3.0 + 5.0]))
    assert np.allclose(b.panorama_to_frame(1, got), xy)
    # the partial panorama image is the conic mosaic image
    assert b.panorama_image().shape == b.mosaic_image().shape


def test_positions_and_input_indices(tmp_path, tilted):
    """Manifest fields use input frame numbers; the coordinate methods take positions."""
    write_bundle(tmp_path / "b", tilted, step=5)
    b = Bundle.open(tmp_path / "b")
    assert [b.frame(t)["index"] for t in range(b.frames)] == [0, 5, 10]
    e = b.manifest["panorama"]["closure"]["frame"]
    assert e == 10 and b.position(e) == 2
    with pytest.raises(ParameterError, match=r"^index: "):
        b.position(3)


def test_frame_index_checked(tmp_path, tilted):
    write_bundle(tmp_path / "b", tilted)
    b = Bundle.open(tmp_path / "b")
    for bad in (-1, 3, 1.0, True):
        with pytest.raises(ParameterError, match=r"^t: expected a frame position in \[0, 2\]"):
            b.frame_to_panorama(bad, [[0.0, 0.0]])
    with pytest.raises(ParameterError, match="xy"):
        b.frame_to_panorama(0, np.zeros((3, 3)))


# ---- equirect --------------------------------------------------------------------------


def test_xmp_written_and_parsed(tmp_path, tilted):
    write_bundle(tmp_path / "b", tilted)
    b = Bundle.open(tmp_path / "b")
    eq = b.manifest["panorama"]["equirect"]
    path = b.path / eq["image"]
    data = path.read_bytes()
    assert data[:2] == b"\xff\xd8"
    # APP0 (JFIF) first, then our APP1 with the XMP namespace
    assert data[2:4] == b"\xff\xe0"
    app1 = 4 + int.from_bytes(data[4:6], "big")
    assert data[app1 : app1 + 2] == b"\xff\xe1"
    assert data[app1 + 4 :].startswith(b"http://ns.adobe.com/xap/1.0/\x00")
    xmp = read_xmp(path)
    assert xmp["ProjectionType"] == "equirectangular"
    assert xmp["UsePanoramaViewer"] is True
    assert xmp["FullPanoWidthPixels"] == tilted.width
    assert xmp["FullPanoHeightPixels"] == tilted.width // 2
    img = cv2.imread(str(path))
    assert img is not None
    assert xmp["CroppedAreaImageWidthPixels"] == img.shape[1] == tilted.width
    assert xmp["CroppedAreaImageHeightPixels"] == img.shape[0]
    assert xmp["CroppedAreaLeftPixels"] == 0
    assert 0 < xmp["CroppedAreaTopPixels"] < tilted.width // 4
    assert {k: v for k, v in eq.items() if k not in ("image", "scale")} == xmp


def test_read_xmp_attribute_form_and_no_xmp(tmp_path):
    plain = tmp_path / "plain.jpg"
    cv2.imwrite(str(plain), np.zeros((4, 4, 3), np.uint8))
    assert read_xmp(plain) == {}
    from dmpano.bundle.equirect import jpeg_with_xmp

    packet = (
        b'<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF '
        b'xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#"><rdf:Description '
        b'xmlns:GPano="http://ns.google.com/photos/1.0/panorama/" '
        b'GPano:FullPanoWidthPixels="100" GPano:PoseHeadingDegrees="12.5"/>'
        b"</rdf:RDF></x:xmpmeta>"
    )
    attr = tmp_path / "attr.jpg"
    attr.write_bytes(jpeg_with_xmp(plain.read_bytes(), packet))
    assert read_xmp(attr) == {"FullPanoWidthPixels": 100, "PoseHeadingDegrees": 12.5}


def _row_centroids(img: np.ndarray) -> np.ndarray:
    """Intensity-weighted mean row of every column of a grey image."""
    w = img.astype(np.float64)
    rows = np.arange(img.shape[0], dtype=np.float64)[:, None]
    return (w * rows).sum(axis=0) / w.sum(axis=0)


def test_equirect_horizon_stays_on_equator():
    w, h, hz = 720, 200, 100.0
    f = w / (2 * math.pi)
    pano = np.zeros((h, w), np.uint8)
    pano[int(hz), :] = 255
    eq, gp = cylinder_to_equirect(pano, f, hz)
    assert eq.shape == (gp["CroppedAreaImageHeightPixels"], w)
    assert gp["FullPanoWidthPixels"] == w and gp["FullPanoHeightPixels"] == w // 2
    equator = (w // 2) / 2.0 - 0.5 - gp["CroppedAreaTopPixels"]  # pixel-centre row
    c = _row_centroids(eq)
    assert np.allclose(c, equator, atol=0.05)
    # the crop covers exactly the cylinder's latitudes
    lat_top = math.degrees(math.atan((-0.5 - hz) / f))
    lat_bot = math.degrees(math.atan((h - 0.5 - hz) / f))
    deg_per_row = 180.0 / (w // 2)
    top_edge = -90.0 + gp["CroppedAreaTopPixels"] * deg_per_row
    bottom_edge = top_edge + eq.shape[0] * deg_per_row
    assert top_edge <= lat_top < top_edge + deg_per_row
    assert bottom_edge - deg_per_row < lat_bot <= bottom_edge


@pytest.mark.parametrize("dh", [-70.0, -40.0, -12.5, 25.0, 60.0, 90.0])
def test_equirect_latitude_of_a_height(dh):
    """A line at height dh px from the horizon lands at latitude atan(dh / f) (± 0.5 px)."""
    w, h, hz = 900, 260, 110.3
    f = 120.0  # not w / 2 pi: the cylinder's radius is a free parameter
    rows = np.arange(h, dtype=np.float64)[:, None]
    line = 255.0 * np.exp(-0.5 * ((rows - (hz + dh)) / 1.2) ** 2)
    pano = np.repeat(line, w, axis=1).round().astype(np.uint8)
    pano = np.dstack([pano, pano, pano])
    eq, gp = cylinder_to_equirect(pano, f, hz)
    assert eq.shape == (gp["CroppedAreaImageHeightPixels"], w, 3)
    full = w // 2
    lat = math.atan(dh / f)
    expected = full * (lat + math.pi / 2) / math.pi - 0.5 - gp["CroppedAreaTopPixels"]
    c = _row_centroids(eq[:, :, 1])
    assert np.all(np.abs(c - expected) < 0.5), (c.min(), c.max(), expected)


def test_equirect_matches_the_true_sphere():
    """Cylinder rendered from a real equirect by dmpano.synth -> back: the original rows."""
    from dmpano.synth.cylinder import render_cylinder

    img = cv2.imread(str(ROOT / "src" / "dmpano" / "data" / "examplepano.jpg"))
    if img is None:
        pytest.skip("bundled panorama missing")
    w, h, hz = 1024, 220, 120.0
    sphere = cv2.resize(img, (w, w // 2), interpolation=cv2.INTER_AREA)
    f = w / (2 * math.pi)
    # synth's column x looks at yaw0 + 2 pi x / w: put it on the sphere's column x
    yaw0 = math.degrees((0.5 / w - 0.5) * 2 * math.pi)
    cyl = render_cylinder(sphere, f, h, horizon_row=hz, width=w, yaw0_deg=yaw0, supersample=1)
    eq, gp = cylinder_to_equirect(cyl, f, hz)
    top = gp["CroppedAreaTopPixels"]
    ref = sphere[top : top + eq.shape[0]].astype(int)
    err = np.abs(eq.astype(int) - ref).mean()
    off_by_one_row = np.abs(eq.astype(int) - np.roll(ref, 1, axis=0)).mean()
    assert err < 4.0 and err < 0.5 * off_by_one_row, (err, off_by_one_row)


def test_a_capped_equirect_is_the_true_sphere_at_the_cap():
    """A cylinder wider than max_width: the equirect comes out max_width wide and still
    matches the sphere it was rendered from, shrunk to that width (rows and columns)."""
    from dmpano.synth.cylinder import render_cylinder

    img = cv2.imread(str(ROOT / "src" / "dmpano" / "data" / "examplepano.jpg"))
    if img is None:
        pytest.skip("bundled panorama missing")
    w, h, hz, cap = 2048, 440, 240.0, 1000
    sphere = cv2.resize(img, (w, w // 2), interpolation=cv2.INTER_AREA)
    f = w / (2 * math.pi)
    yaw0 = math.degrees((0.5 / w - 0.5) * 2 * math.pi)
    cyl = render_cylinder(sphere, f, h, horizon_row=hz, width=w, yaw0_deg=yaw0, supersample=1)
    eq, gp = cylinder_to_equirect(cyl, f, hz, max_width=cap)
    assert eq.shape[1] == cap == gp["FullPanoWidthPixels"] == gp["CroppedAreaImageWidthPixels"]
    assert gp["FullPanoHeightPixels"] == cap // 2
    assert gp["CroppedAreaImageHeightPixels"] == eq.shape[0]
    small = cv2.resize(sphere, (cap, cap // 2), interpolation=cv2.INTER_AREA)
    top = gp["CroppedAreaTopPixels"]
    ref = small[top : top + eq.shape[0]].astype(int)
    err = np.abs(eq.astype(int) - ref).mean()
    off_by_one_row = np.abs(eq.astype(int) - np.roll(ref, 1, axis=0)).mean()
    off_by_one_col = np.abs(eq.astype(int) - np.roll(ref, 1, axis=1)).mean()
    assert err < 4.0 and err < 0.5 * min(off_by_one_row, off_by_one_col), (
        err,
        off_by_one_row,
        off_by_one_col,
    )
    # a cylinder narrower than the cap is left as it is
    same, gp_same = cylinder_to_equirect(cyl, f, hz, max_width=w)
    assert gp_same == cylinder_to_equirect(cyl, f, hz)[1] and same.shape[1] == w


def test_equirect_keeps_columns():
    w, h = 360, 120
    pano = np.zeros((h, w, 3), np.uint8)
    pano[:, 100] = 255
    eq, _ = cylinder_to_equirect(pano, w / (2 * math.pi), 60.0)
    assert np.all(eq[:, 100] == 255) and eq[:, :100].max() == 0 and eq[:, 101:].max() == 0


def test_equirect_parameters_checked(tmp_path):
    with pytest.raises(ParameterError, match="pano"):
        cylinder_to_equirect(np.zeros((4, 4), np.float32), 10.0, 2.0)
    with pytest.raises(ParameterError, match="focal_px"):
        cylinder_to_equirect(np.zeros((4, 4), np.uint8), 0.0, 2.0)
    with pytest.raises(ParameterError, match="horizon_row"):
        cylinder_to_equirect(np.zeros((4, 4), np.uint8), 1.0, float("nan"))
    for bad in (1, -3, 2.5, True):
        with pytest.raises(ParameterError, match="max_width"):
            cylinder_to_equirect(np.zeros((4, 4), np.uint8), 1.0, 2.0, max_width=bad)
    with pytest.raises(OutputError, match="JPEG only"):
        write_jpeg_with_xmp(tmp_path / "x.png", np.zeros((4, 4, 3), np.uint8), {})
    with pytest.raises(ParameterError, match="gpano"):
        write_jpeg_with_xmp(tmp_path / "x.jpg", np.zeros((4, 4, 3), np.uint8), {"a b": 1})
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        ({"focal_sigma_px": 10.0, "focal_range_px": [950.0, 1060.0]}, "about 120° ± 1°"),
        ({"focal_sigma_px": None}, "about 120°"),
        ({"focal_sigma_px": 0.0, "focal_range_px": [1000.0, None]}, "at most 120°"),
    ],
)
def test_the_span_is_said_as_the_focal_length_allows(extra, words):
    """A measured open pan's span with its uncertainty; a long lens's (its focal length
    bounded from below only) as an upper bound."""
    from dmpano.bundle.manifest import span_words

    assert span_words({"span_deg": 120.0, "focal_px": 1000.0, **extra}) == words
