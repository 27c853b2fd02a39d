"""``dmpano watch``: place a later video from the panorama's spot in a bundle and report what
changed (see :mod:`dmpano.watch.run`)."""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

from dmpano.cli import add_config_options, command_help, config_from_args

PREFIX = "watch_"


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "watch",
        help=command_help("watch"),
        description=(
            "Place every frame of VIDEO (a later video from where the bundle was filmed: a "
            "pan-tilt-zoom camera, a phone) in the bundle's panorama and compare it with the "
            "background there. Moving objects and changes of the scene (something that "
            "appeared or left, and stays) are written to EVENTS_DIR as events.json, "
            "change_map.png and crops."
        ),
    )
    p.add_argument("bundle", metavar="BUNDLE", type=Path, help="a bundle folder (dmpano build)")
    p.add_argument(
        "video",
        metavar="VIDEO",
        help="a video file, a folder of images; with --live also a camera device "
        "(/dev/video0 or 0) or a stream URL",
    )
    p.add_argument("-o", "--output", required=True, type=Path, metavar="EVENTS_DIR")
    p.add_argument(
        "--live",
        action="store_true",
        help="read VIDEO as a live source and print each event as it starts and ends, one "
        "JSON object per line on stdout; Ctrl-C ends the watch and writes EVENTS_DIR",
    )
    p.add_argument("--force", action="store_true", help="replace an earlier watch output")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    group = p.add_argument_group("watch parameters")
    add_config_options(group, _config_cls(), prefix=PREFIX)
    return p


def _config_cls():
    from dmpano.watch.config import WatchConfig

    return WatchConfig


class _Stop:
    """SIGINT / SIGTERM end a live watch between two frames (its events are then written)."""

    def __init__(self) -> None:
        self.asked = False
        self._old: dict = {}

    def __enter__(self) -> _Stop:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        self.asked = True

    def __exit__(self, *exc) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


def run(args: argparse.Namespace) -> int:
    from dmpano.bundle import Bundle
    from dmpano.watch.output import EventsWriter, event_json
    from dmpano.watch.run import file_frames, live_frames, watch

    config = config_from_args(_config_cls(), args, prefix=PREFIX)
    bundle = Bundle.open(args.bundle)
    video = str(args.video)
    inputs = [bundle.path] + ([video] if Path(video).exists() else [])

    def on_event(what, ev, result) -> None:
        if not args.live:
            return
        line = {"event": what, **event_json(ev, result)}
        for bulky in ("points", "frames"):
            line.pop(bulky)
        print(json.dumps(line), flush=True)

    with EventsWriter(args.output, args.force, inputs) as writer:  # refused before the work
        if args.live:
            with _Stop() as stop:

                def frames():
                    for item in live_frames(video):
                        if stop.asked:
                            return
                        yield item

                result = watch(
                    bundle,
                    frames(),
                    config,
                    on_event=on_event,
                    sink=writer.sink,
                    retire=lambda ev, r: writer.retire(ev, r, bundle),
                )
        else:
            result = _with_progress(bundle, file_frames(video), config, args.quiet, writer)
        writer.finish(result, bundle, video)
    if not args.quiet and not args.live:
        _summary(result, writer.summary, args.output)
    return 0


def _with_progress(bundle, frames, config, quiet: bool, writer):
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from dmpano.watch.run import watch

    def retire(ev, result) -> None:
        writer.retire(ev, result, bundle)

    if quiet:
        return watch(bundle, frames, config, sink=writer.sink, retire=retire)
    with Progress(
        TextColumn("watch"),
        BarColumn(),
        TextColumn("{task.completed} frames"),
        TimeElapsedColumn(),
        transient=True,
        console=_stderr(),
    ) as bar:
        task = bar.add_task("watch", total=None)
        return watch(
            bundle,
            frames,
            config,
            on_frame=lambda t, p: bar.update(task, completed=t + 1),
            sink=writer.sink,
            retire=retire,
        )


def _stderr():
    from rich.console import Console

    return Console(stderr=True)


def _summary(result, events: list, out: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    placed = sum(p.camera is not None for p in result.placed)
    n = len(result.placed)
    table = Table(title=f"{out}: {placed} of {n} frames placed, {n / result.seconds:.1f} frames/s")
    for col in ("event", "kind", "from (s)", "to (s)", "panorama x, y"):
        table.add_column(col)
    for ev_id, kind, first, last, (x0, y0, x1, y1) in events:
        table.add_row(
            f"#{ev_id}",
            kind,
            f"{first / result.fps:.2f}",
            f"{last / result.fps:.2f}",
            f"{(x0 + x1) / 2:.0f}, {(y0 + y1) / 2:.0f}",
        )
    Console(file=sys.stdout).print(table)
