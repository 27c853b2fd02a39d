"""Very low bit-rate coding of a video as its DMP (the paper's §1 and §4: the background
coded once as a panorama, each frame as its camera, the moving objects apart).

:func:`encode` turns a bundle into the sections of a ``.dmpv`` file
(:mod:`dmpano.coding.container`):

* ``header`` (zlib JSON): the frames' input numbers, size and rate, the cameras' focal
  length, the cylinder, and each track's frames and sprite boxes;
* ``panorama`` (AVIF, through Pillow): the background, once, fitted to the frames on a
  finer cylinder (:mod:`dmpano.coding.refine`);
* ``cameras`` (LZMA): per frame the rotation vector of its camera (the bundle's one camera
  model, :class:`dmpano.mosaic.rotations.RotationModel`), the log of its zoom and of its
  exposure, quantised (1e-6 rad: 4e-4 px at a focal of 400 px) and delta-coded;
* ``track<k>`` (H.264 through Debian's ``ffmpeg``): each track's sprites as one small
  video, the colour above and the alpha below, on a canvas the size of its largest sprite.

:func:`decode` renders each frame back: the panorama sampled through the frame's camera
(the map computed on an 8-pixel grid and interpolated), divided by the frame's exposure,
with the sprites of that frame laid over it by their alpha.

Frames are BGR uint8, pixel (x, y) with the origin at the centre of the top-left pixel.
"""

from __future__ import annotations

import contextlib
import io
import json
import lzma
import shutil
import subprocess
import tempfile
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from dmpano.coding.container import Section, pack, unpack
from dmpano.errors import InputError, OutputError, check_param
from dmpano.mosaic.rotations import CylinderProjection

#: quantisation steps of the cameras section
ROT_STEP = 1e-6  # radians of rotation vector
LOG_STEP = 1e-6  # of log zoom and log exposure
#: the residual layer codes ``source - prediction + RESIDUAL_OFFSET``, clipped to 0-255
RESIDUAL_OFFSET = 128


@dataclass(frozen=True)
class Stream:
    """A decoded ``.dmpv``: what rendering its frames needs."""

    header: dict
    panorama: np.ndarray  #: (H, W, 3) uint8 BGR
    rotations: np.ndarray  #: (N, 3, 3) camera rays -> world
    zoom: np.ndarray  #: (N,)
    gain: np.ndarray  #: (N,) exposure bringing frame t to the panorama's
    tracks: list  #: per track: list of (position, x0, y0, BGRA sprite)
    residual: bytes | None = None  #: the residual layer's video (HEVC in MP4), if coded

    @property
    def frame_count(self) -> int:
        return len(self.rotations)

    @property
    def size(self) -> tuple[int, int]:
        return int(self.header["width"]), int(self.header["height"])


def write_raw_frames(cmd: list[str], images, what: str) -> None:
    """Feed ``images`` (BGR uint8 frames) to the ffmpeg command ``cmd`` reading raw video
    on its standard input; an :class:`OutputError` naming ``what`` when it fails."""
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        for f in images:
            proc.stdin.write(f.tobytes())
        proc.stdin.close()
        err = proc.stderr.read().decode("utf-8", "replace").strip()
        if proc.wait() != 0:
            last = err.splitlines()[-1] if err else f"exit {proc.returncode}"
            raise OutputError(f"ffmpeg could not {what}: {last}")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()


#: ffmpeg's RGB <-> YUV conversion with exact rounding: its default shifts the luma by
#: about -2 levels over a round trip (measured on flat and random colours), which capped
#: the sprites' and the residual's accuracy
ACCURATE_RGB = ["-vf", "scale=flags=accurate_rnd+full_chroma_int"]


_TO_BGR = [*ACCURATE_RGB, "-f", "rawvideo", "-pix_fmt", "bgr24", "-"]


def _ffmpeg() -> str:
    exe = shutil.which("ffmpeg")
    if exe is None:
        raise InputError("coding the sprites needs ffmpeg; install it (apt-get install ffmpeg)")
    return exe


# ---- encoding ---------------------------------------------------------------------------


def _crf(quality: int) -> int:
    return round(51 - 0.45 * quality)


def _avif(image: np.ndarray, quality: int) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(cv2.cvtColor(image, cv2.COLOR_BGR2RGB)).save(
        buf, format="AVIF", quality=quality, speed=4
    )
    return buf.getvalue()


def fill_uncovered_rows(pano: np.ndarray, dark: int = 4) -> np.ndarray:
    """``pano`` (H, W, 3) uint8 with the black its frames never covered above and below
    (the runs of near-black pixels from the top and bottom edges of each column) replaced
    by the column's nearest covered pixel: a frame that looks there is rebuilt with the
    edge stretched, not a black arc, and the codec spends nothing on the border."""
    h = pano.shape[0]
    lit = pano.max(axis=2) > dark
    any_lit = lit.any(axis=0)
    top = np.where(any_lit, lit.argmax(axis=0), 0)
    bottom = np.where(any_lit, h - 1 - lit[::-1].argmax(axis=0), h - 1)
    rows = np.clip(np.arange(h)[:, None], top[None, :], bottom[None, :])
    return np.take_along_axis(pano, rows[..., None].repeat(3, axis=2), axis=0)


def _quantise(values: np.ndarray, step: float) -> bytes:
    """(N, K) floats -> delta-coded int32 bytes, frame by frame."""
    q = np.round(np.asarray(values, dtype=np.float64) / step).astype(np.int64)
    d = np.diff(q, axis=0, prepend=np.zeros((1, q.shape[1]), np.int64))
    return d.astype("<i4").tobytes()


def _dequantise(data: bytes, n: int, k: int, step: float) -> np.ndarray:
    d = np.frombuffer(data, "<i4").astype(np.int64).reshape(n, k)
    return np.cumsum(d, axis=0).astype(np.float64) * step


def _track_video(sprites: list[np.ndarray], fps: float, quality: int) -> tuple[bytes, list]:
    """One track's sprites (BGRA) as an H.264 video: canvas ``(2 h, w)``, colour on top,
    alpha below."""
    w = max(s.shape[1] for s in sprites)
    h = max(s.shape[0] for s in sprites)
    w, h = w + (w % 2), h + (h % 2)
    frames = np.zeros((len(sprites), 2 * h, w, 3), np.uint8)
    for k, s in enumerate(sprites):
        sh, sw = s.shape[:2]
        frames[k, :sh, :sw] = s[..., :3]
        frames[k, h : h + sh, :sw] = s[..., 3:4]
    with tempfile.TemporaryDirectory(prefix="dmpano-dmpv-") as tmp:
        out = Path(tmp) / "track.mp4"
        cmd = [
            _ffmpeg(), "-v", "error", "-y", "-f", "rawvideo", "-pix_fmt", "bgr24",
            "-s", f"{w}x{2 * h}", "-r", f"{fps:g}", "-i", "-", *ACCURATE_RGB,
            "-c:v", "libx264", "-preset", "veryslow", "-crf", str(_crf(quality)),
            "-pix_fmt", "yuv444p", "-movflags", "+faststart", str(out),
        ]  # fmt: skip
        run = subprocess.run(cmd, input=frames.tobytes(), capture_output=True, check=False)
        if run.returncode != 0 or not out.is_file():
            why = run.stderr.decode("utf-8", "replace").strip().splitlines()[-1:] or ["?"]
            raise OutputError(f"ffmpeg could not code a track's sprites: {why[0]}")
        return out.read_bytes(), [w, h]


def encode(bundle, quality: int = 60, refine=None, source=None, progress=None) -> list[Section]:
    """The sections of a bundle's ``.dmpv`` (see the module docstring).

    Parameters
    ----------
    bundle : dmpano.bundle.Bundle
        A bundle whose cameras are rotations (the default build).
    quality : int
        1-100: the panorama's AVIF quality, and the sprites' H.264 CRF ``51 - 0.45 q``.
    refine : dmpano.coding.config.RefineConfig, optional
        How the coded panorama is fitted to the frames (default: ``RefineConfig()``;
        ``iterations=0`` codes the bundle's median as it is).
    source : sequence or callable, optional
        The frames the bundle was built from (BGR uint8, in its frames' order), or a
        callable returning them afresh; default: the bundle's source video, read again
        for each pass of the fit.
    progress : callable(done, total), optional
        Called after each pass of the fit.
    """
    from scipy.spatial.transform import Rotation

    from dmpano.coding.config import RefineConfig
    from dmpano.coding.refine import Cameras, fit_panorama
    from dmpano.mosaic.accumulate import accumulate_gains

    check_param(
        isinstance(quality, int) and 1 <= quality <= 100, "quality", "an int in 1-100", quality
    )
    m = bundle.manifest
    pano = m["panorama"]
    proj = pano.get("projection") or {}
    if proj.get("kind") != "rotations":
        raise InputError(
            f"{bundle.path}: its frames reach the panorama through the paper's conic mosaic "
            "(--rectify cone), not through camera rotations; build it again without "
            "--rectify cone to encode it"
        )
    frames = m["frames"]
    n = len(frames)
    rot = np.array([f["rotation"] for f in frames], dtype=np.float64)
    rotvec = Rotation.from_matrix(rot).as_rotvec()
    zoom = np.array([float(f.get("zoom_scale", 1.0)) for f in frames])
    if all("exposure" in f for f in frames):
        gain = np.array([float(f["exposure"]) for f in frames])
    else:  # an older bundle: the pairs' gains accumulated (without the closure's share)
        cfg = ((m.get("build") or {}).get("config") or {}).get("mosaic") or {}
        pair_gain = np.array([float(f.get("gain", 1.0)) for f in frames])
        gain = accumulate_gains(pair_gain) if cfg.get("gain_compensation", True) else np.ones(n)
    params = np.column_stack([rotvec, np.log(zoom), np.log(gain)])
    raw = _quantise(params[:, :3], ROT_STEP) + _quantise(params[:, 3:], LOG_STEP)
    cameras = lzma.compress(raw, preset=9 | lzma.PRESET_EXTREME)
    src = m["source"]
    fps = float(src.get("fps") or 30.0)
    position = {int(f["index"]): t for t, f in enumerate(frames)}
    tracks, videos = [], []
    in_frame: dict[int, list] = {}  # position -> the sprites over that frame
    for tr in (m.get("objects") or {}).get("tracks", []):
        entries, sprites = [], []
        for e in tr["frames"]:
            img = cv2.imread(str(bundle.path / e["sprite"]), cv2.IMREAD_UNCHANGED)
            if img is None or img.ndim != 3 or img.shape[2] != 4 or e["index"] not in position:
                continue
            x0, y0 = (round(v) for v in e["sprite_origin"])
            entries.append([position[e["index"]], x0, y0, img.shape[1], img.shape[0]])
            sprites.append(img)
            in_frame.setdefault(position[e["index"]], []).append((x0, y0, img))
        if not sprites:
            continue
        data, canvas = _track_video(sprites, fps, quality)
        name = f"track{len(videos) + 1}"
        tracks.append({"section": name, "canvas": canvas, "frames": entries})
        videos.append(Section(name, "h264-mp4", data))
    focal = float(proj["focal_px"])
    cyl = CylinderProjection(
        focal=focal,
        width=int(pano["width"]),
        height=int(pano["height"]),
        horizon=float(proj["horizon_row"]),
        yaw0=float(proj["yaw0_rad"]),
        wraps=bool(proj["wraps"]),
    )
    background = fill_uncovered_rows(bundle.panorama_image())
    refine = RefineConfig() if refine is None else refine
    if refine.iterations > 0:
        # the fit sees the cameras the decoder will see: quantised
        got = np.column_stack(
            [_dequantise(raw[: n * 12], n, 3, ROT_STEP), _dequantise(raw[n * 12 :], n, 2, LOG_STEP)]
        )
        cams = Cameras(
            rotations=Rotation.from_rotvec(got[:, :3]).as_matrix(),
            focal=focal * np.exp(got[:, 3]),
            gain=np.exp(got[:, 4]),
            size=(int(src["width"]), int(src["height"])),
        )
        background, cyl = fit_panorama(
            background, cyl, cams, _replayable(bundle, source, _FIT), refine, in_frame, progress
        )
    header = {
        "frames": [int(f["index"]) for f in frames],
        "width": int(src["width"]),
        "height": int(src["height"]),
        "fps": fps,
        "focal_px": focal,
        "cylinder": {
            "focal_px": cyl.focal,
            "width": cyl.width,
            "height": cyl.height,
            "horizon_row": cyl.horizon,
            "yaw0_rad": cyl.yaw0,
            "wraps": cyl.wraps,
        },
        "tracks": tracks,
    }
    head = zlib.compress(json.dumps(header, separators=(",", ":")).encode("utf-8"), 9)
    return [
        Section("header", "zlib-json", head),
        Section("cameras", "lzma-delta-i32", cameras),
        Section("panorama", "avif", _avif(background, quality)),
        *videos,
    ]


#: what the source is read for, and the way out when it is gone
_FIT = "to fit the panorama to its frames; put it back, or encode with --refine 0"
_RESIDUAL = "for the residual layer; put it back, or encode without --residual"


def _replayable(bundle, source, why: str):
    """``source`` (a sequence of frames, a callable returning them, or None: the bundle's
    source video, read for ``why``) as a callable that returns the frames afresh."""
    if source is None:
        return lambda: _source_frames(bundle, why)
    if callable(source):
        return source
    frames_ = list(source)
    return lambda: iter(frames_)


def residual_section(sections: list[Section], source, fps: float, crf: int) -> Section:
    """The residual layer: each source frame minus what the stream of ``sections``
    predicts for it (the decoder's own prediction), offset by :data:`RESIDUAL_OFFSET`,
    coded by x265 at ``crf``.

    Parameters
    ----------
    source : iterable of ndarray (H, W, 3) uint8 BGR
        The frames the bundle was built from, in the stream's order.
    """
    stream = stream_of(pack(sections))
    w, h = stream.size
    with tempfile.TemporaryDirectory(prefix="dmpano-dmpv-") as tmp:
        out = Path(tmp) / "residual.mp4"
        cmd = [
            _ffmpeg(), "-v", "error", "-y", "-f", "rawvideo", "-pix_fmt", "bgr24",
            "-s", f"{w}x{h}", "-r", f"{fps:g}", "-i", "-", *ACCURATE_RGB,
            "-c:v", "libx265", "-preset", "slow", "-crf", str(crf),
            "-tune", "psnr", "-x265-params", "log-level=0", "-pix_fmt", "yuv420p",
            "-movflags", "+faststart", str(out),
        ]  # fmt: skip
        count = 0

        def residuals():
            nonlocal count
            for pred, src in zip(predictions(stream), source, strict=False):
                res = src.astype(np.int16) - pred.astype(np.int16) + RESIDUAL_OFFSET
                count += 1
                yield np.clip(res, 0, 255).astype(np.uint8)

        write_raw_frames(cmd, residuals(), "code the residual")
        if not out.is_file():
            raise OutputError("ffmpeg could not code the residual: it wrote no file")
        if count != stream.frame_count:
            raise InputError(
                f"the source has {count} frames where the bundle has {stream.frame_count}; "
                "give the video the bundle was built from"
            )
        return Section("residual", "hevc-mp4", out.read_bytes())


def encode_file(
    bundle,
    out: str | Path,
    quality: int = 60,
    residual: int | None = None,
    source=None,
    refine=None,
    progress=None,
) -> list[Section]:
    """Encode ``bundle`` into the file ``out`` (written whole, then renamed into place);
    with ``residual`` (an x265 CRF) the residual layer too. ``source``, ``refine``,
    ``progress``: as for :func:`encode` (the source is what the fit and the residual are
    measured on)."""
    from dmpano.io.atomic import atomic_write_bytes

    if source is not None and not callable(source):
        source = list(source)
    sections = encode(bundle, quality, refine, source, progress)
    if residual is not None:
        check_param(
            isinstance(residual, int) and 0 <= residual <= 51,
            "residual",
            "an x265 CRF, an int in 0-51",
            residual,
        )
        source = _replayable(bundle, source, _RESIDUAL)()
        fps = float(bundle.manifest["source"].get("fps") or 30.0)
        sections.append(residual_section(sections, source, fps, residual))
    atomic_write_bytes(out, pack(sections))
    return sections


def source_frames(bundle) -> tuple[Iterator[np.ndarray] | None, str | None]:
    """The bundle's input frames as its build read them (shrunk like it, when it worked at
    a smaller size; :func:`dmpano.report.source_reader`), in its frames' order, and None;
    or None and why they cannot be read."""
    from dmpano.report import source_reader

    read, problem = source_reader(bundle.manifest, bundle.path)
    if read is None:
        return None, problem
    return (read(int(f["index"])) for f in bundle.manifest["frames"]), None


def _source_frames(bundle, why: str) -> Iterator[np.ndarray]:
    """:func:`source_frames`, or an :class:`InputError` naming ``why`` they are read."""
    frames_in, problem = source_frames(bundle)
    if frames_in is None:
        raise InputError(f"{problem}: encoding reads it {why}")
    return frames_in


# ---- decoding ---------------------------------------------------------------------------


def _read_track(data: bytes, canvas: tuple[int, int], count: int) -> Iterator[np.ndarray]:
    w, h = canvas
    cmd = [_ffmpeg(), "-v", "error", "-i", "-", *_TO_BGR]
    run = subprocess.run(cmd, input=data, capture_output=True, check=False)
    size = w * 2 * h * 3
    if run.returncode != 0 or len(run.stdout) < size * count:
        raise InputError("a track's sprites do not decode (the file is damaged); encode again")
    for k in range(count):
        f = np.frombuffer(run.stdout, np.uint8, size, k * size).reshape(2 * h, w, 3)
        yield np.dstack([f[:h], f[h:, :, 1]])


def read_stream(path: str | Path) -> Stream:
    """Read and check a ``.dmpv`` file; its sections decoded (frames are rendered by
    :func:`render`, or all of them, residual included, by :func:`frames`)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror or exc}") from None
    return stream_of(data, path)


def stream_of(data: bytes, path: str | Path = "input") -> Stream:
    """:func:`read_stream` of a ``.dmpv`` file's bytes."""
    from PIL import Image
    from scipy.spatial.transform import Rotation

    sections = unpack(data, path)
    for need in ("header", "cameras", "panorama"):
        if need not in sections:
            raise InputError(f"{path}: no {need!r} section; encode it again with dmpano encode")
    try:
        header = json.loads(zlib.decompress(sections["header"].data).decode("utf-8"))
        n = len(header["frames"])
        raw = lzma.decompress(sections["cameras"].data)
        rotvec = _dequantise(raw[: n * 12], n, 3, ROT_STEP)
        logs = _dequantise(raw[n * 12 : n * 20], n, 2, LOG_STEP)
        img = Image.open(io.BytesIO(sections["panorama"].data))
        pano = cv2.cvtColor(np.asarray(img.convert("RGB")), cv2.COLOR_RGB2BGR)
    except (zlib.error, lzma.LZMAError, ValueError, KeyError, OSError) as exc:
        raise InputError(f"{path}: a section does not decode ({exc}); encode it again") from None
    tracks = []
    for tr in header.get("tracks", []):
        sec = sections.get(tr["section"])
        if sec is None:
            raise InputError(f"{path}: no {tr['section']!r} section; encode it again")
        canvas = (int(tr["canvas"][0]), int(tr["canvas"][1]))
        items = []
        for e, sprite in zip(
            tr["frames"], _read_track(sec.data, canvas, len(tr["frames"])), strict=False
        ):
            t, x0, y0, w, h = (int(v) for v in e)
            items.append((t, x0, y0, sprite[:h, :w]))
        tracks.append(items)
    return Stream(
        header=header,
        panorama=pano,
        rotations=Rotation.from_rotvec(rotvec).as_matrix(),
        zoom=np.exp(logs[:, 0]),
        gain=np.exp(logs[:, 1]),
        tracks=tracks,
        residual=sections["residual"].data if "residual" in sections else None,
    )


def _cylinder(stream: Stream):
    c = stream.header["cylinder"]
    return CylinderProjection(
        focal=c.get("focal_px", stream.header["focal_px"]),  # version 1: the cameras' focal
        width=c["width"],
        height=c["height"],
        horizon=c["horizon_row"],
        yaw0=c["yaw0_rad"],
        wraps=c["wraps"],
    )


def render(stream: Stream, t: int, sprites: dict | None = None) -> np.ndarray:
    """Frame ``t`` (position) rebuilt: the panorama through its camera, its exposure, and
    ``sprites`` (position -> list of (x0, y0, BGRA)) over it."""
    from dmpano.mosaic.rotations import frame_map, sample_panorama

    w, h = stream.size
    cyl = _cylinder(stream)
    focal = stream.header["focal_px"] * stream.zoom[t]
    mx, my = frame_map(cyl, stream.rotations[t], focal, w, h)
    frame = sample_panorama(stream.panorama, cyl, mx, my)
    g = float(stream.gain[t])
    if g != 1.0:
        frame = cv2.convertScaleAbs(frame, alpha=1.0 / g)
    for x0, y0, sprite in (sprites or {}).get(t, []):
        _paste(frame, sprite, x0, y0)
    return frame


def _paste(frame: np.ndarray, sprite: np.ndarray, x0: int, y0: int) -> None:
    h, w = frame.shape[:2]
    sh, sw = sprite.shape[:2]
    a0, b0 = max(0, -x0), max(0, -y0)
    a1, b1 = min(sw, w - x0), min(sh, h - y0)
    if a1 <= a0 or b1 <= b0:
        return
    s = sprite[b0:b1, a0:a1].astype(np.float32)
    alpha = s[..., 3:4] / 255.0
    dst = frame[y0 + b0 : y0 + b1, x0 + a0 : x0 + a1].astype(np.float32)
    frame[y0 + b0 : y0 + b1, x0 + a0 : x0 + a1] = np.clip(
        dst * (1 - alpha) + s[..., :3] * alpha + 0.5, 0, 255
    ).astype(np.uint8)


def predictions(stream: Stream, start: int = 0, stop: int | None = None) -> Iterator[np.ndarray]:
    """The frames ``start .. stop - 1`` (positions) as the DMP predicts them: panorama,
    cameras, exposure and sprites, without the residual layer."""
    stop = stream.frame_count if stop is None else min(stop, stream.frame_count)
    sprites: dict[int, list] = {}
    for items in stream.tracks:
        for t, x0, y0, sprite in items:
            sprites.setdefault(t, []).append((x0, y0, sprite))
    for t in range(max(0, start), stop):
        yield render(stream, t, sprites)


def frames(stream: Stream, start: int = 0, stop: int | None = None) -> Iterator[np.ndarray]:
    """The rebuilt frames ``start .. stop - 1`` (positions), in order: the prediction, plus
    the residual layer when the stream has one."""
    if stream.residual is None:
        yield from predictions(stream, start, stop)
        return
    stop = stream.frame_count if stop is None else min(stop, stream.frame_count)
    w, h = stream.size
    with _video_frames(stream.residual, (w, h)) as residuals:
        for t, pred in enumerate(predictions(stream, 0, stop)):
            res = next(residuals, None)
            if res is None:
                raise InputError("the residual layer ends early (the file is damaged)")
            if t >= start:
                yield _add_residual(pred, res)


def _add_residual(pred: np.ndarray, res: np.ndarray) -> np.ndarray:
    out = pred.astype(np.int16) + res.astype(np.int16) - RESIDUAL_OFFSET
    return np.clip(out, 0, 255).astype(np.uint8)


class _video_frames:
    """Context manager: the frames (BGR, ``size``) of an encoded video's bytes, read from
    ffmpeg one at a time (the whole residual never sits in memory)."""

    def __init__(self, data: bytes, size: tuple[int, int]) -> None:
        self.data, self.size = data, size

    def __enter__(self) -> Iterator[np.ndarray]:
        import threading

        cmd = [_ffmpeg(), "-v", "error", "-i", "-", *_TO_BGR]
        self.proc = subprocess.Popen(
            cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL
        )

        def feed():  # the input on its own thread: ffmpeg reads and writes at once
            with contextlib.suppress(OSError):  # a broken pipe: ffmpeg stopped early
                self.proc.stdin.write(self.data)
            with contextlib.suppress(OSError):
                self.proc.stdin.close()

        self.feeder = threading.Thread(target=feed, daemon=True)
        self.feeder.start()
        return self._read()

    def _read(self) -> Iterator[np.ndarray]:
        w, h = self.size
        size = w * h * 3
        while True:
            buf = self.proc.stdout.read(size)
            if len(buf) < size:
                return
            yield np.frombuffer(buf, np.uint8).reshape(h, w, 3)

    def __exit__(self, *exc) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        self.proc.stdout.close()
        self.feeder.join(timeout=5)
