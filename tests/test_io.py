"""dmpano.io: frame sources, image helpers, atomic writes."""

from __future__ import annotations

import json
import shutil
import subprocess
import tracemalloc
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpano.errors import DmpanoError, InputError, OutputError, ParameterError
from dmpano.io import (
    DEFAULT_FPS,
    Frame,
    FrameSource,
    atomic_path,
    atomic_write_text,
    imread,
    imwrite,
    natural_key,
    open_frames,
    require_frames,
)
from dmpano.io.frames import VideoSource

W, H = 64, 48


def level(i: int) -> int:
    """Grey level of synthetic frame ``i`` (distinct and inside 0-255 for i < 20)."""
    return 16 + 12 * i


def close_to_level(image: np.ndarray, i: int) -> bool:
    """Whether a decoded video frame is frame ``i`` (mp4v shifts flat levels by ~3)."""
    return abs(float(image.mean()) - level(i)) < 6


def write_video(path: Path, n: int, size=(W, H), *, fourcc="mp4v", texture=False) -> Path:
    """A small video of ``n`` frames: flat grey levels, or a texture sliding left."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 25.0, size)
    assert writer.isOpened(), "test setup: VideoWriter could not open"
    rng = np.random.default_rng(0)
    tex = rng.integers(0, 256, (size[1], size[0] * 2, 3), dtype=np.uint8)
    for i in range(n):
        if texture:
            frame = np.ascontiguousarray(np.roll(tex, -2 * i, axis=1)[:, : size[0]])
        else:
            frame = np.full((size[1], size[0], 3), level(i), np.uint8)
        writer.write(frame)
    writer.release()
    return path


def write_images(folder: Path, names, size=(W, H), *, grey=False) -> list[Path]:
    """One image per name; image k (in the given order) has grey level ``level(k % 20)``."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, name in enumerate(names):
        shape = (size[1], size[0]) if grey else (size[1], size[0], 3)
        p = folder / name
        assert cv2.imwrite(str(p), np.full(shape, level(k % 20), np.uint8))
        paths.append(p)
    return paths


def levels_of(source) -> list[int]:
    return [round(float(f.image.mean())) for f in source]


# --- natural order -------------------------------------------------------------------------


def test_natural_key_orders_numbers_by_value():
    names = ["img10.png", "img2.png", "IMG1.png", "img02b.png", "img1.png"]
    assert sorted(names, key=natural_key) == [
        "IMG1.png",
        "img1.png",
        "img2.png",
        "img02b.png",
        "img10.png",
    ]


@settings(max_examples=50, deadline=None)
@given(st.lists(st.integers(0, 10**6), min_size=1, max_size=30, unique=True))
def test_natural_key_matches_numeric_order(numbers):
    names = [f"frame_{n}.png" for n in numbers]
    assert sorted(names, key=natural_key) == [f"frame_{n}.png" for n in sorted(numbers)]


def test_folder_is_read_in_natural_order(tmp_path):
    # written in natural order, so image k has level(k)
    write_images(tmp_path, ["img1.png", "img2.PNG", "img10.jpg", "img11.JPEG", "img100.bmp"])
    (tmp_path / "notes.txt").write_text("not an image")
    cv2.imwrite(str(tmp_path / ".hidden.png"), np.zeros((H, W, 3), np.uint8))
    (tmp_path / "sub").mkdir()
    src = open_frames(tmp_path)
    assert src.kind == "images"
    assert [p.name for p in src.files] == [
        "img1.png",
        "img2.PNG",
        "img10.jpg",
        "img11.JPEG",
        "img100.bmp",
    ]
    assert (src.width, src.height, src.fps, src.frame_count) == (W, H, DEFAULT_FPS, 5)
    got = levels_of(src)
    assert all(abs(g - level(k)) <= 2 for k, g in enumerate(got))  # jpg is lossy


# --- selection -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("start", "stop", "step"), [(0, None, 1), (2, None, 1), (1, 8, 3), (0, 5, 2), (9, None, 4)]
)
def test_start_stop_step_on_images(tmp_path, start, stop, step):
    write_images(tmp_path, [f"f{i}.png" for i in range(10)])
    src = open_frames(tmp_path, start=start, stop=stop, step=step)
    want = list(range(10))[start:stop:step]
    frames = list(src)
    assert [f.index for f in frames] == want
    assert src.frame_count == len(want)
    assert [round(float(f.image.mean())) for f in frames] == [level(i) for i in want]


@pytest.mark.parametrize(("start", "stop", "step"), [(0, None, 1), (3, None, 1), (1, 9, 3)])
def test_start_stop_step_on_video(tmp_path, start, stop, step):
    path = write_video(tmp_path / "v.mp4", 12)
    src = open_frames(path, start=start, stop=stop, step=step)
    want = list(range(12))[start:stop:step]
    assert src.kind == "video"
    assert (src.width, src.height, src.fps) == (W, H, 25.0)
    assert src.frame_count == len(want)
    frames = list(src)
    assert [f.index for f in frames] == want
    for f in frames:
        assert f.image.shape == (H, W, 3) and f.image.dtype == np.uint8
        assert close_to_level(f.image, f.index)
    assert [f.index for f in src] == want  # a second pass reads the same frames


def test_video_random_access(tmp_path):
    src = open_frames(write_video(tmp_path / "v.mp4", 12))
    with src:
        for i in (7, 8, 2, 11, 0):
            frame = src.read_frame(i)
            assert frame.index == i
            assert close_to_level(frame.image, i)
        with pytest.raises(InputError, match="cannot read frame 40"):
            src.read_frame(40)
        assert src.read_frame(5).index == 5  # usable after a failed read
        with pytest.raises(ParameterError, match="index"):
            src.read_frame(-1)


def test_image_random_access(tmp_path):
    write_images(tmp_path, [f"f{i}.png" for i in range(4)])
    src = open_frames(tmp_path, start=1, step=2)
    assert round(float(src.read_frame(2).image.mean())) == level(2)
    with pytest.raises(ParameterError, match=r"index: expected an integer in \[0, 4\)"):
        src.read_frame(4)


def test_glob_patterns(tmp_path):
    write_images(tmp_path / "a", ["x1.png", "x2.png", "x10.png"])
    write_images(tmp_path / "b", ["y1.png"])
    (tmp_path / "a" / "x3.txt").write_text("no")
    src = open_frames(str(tmp_path / "a" / "x*"))
    assert [p.name for p in src.files] == ["x1.png", "x2.png", "x10.png"]
    assert src.frame_count == 3
    src = open_frames(str(tmp_path / "a" / "x[12].png"))
    assert [p.name for p in src.files] == ["x1.png", "x2.png"]
    src = open_frames(str(tmp_path / "**" / "*.png"))
    assert [p.name for p in src.files] == ["x1.png", "x2.png", "x10.png", "y1.png"]


def test_grey_images_become_bgr(tmp_path):
    write_images(tmp_path, ["g1.png", "g2.png"], grey=True)
    frames = list(open_frames(tmp_path))
    for f in frames:
        assert f.image.shape == (H, W, 3) and f.image.dtype == np.uint8
        assert np.array_equal(f.image[..., 0], f.image[..., 2])


def test_single_image_file_is_one_frame(tmp_path):
    (path,) = write_images(tmp_path, ["only.png"])
    src = open_frames(path)
    assert src.kind == "images" and src.frame_count == 1
    with pytest.raises(InputError, match=r"only 1 frame in image .*only\.png; need at least 2"):
        require_frames(src)


def test_info_is_json_ready(tmp_path):
    src = open_frames(write_video(tmp_path / "v.mp4", 4), start=1)
    info = json.loads(json.dumps(src.info()))
    assert info["kind"] == "video" and info["frame_count"] == 3 and info["input_count"] == 4
    assert info["start"] == 1 and info["stop"] is None and info["step"] == 1


# --- streaming -----------------------------------------------------------------------------


def _peak_while_iterating(source) -> tuple[int, int]:
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        n = 0
        for frame in source:
            n += 1
            del frame
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return n, peak


def test_video_streams_in_flat_memory(tmp_path):
    size = (160, 120)
    path = write_video(tmp_path / "long.mp4", 300, size, texture=True)
    frame_bytes = size[0] * size[1] * 3
    n, peak = _peak_while_iterating(open_frames(path))
    assert n == 300
    assert peak < 10 * frame_bytes, f"peak {peak} B vs {300 * frame_bytes} B for all frames"
    n, peak = _peak_while_iterating(open_frames(path, step=7))
    assert n == len(range(0, 300, 7)) and peak < 10 * frame_bytes


def test_image_folder_streams_in_flat_memory(tmp_path):
    size = (160, 120)
    write_images(tmp_path, [f"f{i:03d}.png" for i in range(40)], size)
    n, peak = _peak_while_iterating(open_frames(tmp_path))
    assert n == 40
    assert peak < 10 * size[0] * size[1] * 3


# --- errors ---------------------------------------------------------------------------------


def test_missing_path(tmp_path):
    with pytest.raises(InputError, match=r"nope\.mp4 does not exist; pass a video file"):
        open_frames(tmp_path / "nope.mp4")


def test_text_file_named_mp4(tmp_path):
    path = tmp_path / "fake.mp4"
    path.write_text("this is not a video\n")
    with pytest.raises(InputError) as info:
        open_frames(path)
    msg = str(info.value)
    assert "fake.mp4 is not a video OpenCV can decode" in msg
    assert "convert it to mp4 or pass a folder of images" in msg


def test_zero_frame_videos(tmp_path):
    # an empty mp4 has no index at all: FFmpeg cannot open it
    with pytest.raises(InputError, match="is not a video OpenCV can decode"):
        open_frames(write_video(tmp_path / "empty.mp4", 0))
    # an empty avi opens but has no frame
    with pytest.raises(InputError, match=r"empty\.avi has 0 frames"):
        open_frames(write_video(tmp_path / "empty.avi", 0, fourcc="MJPG"))


def test_empty_folder(tmp_path):
    (tmp_path / "readme.txt").write_text("x")
    with pytest.raises(InputError, match="contains no images"):
        open_frames(tmp_path)


def test_glob_without_images(tmp_path):
    with pytest.raises(InputError, match="matches no files"):
        open_frames(str(tmp_path / "*.png"))
    (tmp_path / "a.txt").write_text("x")
    with pytest.raises(InputError, match="matches 1 files but no images"):
        open_frames(str(tmp_path / "*"))


def test_mixed_image_sizes_name_the_file_and_both_sizes(tmp_path):
    """Sizes far apart are refused at open, naming the smallest and the largest image."""
    write_images(tmp_path, ["f1.png", "f2.png"])
    write_images(tmp_path, ["f3.png"], size=(32, 24))
    write_images(tmp_path, ["f4.png"], size=(40, 30))
    with pytest.raises(InputError) as info:
        open_frames(tmp_path)
    msg = str(info.value)
    assert msg.startswith("images differ in size: ")
    assert "f3.png is 32x24" in msg and f"f1.png is {W}x{H}" in msg and "f4" not in msg
    assert "more than 5% apart" in msg and "resize them to one size" in msg


def _stripes(size: tuple[int, int]) -> np.ndarray:
    """A (H, W, 3) image whose pixel (x, y) holds (x % 256, y % 256, 7), centred: the
    pixel at the image's centre holds the same values whatever the size (W, H odd/even
    alike: the values count from the centre, offset by 100)."""
    w, h = size
    xs = (np.arange(w) - (w - 1) // 2 + 100).astype(np.uint8)
    ys = (np.arange(h) - (h - 1) // 2 + 100).astype(np.uint8)
    img = np.empty((h, w, 3), np.uint8)
    img[..., 0] = xs[None, :]
    img[..., 1] = ys[:, None]
    img[..., 2] = 7
    return img


def test_images_a_few_pixels_apart_are_centre_cropped(tmp_path, caplog):
    """A phone's or a scanner's crop: sizes within 5 % are cropped to the smallest width
    and height, about the centre, and one logged line says so."""
    sizes = [(64, 48), (66, 48), (64, 50), (63, 49)]
    for k, size in enumerate(sizes):
        assert cv2.imwrite(str(tmp_path / f"f{k}.png"), _stripes(size))
    with caplog.at_level("WARNING", logger="dmpano.io.frames"):
        src = open_frames(tmp_path)
    assert (src.width, src.height) == (63, 48)
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 1 and "centre-cropped to 63x48" in lines[0], lines
    frames = list(src)
    assert [f.image.shape for f in frames] == [(48, 63, 3)] * 4
    ref = _stripes((63, 48))
    for f in frames:
        # the same centred content in each: a centre crop shifts it by at most a pixel
        assert np.abs(f.image[..., :2].astype(int) - ref[..., :2]).max() <= 1
        assert np.all(f.image[..., 2] == 7)
    # random access crops alike
    assert src.read_frame(1).image.shape == (48, 63, 3)


def test_images_of_one_size_log_nothing(tmp_path, caplog):
    write_images(tmp_path, ["a.png", "b.png"])
    with caplog.at_level("WARNING", logger="dmpano.io.frames"):
        src = open_frames(tmp_path)
    assert (src.width, src.height) == (W, H) and caplog.records == []


def test_image_sizes_just_beyond_the_tolerance_are_refused(tmp_path):
    write_images(tmp_path, ["a.png"], size=(100, 80))
    write_images(tmp_path, ["b.png"], size=(106, 80))  # 6 % wider
    with pytest.raises(InputError, match=r"a\.png is 100x80 but .*b\.png is 106x80"):
        open_frames(tmp_path)
    write_images(tmp_path, ["b.png"], size=(105, 84))  # 5 % each way: accepted
    src = open_frames(tmp_path)
    assert (src.width, src.height) == (100, 80)
    assert [f.image.shape for f in src] == [(80, 100, 3)] * 2


def test_corrupt_image_in_folder_is_named(tmp_path):
    write_images(tmp_path, ["f1.png", "f2.png"])
    (tmp_path / "f3.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    src = open_frames(tmp_path)
    with pytest.raises(InputError, match=r"f3\.png is corrupt or not an image"):
        list(src)
    # a corrupt first image fails at open
    with pytest.raises(InputError, match=r"f3\.png is corrupt"):
        open_frames(tmp_path, start=2)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"start": -1}, "start"),
        ({"start": 1.5}, "start"),
        ({"start": True}, "start"),
        ({"step": 0}, "step"),
        ({"step": "2"}, "step"),
        ({"stop": 0}, "stop"),
        ({"start": 3, "stop": 3}, "stop"),
        ({"stop": 2.0}, "stop"),
    ],
)
def test_bad_selection(tmp_path, kwargs, name):
    write_images(tmp_path, ["f1.png", "f2.png"])
    with pytest.raises(ParameterError, match=f"^{name}: expected"):
        open_frames(tmp_path, **kwargs)


def test_bad_spec():
    with pytest.raises(ParameterError, match="spec"):
        open_frames("")
    with pytest.raises(ParameterError, match="spec"):
        open_frames(3)


def test_errors_are_one_line_dmpano_errors(tmp_path):
    with pytest.raises(DmpanoError) as info:
        open_frames(tmp_path / "missing")
    assert "\n" not in str(info.value)


# --- require_frames ------------------------------------------------------------------------


def test_require_frames_one_frame_video_fails_before_decoding(tmp_path):
    src = open_frames(write_video(tmp_path / "one.mp4", 1))
    with pytest.raises(InputError, match=r"only 1 frame in video .*one\.mp4; need at least 2"):
        require_frames(src)


def test_require_frames_names_the_selection(tmp_path):
    write_images(tmp_path, [f"f{i}.png" for i in range(5)])
    with pytest.raises(InputError) as info:
        require_frames(open_frames(tmp_path, start=4))
    assert "only 1 frame selected from folder" in str(info.value)
    assert "start=4" in str(info.value) and "widen the selection" in str(info.value)
    with pytest.raises(InputError, match="only 0 frames selected"):
        require_frames(open_frames(tmp_path, start=7))
    frames = list(require_frames(open_frames(tmp_path, start=3)))
    assert [f.index for f in frames] == [3, 4]


class _LyingSource(FrameSource):
    """Claims ``claimed`` frames but yields only ``real``."""

    kind = "video"

    def __init__(self, claimed: int, real: int) -> None:
        super().__init__(
            Path("lying.mp4"),
            width=W,
            height=H,
            fps=25.0,
            input_count=claimed,
            start=0,
            stop=None,
            step=1,
        )
        self.real = real

    def __iter__(self):
        for i in range(self.real):
            yield Frame(i, np.zeros((H, W, 3), np.uint8))


def test_require_frames_checks_the_stream_too():
    it = require_frames(_LyingSource(claimed=5, real=1))  # the claim passes the cheap check
    assert next(it).index == 0
    with pytest.raises(InputError, match=r"only 1 frame read from video lying\.mp4 .*reports 5"):
        next(it)
    assert [f.index for f in require_frames(_LyingSource(5, 2))] == [0, 1]
    assert len(list(require_frames(_LyingSource(5, 1), minimum=1))) == 1


# --- imread / imwrite -------------------------------------------------------------------------


def test_imwrite_imread_roundtrip(tmp_path):
    image = np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8)
    out = imwrite(tmp_path / "a.png", image)
    assert np.array_equal(imread(out), image)
    assert imread(out, grey=True).shape == (H, W)
    assert [p.name for p in tmp_path.iterdir()] == ["a.png"]


def test_imread_errors(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        imread(tmp_path / "none.png")
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(InputError, match=r"empty\.png is empty"):
        imread(tmp_path / "empty.png")
    with pytest.raises(InputError, match="is a folder"):
        imread(tmp_path)


def test_imwrite_errors(tmp_path):
    image = np.zeros((H, W, 3), np.uint8)
    with pytest.raises(OutputError, match=r"\.xyz is not an image format"):
        imwrite(tmp_path / "a.xyz", image)
    with pytest.raises(OutputError, match="does not exist; create it"):
        imwrite(tmp_path / "missing" / "a.png", image)
    with pytest.raises(ParameterError, match=r"^image: expected"):
        imwrite(tmp_path / "a.png", np.zeros((H, W), np.float64))
    assert list(tmp_path.iterdir()) == []


# --- atomic writes ---------------------------------------------------------------------------


def test_atomic_write_text_replaces(tmp_path):
    dest = tmp_path / "out.json"
    atomic_write_text(dest, "one")
    atomic_write_text(dest, "two")
    assert dest.read_text() == "two"
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]


@pytest.mark.parametrize("exc", [RuntimeError("boom"), KeyboardInterrupt()])
def test_atomic_path_leaves_nothing_on_exception(tmp_path, exc):
    dest = tmp_path / "out.json"
    with pytest.raises(type(exc)), atomic_path(dest) as tmp:
        assert tmp.parent == tmp_path and tmp.suffix == ".json"
        tmp.write_text("half")
        raise exc
    assert list(tmp_path.iterdir()) == []
    dest.write_text("old")
    with pytest.raises(type(exc)), atomic_path(dest) as tmp:
        tmp.write_text("new")
        raise exc
    assert dest.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]


def test_atomic_path_errors(tmp_path):
    with pytest.raises(OutputError, match="nothing was written"), atomic_path(tmp_path / "a.txt"):
        pass
    with pytest.raises(OutputError, match="does not exist"):
        atomic_write_text(tmp_path / "no" / "a.txt", "x")
    with pytest.raises(OutputError, match="it is a folder"):
        atomic_write_text(tmp_path, "x")
    assert list(tmp_path.iterdir()) == []


def test_prefetch_keeps_order_and_reraises_where_it_happened():
    from dmpano.io import prefetch

    assert list(prefetch(range(50), depth=3)) == list(range(50))

    def broken():
        yield 1
        yield 2
        raise ValueError("frame 3 is corrupt")

    got = []
    with pytest.raises(ValueError, match="frame 3"):
        for x in prefetch(broken()):
            got.append(x)
    assert got == [1, 2]


def test_prefetch_stops_its_reader_when_the_consumer_stops():
    import threading

    from dmpano.io import prefetch

    read = []

    def endless():
        i = 0
        while True:
            read.append(i)
            yield i
            i += 1

    it = prefetch(endless(), depth=2)
    assert next(it) == 0
    it.close()
    n = len(read)
    assert not any(t.name == "dmpano-prefetch" for t in threading.enumerate())
    assert n <= 5  # at most depth ahead, plus the items in flight
    with pytest.raises(ParameterError, match="depth"):
        list(prefetch([1], depth=0))


def test_read_at_delivers_shrunk_frames(tmp_path):
    """``read_at`` (a build at a working resolution): every frame, iterated or read at
    random, comes at the new size; ``info`` keeps the decoded size."""
    write_images(tmp_path, ["a.png", "b.png", "c.png"], size=(120, 90))
    src = open_frames(tmp_path)
    src.read_at((60, 45))
    assert (src.width, src.height, src.decoded_size) == (60, 45, (120, 90))
    assert [f.image.shape for f in src] == [(45, 60, 3)] * 3
    assert src.read_frame(2).image.shape == (45, 60, 3)
    assert int(src.read_frame(1).image.mean()) == level(1)
    info = src.info()
    assert (info["width"], info["decoded_width"], info["decoded_height"]) == (60, 120, 90)
    assert "decoded_width" not in open_frames(tmp_path).info()
    with pytest.raises(ParameterError, match=r"^size: expected a \(width, height\) tuple"):
        src.read_at((0, 45))


def _photo_video(path: Path, n: int, size: tuple[int, int]) -> Path:
    """An mp4v pan over the bundled photograph: smooth at the pixel scale, unlike
    :func:`write_video`'s noise (shrinking 4:2:0 chroma before or after the colour
    conversion differs by tens of levels on pixel-sized colour noise)."""
    pano = cv2.imread(str(Path(__file__).parents[1] / "src/dmpano/data/examplepano.jpg"))
    w, h = size
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, size)
    for i in range(n):
        writer.write(np.ascontiguousarray(pano[400 : 400 + h, 1000 + 7 * i : 1000 + w + 7 * i]))
    writer.release()
    return path


def _rotated_copy(video: Path, out: Path, degrees: int) -> bool:
    """``video`` with a display rotation in its metadata (ffmpeg's -display_rotation, or
    the older rotate tag); False when this ffmpeg can write neither."""
    for args in (
        ["-display_rotation", str(degrees), "-i", str(video)],
        ["-i", str(video), "-metadata:s:v:0", f"rotate={degrees}"],
    ):
        proc = subprocess.run(
            ["ffmpeg", "-v", "error", "-y", *args, "-c", "copy", str(out)],
            capture_output=True,
            timeout=60,
        )
        if proc.returncode == 0 and open_frames(out).orientation_deg != 0:
            return True
    return False


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="needs the ffmpeg program")
@pytest.mark.parametrize("rotation", [0, 90, 270])
def test_shrunk_frames_by_pyav_are_opencvs_frames_shrunk(tmp_path, monkeypatch, rotation):
    """A shrunk read from frame 0 decodes with PyAV (scaled in swscale): the same frames,
    selection and display rotation as OpenCV's frames shrunk by cv2.resize, within a grey
    level or so of rounding."""
    video = _photo_video(tmp_path / "v.mp4", 24, (320, 240))
    if rotation:
        if not _rotated_copy(video, tmp_path / "r.mp4", rotation):
            pytest.skip("this ffmpeg writes no display rotation")
        video = tmp_path / "r.mp4"
    ref = open_frames(video, stop=20, step=3)
    expected = [(f.index, f.image) for f in ref]
    w, h = ref.width // 2, ref.height // 2
    assert (ref.width, ref.height) == ((240, 320) if rotation in (90, 270) else (320, 240))
    opencv = VideoSource._iter_opencv
    monkeypatch.setattr(VideoSource, "_iter_opencv", lambda self: pytest.fail("not PyAV"))
    src = open_frames(video, stop=20, step=3)
    src.read_at((w, h))
    got = list(src)
    assert [f.index for f in got] == [i for i, _ in expected] == [0, 3, 6, 9, 12, 15, 18]
    for f, (_, image) in zip(got, expected, strict=True):
        small = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA).astype(int)
        err = np.abs(f.image.astype(int) - small).mean()
        # a frame rotated the wrong way or one frame off is tens of levels away
        off = np.abs(f.image.astype(int) - np.rot90(small, 2)).mean()
        assert err < 3.0 < off, (f.index, err, off)
    assert (src.frames_read, src.frames_undecodable) == (7, 0)
    # frames past the first are read by OpenCV, which seeks to them
    monkeypatch.setattr(VideoSource, "_iter_opencv", opencv)
    late = open_frames(video, start=6, stop=20, step=3)
    late.read_at((w, h))
    assert [f.index for f in late] == [6, 9, 12, 15, 18]


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="needs the ffmpeg program (libx265)")
def test_a_10_bit_hdr_hevc_video_is_read_and_said_to_be_hdr(tmp_path, caplog):
    """A phone's HDR clip (HEVC, 10 bits, PQ): its frames decode to 8-bit BGR through both
    readers, and the build is told once that they are not tone mapped, with the fix."""
    from dmpano.io.frames import hdr_warning

    sdr = _photo_video(tmp_path / "v.mp4", 8, (160, 120))
    hdr = tmp_path / "hdr.mp4"
    proc = subprocess.run(
        [
            *("ffmpeg", "-v", "error", "-y", "-i", str(sdr), "-c:v", "libx265"),
            *("-pix_fmt", "yuv420p10le", "-x265-params", "log-level=error:transfer=smpte2084"),
            *("-color_trc", "smpte2084", str(hdr)),
        ],
        capture_output=True,
        timeout=120,
    )
    if proc.returncode != 0:
        pytest.skip(f"this ffmpeg cannot write 10-bit HEVC: {proc.stderr[-200:]!r}")
    coded = [f.image.astype(int) for f in open_frames(sdr)]  # the pictures as coded
    src = open_frames(hdr, start=1, step=2)
    assert src.hdr_transfer == "PQ, SMPTE ST 2084"
    assert src.info()["hdr_transfer"] == "PQ, SMPTE ST 2084"
    # the pictures as coded, not tone mapped (OpenCV's reader gives a saturated blue)
    full = {f.index: f.image for f in src}
    assert sorted(full) == [1, 3, 5, 7] and full[1].dtype == np.uint8
    for i, image in full.items():
        assert np.abs(image.astype(int) - coded[i]).mean() < 3.0, i
    assert np.abs(src.read_frame(4).image.astype(int) - coded[4]).mean() < 3.0
    src.read_at((80, 60))
    small = {f.index: f.image for f in src}
    assert sorted(small) == [1, 3, 5, 7] and small[3].shape == (60, 80, 3)
    ref = cv2.resize(full[3], (80, 60), interpolation=cv2.INTER_AREA).astype(int)
    assert np.abs(small[3].astype(int) - ref).mean() < 3.0
    with caplog.at_level("WARNING", logger="dmpano.io.frames"):
        line = hdr_warning(src)
    assert line is not None and "HDR (PQ, SMPTE ST 2084)" in line and "tonemap" in line
    assert [r.getMessage() for r in caplog.records] == [line]
    plain = open_frames(sdr)
    assert plain.hdr_transfer is None and "hdr_transfer" not in plain.info()
    assert hdr_warning(plain) is None


def test_only_deep_pixel_formats_are_probed_for_hdr():
    """PyAV (0.15 s to import) reads the transfer only of streams that may hold more than
    8 bits, as HDR needs: FFmpeg's 10-bit tags carry the depth as a byte."""
    from dmpano.io.frames import _deep_pixels

    def tag(b: bytes) -> float:
        return float(int.from_bytes(b, "little"))

    assert not _deep_pixels(tag(b"I420")) and not _deep_pixels(tag(b"BGRA"))
    assert _deep_pixels(tag(b"Y3\x0b\n"))  # yuv420p10le
    assert _deep_pixels(0.0) and _deep_pixels(float("nan")) and _deep_pixels(-1.0)
