"""``dmpano batch``: many videos built at once on Dask (the paper's fourth use, §1).

The builds are handed out as futures (``client.submit`` for each input, gathered with
``as_completed``), so that a long video holds back no other; each runs
:func:`dmpano.many.job.build_job` on a worker. Without a client or a scheduler address
the batch starts a ``dask.distributed.LocalCluster`` of worker processes with one
thread each, as many as the machine has cores unless told; given an address it joins
a running scheduler (``dask scheduler`` / ``dask worker`` by hand, dask-jobqueue,
Kubernetes). The workers must see the inputs and the output folder at the same paths
(a shared file system).

Isolation and resume: a bad input is recorded with its one-line error and not tried
again (it would fail the same way everywhere); a crash or a lost worker is retried up
to ``retries`` times, on another worker when there is one (Dask itself also moves a
task off a worker that dies, see ``distributed.scheduler.allowed-failures``). Each
bundle is written atomically by the build, so a killed build leaves no bundle. A later
batch into the same folder skips every bundle that opens and records the size and
modification time its input has now (``source.input_bytes`` / ``input_mtime_ns``);
``force`` rebuilds all.

The batch folder holds one bundle per input, ``batch.json`` (the records, rewritten
atomically after every build), ``tour.json`` (every bundle, travel links between them
with ``tour``), ``_site/`` (the viewer of that tour, when the viewer is built),
``_thumbs/`` and ``index.html`` (a card per input: thumbnail, figures, viewer and
report links).
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from dmpano.errors import DmpanoError, OutputError, ParameterError, check_param
from dmpano.many.inputs import BatchInput, find_inputs
from dmpano.many.job import TOPIC, build_job, bundle_figures

#: ``format`` of batch.json, which also marks a folder as a batch's output
FORMAT = "dmpano-batch"
VERSION = 1
RECORDS_NAME = "batch.json"
#: the port of the dashboard when it is free (Dask's default)
DASHBOARD_PORT = 8787
#: seconds to wait for the first worker of a scheduler given by address
WORKER_WAIT_S = 60.0
#: seconds to keep trying to reach a scheduler given by address
CONNECT_TIMEOUT_S = 10.0


@dataclass(frozen=True)
class BatchConfig:
    """How a batch runs (the builds themselves take a :class:`~dmpano.pipeline.BuildConfig`).

    Attributes
    ----------
    workers : int or None
        Worker processes of the local cluster (None: one per core). Ignored with a
        scheduler address or a client.
    retries : int
        How many more times a build that crashed or lost its worker is tried.
    force : bool
        Rebuild every bundle, complete or not.
    tour : bool
        Put travel links between the bundles (``dmpano tour autolink``).
    site : bool
        Export the viewer of the batch's tour into ``_site/`` (a copy of every bundle's
        viewable files; skipped with a note when the viewer is not built).
    """

    workers: int | None = None
    retries: int = 2
    force: bool = False
    tour: bool = False
    site: bool = True

    def __post_init__(self) -> None:
        check_param(
            self.workers is None or (isinstance(self.workers, int) and self.workers >= 1),
            "workers",
            "an integer >= 1 or None",
            self.workers,
        )
        check_param(
            isinstance(self.retries, int) and self.retries >= 0,
            "retries",
            "an integer >= 0",
            self.retries,
        )


@dataclass
class BatchState:
    """What the progress bar shows, updated from the workers' events and the results.

    Attributes
    ----------
    total, done, failed, skipped : int
        Inputs in the batch; built; failed for good; skipped as complete.
    running : dict
        Name -> worker address of the builds under way.
    frames : int
        Frames matched across all workers so far.
    started : float
        ``time.perf_counter()`` at the first submission.
    starts : dict
        Name -> how many times a worker started its build.
    dashboard : str or None
        The Dask dashboard's address.
    """

    total: int = 0
    done: int = 0
    failed: int = 0
    skipped: int = 0
    running: dict = field(default_factory=dict)
    frames: int = 0
    started: float = field(default_factory=time.perf_counter)
    starts: dict = field(default_factory=dict)
    dashboard: str | None = None
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    @property
    def frames_per_second(self) -> float:
        """Frames matched per second of the batch's wall time, all workers together."""
        return self.frames / max(time.perf_counter() - self.started, 1e-9)


def batch(
    inputs: list[str | os.PathLike],
    out_dir: str | os.PathLike,
    client=None,
    *,
    scheduler: str | None = None,
    config: BatchConfig = BatchConfig(),
    build_config=None,
    progress: Callable[[dict, BatchState], None] | None = None,
) -> list[dict]:
    """Build every input into ``out_dir/<name>/`` on Dask; return one record per input.

    Parameters
    ----------
    inputs : list of str or PathLike
        Videos, still folders, folders holding them, globs, ``@LIST`` files (see
        :mod:`dmpano.many.inputs`).
    out_dir : str or PathLike
        The batch folder: created if missing (its parent must exist); an existing one
        must be empty or a batch's.
    client : distributed.Client, optional
        Run on this client's cluster (it is left open).
    scheduler : str, optional
        Else the address of a running scheduler (``tcp://host:8786``); else a local
        cluster is started and closed.
    config : BatchConfig
    build_config : dmpano.pipeline.BuildConfig, optional
        Every build's configuration (default: ``BuildConfig()``).
    progress : callable(event, state), optional
        Called on every worker event (``kind``: start, frames, done), on each record
        (``kind`` "record") and once the cluster is up (``kind`` "cluster", with
        ``dashboard`` and ``workers``); ``state`` is the :class:`BatchState`.

    Returns
    -------
    list of dict
        In the order of the inputs: ``input``, ``name``, ``bundle`` (relative to
        ``out_dir``), ``status`` ("built", "skipped" or "failed"), ``seconds``,
        ``frames``, ``wraps``, ``span_deg``, ``error`` (one line or None), ``attempts``,
        ``worker``, ``worker_peak_mb``. ``batch.json`` holds these after the records of
        earlier batches into the same folder whose bundles are still there (so do the
        tour and the index).

    Raises
    ------
    DmpanoError
        The output folder cannot be used, no input was found, or the scheduler cannot be
        reached. A failing input is never raised: it is a record.
    """
    from dmpano.pipeline import BuildConfig

    build_config = BuildConfig() if build_config is None else build_config
    out = _batch_folder(Path(out_dir))
    items = find_inputs([os.fspath(p) for p in inputs], out)
    state = BatchState(total=len(items))
    say = progress or (lambda event, state: None)
    records: dict[str, dict] = {}
    todo: list[BatchInput] = []
    for item in items:
        record = _record(item)
        if item.kind == "missing":
            record |= {"status": "failed", "error": f"{record['input']} does not exist"}
        elif not config.force and (figures := _complete(out / item.name, item)) is not None:
            record |= {"status": "skipped", "seconds": 0.0, "attempts": 0} | figures
        else:
            todo.append(item)
            continue
        records[item.name] = record
        state.failed += record["status"] == "failed"
        state.skipped += record["status"] == "skipped"

    def ordered() -> list[dict]:
        return [records[i.name] for i in items if i.name in records]

    # the folder keeps the bundles of earlier batches into it: their records stay in
    # batch.json, the tour and the index while their bundles are there
    names = {i.name for i in items}
    earlier = [r for r in _read_records(out) if r.get("name") not in names and _still_there(out, r)]

    def everything() -> list[dict]:
        return [*earlier, *ordered()]

    _write_records(out, everything())
    if todo:
        with contextlib.ExitStack() as stack:
            client = client or _client(stack, scheduler, config)
            state.dashboard = getattr(client, "dashboard_link", None)
            say({"kind": "cluster", "dashboard": state.dashboard}, state)
            _run(client, todo, out, build_config, config, state, say, records, everything)
    _write_records(out, everything())
    from dmpano.many.index import write_index

    write_index(out, everything(), tour=config.tour, site=config.site)
    return ordered()


def _record(item: BatchInput) -> dict:
    from dmpano.io.names import display_path

    return {
        "input": display_path(item.path),  # a name that is not UTF-8 is written \xNN
        "name": item.name,
        "bundle": item.name,
        "kind": item.kind,
        "status": None,
        "seconds": None,
        "frames": None,
        "wraps": None,
        "span_deg": None,
        "error": None,
        "attempts": 0,
        "worker": None,
        "worker_peak_mb": None,
    }


def _run(client, todo, out, build_config, config, state, say, records, everything) -> None:
    """Submit the builds, retry what crashed, record every result as it comes (``records``
    by name; ``everything()``: what batch.json holds)."""
    from distributed import as_completed

    def on_event(event) -> None:
        msg = event[1] if isinstance(event, tuple) else event
        if not isinstance(msg, dict) or msg.get("kind") not in ("start", "frames", "done"):
            return
        if msg.get("run") != run_id:
            return  # another batch on the same scheduler
        with state.lock:
            name = msg.get("name")
            if msg["kind"] == "start":
                state.running[name] = msg.get("worker")
                state.starts[name] = state.starts.get(name, 0) + 1
            elif msg["kind"] == "frames":
                state.frames += int(msg.get("frames") or 0)
            else:
                state.running.pop(name, None)
        say(msg, state)

    by_key: dict[str, tuple[BatchInput, int]] = {}
    run_id = f"{socket.gethostname()}-{os.getpid()}-{time.time_ns()}"
    client.subscribe_topic(TOPIC, on_event)

    def submit(item: BatchInput, attempt: int, avoid: str | None = None):
        bundle = out / item.name
        # an old bundle (stale or damaged: complete ones were skipped) is replaced, and so
        # is one this job wrote itself: Dask runs a finished job again when the worker that
        # holds its result dies before the batch gathers it, and that run finds the
        # bundle. Anything else at that path is the user's, and the build refuses it
        # even so (it replaces only empty folders and bundles)
        others = None
        if avoid is not None:
            workers = [w for w in client.scheduler_info()["workers"] if w != avoid]
            others = workers or None
        fut = client.submit(
            build_job,
            str(item.path),
            str(bundle),
            item.name,
            build_config,
            True,
            attempt,
            run_id,
            key=f"dmpano-build-{item.name}-{attempt}-{run_id}",
            pure=False,
            **({} if others is None else {"workers": others, "allow_other_workers": True}),
        )
        by_key[fut.key] = (item, attempt)
        return fut

    state.started = time.perf_counter()
    pending = as_completed([submit(item, 1) for item in todo])
    try:
        for fut in pending:
            item, attempt = by_key.pop(fut.key)
            try:
                result = fut.result()
            except Exception as exc:  # a crash or a lost worker: tried again elsewhere
                from dmpano.cli import one_line

                with state.lock:
                    worker = state.running.pop(item.name, None)
                if attempt <= config.retries:
                    pending.add(submit(item, attempt + 1, avoid=worker))
                    continue
                hint = ""
                if isinstance(exc, ImportError):
                    hint = "; install dmpano (and its dependencies) on every worker"
                result = {
                    "status": "failed",
                    "error": f"the build crashed {attempt} times; last: "
                    f"{type(exc).__name__}: {one_line(exc)}{hint}",
                    "worker": worker,
                }
            fut.release()
            record = _record(item) | result
            record.pop("pid", None)
            record["attempts"] = max(attempt, state.starts.get(item.name, 0))
            with state.lock:
                state.running.pop(item.name, None)
                state.done += record["status"] == "built"
                state.failed += record["status"] == "failed"
                records[item.name] = record
            _write_records(out, everything())
            say({"kind": "record", **record}, state)
    except BaseException:
        for fut in list(pending.futures):
            fut.cancel()
        raise
    finally:
        with contextlib.suppress(Exception):
            client.unsubscribe_topic(TOPIC)


def _client(stack: contextlib.ExitStack, scheduler: str | None, config: BatchConfig):
    """A client of the scheduler at ``scheduler``, else of a new local cluster (both
    closed with ``stack``)."""
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = stack.enter_context(Client(scheduler, timeout=CONNECT_TIMEOUT_S))
        except (OSError, TimeoutError) as exc:
            raise ParameterError(
                f"--scheduler: cannot reach the Dask scheduler at {scheduler} ({exc}); start "
                "one with `dask scheduler` (and workers with `dask worker ADDRESS`) or check "
                "the address"
            ) from None
        try:
            client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except TimeoutError:
            raise ParameterError(
                f"--scheduler: no worker joined the scheduler at {scheduler} within "
                f"{WORKER_WAIT_S:.0f} s; start some with `dask worker {scheduler}`"
            ) from None
        return client
    workers = config.workers or os.cpu_count() or 1
    cluster = stack.enter_context(
        LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=f":{DASHBOARD_PORT}" if _port_free(DASHBOARD_PORT) else ":0",
            # a build holds a few hundred MB; the default limit (memory / workers) stays
            memory_limit="auto",
        )
    )
    return stack.enter_context(Client(cluster))


def _port_free(port: int) -> bool:
    """Whether ``port`` can be bound on every interface (another dashboard may hold it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("", port))
        except OSError:
            return False
    return True


def _complete(bundle: Path, item: BatchInput) -> dict | None:
    """The figures of ``bundle`` when it opens and was built from ``item`` as it is now
    (same ``input_bytes`` and ``input_mtime_ns``); None when it must be built."""
    from dmpano.bundle import Bundle
    from dmpano.io.frames import input_stamp

    if not (bundle / "manifest.json").is_file():
        return None
    try:
        manifest = Bundle.open(bundle).manifest
    except DmpanoError:
        return None
    stamp = input_stamp([item.path])
    src = manifest["source"]
    if any(src.get(k) != v for k, v in stamp.items()):
        return None
    return bundle_figures(manifest)


def _batch_folder(out: Path) -> Path:
    """``out``, created if missing; an existing one must be empty or a batch's own."""
    from dmpano.io.names import display_path

    if out.exists() and not out.is_dir():
        raise OutputError(f"{display_path(out)} exists and is not a folder; choose another -o")
    if not out.exists():
        if not out.parent.is_dir():
            raise OutputError(
                f"cannot create {display_path(out)}: the folder {display_path(out.parent)} "
                "does not exist; create it or choose another -o"
            )
        try:
            out.mkdir()
        except OSError as exc:
            raise OutputError(
                f"cannot create {display_path(out)}: {exc.strerror or exc}; check the "
                "permissions of its folder"
            ) from exc
        return out
    if any(out.iterdir()) and not _is_batch_folder(out):
        raise OutputError(
            f"refusing to write into {display_path(out)}: it is neither empty nor a batch's "
            f"output (no {RECORDS_NAME}); choose a new or empty folder for -o"
        )
    return out


def _is_batch_folder(out: Path) -> bool:
    try:
        doc = json.loads((out / RECORDS_NAME).read_bytes())
    except (OSError, ValueError, RecursionError):
        return False
    return isinstance(doc, dict) and doc.get("format") == FORMAT


def _read_records(out: Path) -> list[dict]:
    """The records of batch.json (none when it is missing or damaged)."""
    try:
        doc = json.loads((out / RECORDS_NAME).read_bytes())
    except (OSError, ValueError, RecursionError):
        return []
    recs = doc.get("inputs") if isinstance(doc, dict) else None
    return [r for r in recs if isinstance(r, dict)] if isinstance(recs, list) else []


def _still_there(out: Path, record: dict) -> bool:
    """Whether an earlier record's bundle is still a complete bundle of the folder."""
    from dmpano.bundle.writer import is_bundle_folder

    name = record.get("name")
    ok = record.get("status") in ("built", "skipped") and isinstance(name, str)
    return ok and "/" not in name and is_bundle_folder(out / name)


def _write_records(out: Path, records: list[dict]) -> None:
    from dmpano.io.atomic import atomic_write_text

    doc = {"format": FORMAT, "version": VERSION, "inputs": records}
    atomic_write_text(out / RECORDS_NAME, json.dumps(doc, indent=1, ensure_ascii=False) + "\n")
