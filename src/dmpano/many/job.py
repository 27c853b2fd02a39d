"""One build of a batch, as a Dask worker runs it.

:func:`build_job` is what the batch hands out (``client.submit``): it builds one bundle
with :func:`dmpano.pipeline.build` and returns its record. A bad input (any
:class:`~dmpano.errors.DmpanoError`: unreadable, too short, a static camera, an output
that is not a bundle) is the same on every worker, so it is returned as a failed record
and not retried; anything else (a crash, a worker killed) propagates, for the batch to
retry it. While it runs, the job logs events on the topic :data:`TOPIC` (started, frames
matched, done), which the batch's progress bar follows across workers.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

#: the Dask event topic of the builds' progress
TOPIC = "dmpano-batch"
#: a frames event is sent at most this often per build (seconds)
EVENT_EVERY_S = 0.5


def _logger(name: str, attempt: int, run: str):
    """``log(kind, **fields)`` sending events of this build to the scheduler (nothing when
    run outside a worker, as in a test of the job itself); ``run`` tells this batch's
    events from those of another batch on the same scheduler."""
    try:
        from distributed import get_worker

        worker = get_worker()
    except (ImportError, ValueError):
        return lambda kind, **fields: None, "local"

    def log(kind: str, **fields) -> None:
        msg = {"kind": kind, "name": name, "attempt": attempt, "run": run, **fields}
        worker.log_event(TOPIC, msg)

    return log, worker.address


def build_job(
    input_path: str,
    output: str,
    name: str,
    config,
    force: bool,
    attempt: int = 1,
    run: str = "",
) -> dict:
    """Build ``input_path`` into the bundle ``output`` and return the record.

    Parameters
    ----------
    input_path, output : str
        The video or still folder, and the bundle folder to write.
    name : str
        The input's name in the batch (the events carry it).
    config : dmpano.pipeline.BuildConfig
    force : bool
        Replace an old bundle at ``output``.
    attempt : int
        Which try this is (1 for the first), for the events.
    run : str
        The batch's id, for the events.

    Returns
    -------
    dict
        ``status`` ("built" or "failed"), ``seconds``, ``frames``, ``wraps``,
        ``span_deg``, ``error`` (one line or None), ``worker``, ``pid``,
        ``worker_peak_mb`` (the worker process's peak resident memory so far, MiB; None
        where the platform does not tell).
    """
    import cv2

    from dmpano.cli import one_line
    from dmpano.errors import DmpanoError
    from dmpano.pipeline import build

    cv2.setNumThreads(1)  # one build per worker thread: OpenCV's own pool would oversubscribe
    log, worker = _logger(name, attempt, run)
    pid = os.getpid()
    log("start", worker=worker, pid=pid)
    t0 = time.perf_counter()
    last = [t0, 0]  # time of the last frames event, frames matched since

    def progress(stage: str, advance: int, total: int | None) -> None:
        if stage != "motion":
            return
        last[1] += advance
        now = time.perf_counter()
        if now - last[0] >= EVENT_EVERY_S:
            log("frames", frames=last[1], total=total)
            last[0], last[1] = now, 0

    record = {"worker": worker, "pid": pid, "error": None, "frames": None}
    record |= {"wraps": None, "span_deg": None}
    try:
        bundle = build(Path(input_path), Path(output), config, force=force, progress=progress)
    except DmpanoError as exc:
        record |= {"status": "failed", "error": one_line(exc)}
    else:
        record |= {"status": "built"} | bundle_figures(bundle.manifest)
    if last[1]:
        log("frames", frames=last[1], total=None)
    record["seconds"] = round(time.perf_counter() - t0, 3)
    record["worker_peak_mb"] = _peak_mb()
    log("done", status=record["status"], seconds=record["seconds"])
    return record


def _peak_mb() -> float | None:
    """Peak resident memory of this process so far (MiB), None where unknown."""
    try:
        import resource
    except ImportError:  # Windows
        return None
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)  # KiB on Linux


def bundle_figures(manifest: dict) -> dict:
    """``frames``, ``wraps`` and ``span_deg`` of a bundle's manifest."""
    pano = manifest["panorama"]
    return {
        "frames": len(manifest["frames"]),
        "wraps": bool(pano["wraps"]),
        "span_deg": round(float(pano["span_deg"]), 2),
    }
