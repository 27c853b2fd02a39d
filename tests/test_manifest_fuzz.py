"""A mutated manifest is a bundle or a BundleError (issue 13, item 4): Hypothesis changes a
valid ``manifest.json`` (types, nesting, numbers at the limits, paths) and ``Bundle.open``
either returns a bundle its consumers handle or raises :class:`BundleError`, never
anything else."""

from __future__ import annotations

import contextlib
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dmpano.bundle import Bundle
from dmpano.errors import BundleError, DmpanoError
from dmpano.synth import SweepConfig, bundled_panorama, write_sweep
from dmpano.view.site import assemble

#: how the fuzz tests run: reproducible from the seed alone, without a deadline (a build
#: of the module fixture is slow) and sharing that fixture
FUZZ = dict(
    database=None,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

SWEEP = SweepConfig(
    width=192, height=144, focal_px=192.0, seed=1, pan_deg=150.0, overlap_deg=0.0,
    pan_speed_deg=2.5,
)  # fmt: skip


@pytest.fixture(scope="module")
def valid(tmp_path_factory) -> tuple[Path, dict, Path]:
    """(a bundle folder to rewrite the manifest of, its valid manifest, a viewer dist)."""
    from dmpano.pipeline import build

    root = tmp_path_factory.mktemp("fuzz")
    write_sweep(bundled_panorama(), root / "sweep", SWEEP, video="none", verify_video=False)
    build(root / "sweep" / "frames", root / "built", stop=12)
    shutil.copytree(root / "built", root / "b")
    (root / "b" / "loop").symlink_to("loop")  # a symbolic link loop inside the bundle
    (root / "outside.jpg").write_bytes((root / "b" / "panorama.jpg").read_bytes())
    dist = root / "dist"
    dist.mkdir()
    (dist / "index.html").write_text("<!doctype html><title>t</title>")
    manifest = json.loads((root / "b" / "manifest.json").read_text(encoding="utf-8"))
    return root / "b", manifest, dist


def paths(doc: object, where: tuple = ()) -> list[tuple]:
    """Every JSON path of ``doc`` (long lists: their first three and last items)."""
    out = [where]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += paths(v, (*where, k))
    elif isinstance(doc, list):
        n = len(doc)
        for i in sorted({*range(min(n, 3)), n - 1} - {-1}):
            out += paths(doc[i], (*where, i))
    return out


LIMITS = [0, -1, 1, 2, 2**31, 2**53 + 1, 2**63, -(2**63), 10**400, -(10**400)]
FLOATS = [0.0, -0.0, 0.5, 1e-300, 5e-324, 1e308, -1e308, 1e200]
NAMES = [
    "",
    "../outside.jpg",
    "/etc/passwd",
    "loop",
    "loop/x.jpg",
    "tiles",
    "panorama.jpg",
    "a" * 300,
    "x\\y.jpg",
    "é.jpg",
]
scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.sampled_from(LIMITS),
    st.integers(-(10**6), 10**6),
    st.sampled_from(FLOATS),
    st.floats(allow_nan=False, allow_infinity=False),
    st.sampled_from(NAMES),
    st.text(max_size=8),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=8,
)


def at(doc: object, where: tuple) -> object:
    for k in where:
        doc = doc[k]
    return doc


@st.composite
def mutated(draw, manifest: dict) -> str:
    """The text of ``manifest`` after one to three mutations (or deep nesting)."""
    doc = json.loads(json.dumps(manifest))
    for _ in range(draw(st.integers(1, 3))):
        where = draw(st.sampled_from(paths(doc)))
        action = draw(st.sampled_from(["replace", "replace", "delete", "add", "nest"]))
        if not where:
            doc = draw(values) if action == "replace" else doc
            continue
        parent, key = at(doc, where[:-1]), where[-1]
        if action == "replace":
            parent[key] = draw(values)
        elif action == "delete":
            del parent[key]
        elif action == "add" and isinstance(parent, dict):
            parent[draw(st.text(max_size=6))] = draw(values)
        elif action == "add":
            parent.insert(key, draw(values))
        else:
            parent[key] = "NEST"
    text = json.dumps(doc)
    depth = draw(st.sampled_from([10, 1000, 100_000]))
    return text.replace('"NEST"', "[" * depth + "]" * depth)


def use(bundle: Bundle, dist: Path) -> None:
    """What the consumers do with a bundle: its geometry, images and the viewer site."""
    assert bundle.frames >= 0
    for t in sorted({0, bundle.frames // 2, bundle.frames - 1}):
        for call in (
            bundle.to_mosaic,
            lambda t: bundle.frame_to_panorama(t, np.array([[10.0, 20.0]])),
            lambda t: bundle.panorama_to_frame(t, np.array([[10.0, 20.0]])),
        ):
            try:
                out = call(t)
            except DmpanoError:
                continue
            assert np.asarray(out).dtype.kind == "f"
    for image in (bundle.panorama_image, bundle.mosaic_image):
        with contextlib.suppress(BundleError):
            image()
    site = assemble(bundle.path, dist)
    try:
        assert json.loads(site.site_json)["panoramas"]
        for url, _src in site.files():
            assert url.startswith("/")
    finally:
        site.close()


def test_the_valid_manifest_opens(valid):
    folder, manifest, dist = valid
    (folder / "manifest.json").write_text(json.dumps(manifest), encoding="utf-8")
    use(Bundle.open(folder), dist)


@settings(max_examples=200, **FUZZ)
@given(data=st.data())
def test_a_mutated_manifest_opens_or_is_a_bundle_error(valid, data):
    folder, manifest, dist = valid
    text = data.draw(mutated(manifest))
    (folder / "manifest.json").write_text(text, encoding="utf-8")
    try:
        bundle = Bundle.open(folder)
    except BundleError as exc:
        message = str(exc)
        assert "\n" not in message and len(message) < 2000, message
        return
    use(bundle, dist)
    pano = bundle.manifest["panorama"]
    assert isinstance(pano["width"], int) and math.isfinite(float(pano["width"]))


def nested(depth: int) -> list:
    """``[[[...[1]...]]]``, ``depth`` lists deep."""
    value: list = [1]
    for _ in range(depth - 1):
        value = [value]
    return value


def first_frame_rotation_row(doc: dict) -> None:
    doc["frames"][0]["rotation"][0] = "row"


#: the bundles of the issue that opened and then crashed a consumer: (mutation, field named)
KNOWN = [
    (lambda d: d["panorama"].__setitem__("projection", 5), "$.panorama.projection"),
    (lambda d: d["panorama"]["projection"].__setitem__("kind", "x"), "$.panorama.projection"),
    (lambda d: d["panorama"]["projection"].__setitem__("focal_px", "9"), "focal_px"),
    (lambda d: d["panorama"]["projection"].__setitem__("focal_px", 0), "focal_px"),
    (lambda d: d["panorama"]["projection"].pop("focal_px"), "focal_px"),
    (lambda d: d["panorama"]["projection"].__setitem__("yaw0_rad", None), "yaw0_rad"),
    (lambda d: d["frames"][0].__setitem__("rotation", "r"), "$.frames[0].rotation"),
    (first_frame_rotation_row, "$.frames[0].rotation"),
    (lambda d: d["panorama"].__setitem__("width", 10**400), "$.panorama.width"),
    (lambda d: d["panorama"].__setitem__("width", 10**7), "$.panorama.width"),
    (lambda d: d["frames"][0]["params"].__setitem__("tu", 10**30), "$.frames[0].params.tu"),
    (lambda d: d["build"].__setitem__("x", nested(40)), "$.build.x"),
]


@pytest.mark.parametrize(("mutate", "field"), KNOWN)
def test_the_issue_bundles_are_refused_naming_the_field(valid, mutate, field):
    folder, manifest, _ = valid
    doc = json.loads(json.dumps(manifest))
    mutate(doc)
    (folder / "manifest.json").write_text(json.dumps(doc), encoding="utf-8")
    with pytest.raises(BundleError) as info:
        Bundle.open(folder)
    assert field in str(info.value), str(info.value)


@pytest.mark.parametrize("text", ["[" * 100_000 + "]" * 100_000, '{"a": 1e400}'])
def test_deep_nesting_and_infinite_numbers_are_bundle_errors(valid, text):
    folder, _, _ = valid
    (folder / "manifest.json").write_text(text, encoding="utf-8")
    with pytest.raises(BundleError):
        Bundle.open(folder)


@settings(max_examples=300, **FUZZ)
@given(data=st.data())
def test_the_fast_schema_check_agrees_with_jsonschema(valid, data):
    """The build's yes/no check (fastjsonschema) and jsonschema, which names the problem,
    give every mutated manifest the same verdict (the schema is draft 2020-12; the fast
    check reads it as draft 7)."""
    import jsonschema

    from dmpano.bundle.manifest import _schema_valid, _value_problem, manifest_schema

    _, manifest, _ = valid
    try:
        doc = json.loads(data.draw(mutated(manifest)))
    except RecursionError:
        return  # too deep for Python's parser: refused before any schema is asked
    if not isinstance(doc, dict) or _value_problem(doc) is not None:
        return  # refused before the schema is asked (depth, huge or infinite numbers)
    expected = jsonschema.Draft202012Validator(manifest_schema()).is_valid(doc)
    assert _schema_valid(doc) == expected
