"""``dmpano batch``: many videos into one folder of bundles, on Dask (see
:mod:`dmpano.many.run`).

One rich progress bar for the whole batch (inputs done, failing, running, frames per
second across the workers) on stderr when it is a terminal, the Dask dashboard's address,
then a table of the records. Exit 0 when every input was built or skipped, 1 when any
failed (the others are still built), 2 for a batch that cannot start.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from dmpano.cli import command_help
from dmpano.many.run import BatchConfig


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``dmpano batch`` on ``subparsers``."""
    from dmpano.build_cli import add_build_options

    parser = subparsers.add_parser(
        "batch",
        help=command_help("batch"),
        description=(
            "Build every video and still folder among the inputs into OUTDIR/<name>/ (a "
            "bundle each), on a local Dask cluster or on a running scheduler. A failing "
            "input is recorded and the batch goes on; a crashed build is retried; a second "
            "run skips the bundles that are complete. Writes OUTDIR/batch.json, "
            "OUTDIR/tour.json, the viewer site OUTDIR/_site/ and OUTDIR/index.html."
        ),
    )
    parser.add_argument(
        "inputs",
        nargs="+",
        metavar="INPUT",
        help="video files, folders of stills, folders holding them, quoted globs, or "
        "@LIST (a text file with one such input per line)",
    )
    parser.add_argument(
        "-o", "--output", required=True, type=Path, metavar="OUTDIR", help="the batch folder"
    )
    d = BatchConfig()
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="a running Dask scheduler (tcp://host:8786); default: a local cluster",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=d.workers,
        metavar="N",
        help="worker processes of the local cluster (default: one per core)",
    )
    parser.add_argument(
        "--retries",
        type=int,
        default=d.retries,
        metavar="K",
        help=f"tries more for a build that crashed or lost its worker (default {d.retries})",
    )
    parser.add_argument("--force", action="store_true", help="rebuild the complete bundles too")
    parser.add_argument(
        "--tour", action="store_true", help="travel links between the panoramas (autolink)"
    )
    parser.add_argument(
        "--no-site",
        dest="site",
        action="store_false",
        help="do not export the viewer site _site/ (a copy of the bundles' viewable files)",
    )
    parser.add_argument(
        "-q", "--quiet", action="store_true", help="print nothing but errors and failures"
    )
    add_build_options(parser)  # every build's options, as for `dmpano build`
    return parser


class BatchBar:
    """The batch's progress bar, fed by :func:`dmpano.many.run.batch`'s ``progress``."""

    def __init__(self, console: Console, disable: bool) -> None:
        self.console = console
        self._progress = Progress(
            TextColumn("batch"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[status]}"),
            TimeElapsedColumn(),
            console=console,
            disable=disable,
        )
        self._task = None

    def __enter__(self) -> BatchBar:
        self._progress.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self._progress.__exit__(*exc)

    def update(self, event: dict, state) -> None:
        if event["kind"] == "cluster" and event.get("dashboard"):
            self.console.print(f"Dask dashboard: {event['dashboard']}", highlight=False)
        with state.lock:
            finished = state.done + state.failed + state.skipped
            status = (
                f"{state.failed} failing, {len(state.running)} running, "
                f"{state.frames_per_second:.1f} frames/s"
            )
        if self._task is None:
            self._task = self._progress.add_task("batch", total=state.total, status=status)
        self._progress.update(self._task, completed=finished, status=status)


def run(args: argparse.Namespace) -> int:
    """Run ``dmpano batch``; 0 when nothing failed, 1 otherwise."""
    from dmpano.build_cli import build_config_from_args
    from dmpano.many.run import batch

    config = BatchConfig(
        workers=args.workers,
        retries=args.retries,
        force=args.force,
        tour=args.tour,
        site=args.site,
    )
    console = Console(stderr=True, quiet=args.quiet)
    with BatchBar(console, disable=args.quiet or not console.is_terminal) as bar:
        records = batch(
            args.inputs,
            args.output,
            scheduler=args.scheduler,
            config=config,
            build_config=build_config_from_args(args),
            progress=bar.update,
        )
    failed = [r for r in records if r["status"] == "failed"]
    if not args.quiet:
        console.print(records_table(records))
        console.print(f"wrote {args.output / 'index.html'}", highlight=False)
    for r in failed:  # even with --quiet: the failures are what needs doing
        Console(stderr=True).print(
            f"dmpano: batch: {r['input']}: {r['error']}", highlight=False, soft_wrap=True
        )
    return 1 if failed else 0


def records_table(records: list[dict]) -> Table:
    """One row per input: name, status, frames, span, seconds, tries, error."""
    table = Table(title="dmpano batch")
    for col in ("name", "status", "frames", "span", "s", "tries", "error"):
        table.add_column(col, overflow="fold")
    for r in records:
        span = "" if r["wraps"] is None else ("360°" if r["wraps"] else f"{r['span_deg']:.0f}°")
        table.add_row(
            r["name"],
            r["status"],
            "" if r["frames"] is None else str(r["frames"]),
            span,
            "" if r["seconds"] is None else f"{r['seconds']:.1f}",
            str(r["attempts"]),
            r["error"] or "",
        )
    return table
