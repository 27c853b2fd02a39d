"""``dmpano batch`` on Dask: a real LocalCluster of 2 worker processes, a scheduler and a
worker started as separate processes, the inputs' discovery and names, resume, and the
index page."""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpano.bundle import Bundle
from dmpano.errors import InputError, OutputError, ParameterError
from dmpano.many import BatchConfig, batch, find_inputs
from dmpano.many.inputs import name_inputs
from dmpano.pipeline import BuildConfig
from dmpano.synth import SweepConfig, bundled_panorama, write_sweep

#: the builds of these tests: the objects stage off (the sweeps have no movers)
FAST = replace(BuildConfig(), objects=replace(BuildConfig().objects, enabled=False))


def _sweep(work: Path, name: str, seed: int, pan_deg: float | None) -> Path:
    extra = {} if pan_deg is None else {"pan_deg": pan_deg, "overlap_deg": 0.0}
    cfg = SweepConfig(width=192, height=144, focal_px=192.0, pan_speed_deg=2.5, seed=seed, **extra)
    folder = work / f"sweep-{name}"
    write_sweep(bundled_panorama(), folder, cfg)
    return folder


@pytest.fixture(scope="module")
def videos(tmp_path_factory) -> Path:
    """``in/``: three open pans (a, b, c: 37 frames), a full turn (turn: 157 frames), a
    file that is no video (bad.mp4), and a folder of stills (stills/: 6 frames of a)."""
    work = tmp_path_factory.mktemp("batch")
    src = work / "in"
    src.mkdir()
    for i, name in enumerate("abc"):
        sweep = _sweep(work, name, seed=10 + i, pan_deg=90.0)
        shutil.copy(sweep / "sweep.mp4", src / f"{name}.mp4")
    turn = _sweep(work, "turn", seed=3, pan_deg=None)
    shutil.copy(turn / "sweep.mp4", src / "turn.mp4")
    (src / "bad.mp4").write_bytes(b"not a video at all\n" * 50)
    stills = src / "stills"
    stills.mkdir()
    for f in sorted((work / "sweep-a" / "frames").iterdir())[:30:5]:
        shutil.copy(f, stills / f.name)
    return src


def _records(out: Path) -> dict[str, dict]:
    doc = json.loads((out / "batch.json").read_text())
    assert doc["format"] == "dmpano-batch"
    return {r["name"]: r for r in doc["inputs"]}


def test_a_local_cluster_builds_all_retries_a_killed_worker_and_resumes(videos, tmp_path):
    out = tmp_path / "out"
    killed: list[int] = []

    def kill_turn(event: dict, state) -> None:
        # the full turn's worker is killed once its build is matching frames
        if event.get("name") == "turn" and event["kind"] == "frames" and not killed:
            pid = next(iter(starts[-1:]), None)
            if pid is not None:
                killed.append(pid)
                os.kill(pid, signal.SIGKILL)
        if event.get("name") == "turn" and event["kind"] == "start":
            starts.append(event["pid"])

    starts: list[int] = []
    records = batch(
        [videos],
        out,
        config=BatchConfig(workers=2, retries=1, site=False),
        build_config=FAST,
        progress=kill_turn,
    )
    by = {r["name"]: r for r in records}
    assert set(by) == {"a", "b", "c", "turn", "bad", "stills"}
    assert killed, "the turn's worker was never killed"
    # the turn was started again, on a live worker, and built
    assert len(starts) >= 2 and starts[-1] != killed[0]
    assert by["turn"]["status"] == "built" and by["turn"]["attempts"] >= 2
    assert by["turn"]["wraps"] is True and by["turn"]["frames"] == 157
    for name in ("a", "b", "c", "stills"):
        assert by[name]["status"] == "built", by[name]
        assert by[name]["wraps"] is False
    assert by["stills"]["frames"] == 6
    for name in ("a", "b", "c", "turn", "stills"):
        Bundle.open(out / name)  # complete and valid
    assert by["bad"]["status"] == "failed"
    assert "not a video OpenCV can decode" in by["bad"]["error"]
    assert "\n" not in by["bad"]["error"]
    # the killed build left no bundle-in-progress beside the bundles
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == []
    assert _records(out) == by

    # a second run builds nothing: every complete bundle is skipped (the bad one is
    # tried again: it may have been fixed meanwhile)
    stamps = {n: (out / n / "manifest.json").stat().st_mtime_ns for n in by if n != "bad"}
    again = {
        r["name"]: r
        for r in batch([videos], out, config=BatchConfig(workers=2, site=False), build_config=FAST)
    }
    assert {n: r["status"] for n, r in again.items()} == {
        "a": "skipped",
        "b": "skipped",
        "c": "skipped",
        "turn": "skipped",
        "stills": "skipped",
        "bad": "failed",
    }
    assert again["turn"]["frames"] == 157 and again["turn"]["wraps"] is True
    assert {n: (out / n / "manifest.json").stat().st_mtime_ns for n in stamps} == stamps

    # an input that changed is built again, and only that one
    os.utime(videos / "b.mp4", ns=(time.time_ns(), time.time_ns()))
    third = {
        r["name"]: r["status"]
        for r in batch(
            [videos / "b.mp4", videos / "c.mp4"],
            out,
            config=BatchConfig(workers=1, tour=True),
            build_config=FAST,
        )
    }
    assert third == {"b": "built", "c": "skipped"}
    # the earlier bundles stay in the folder's records, the failure of an input not in
    # this run does not
    assert set(_records(out)) == {"a", "b", "c", "turn", "stills"}

    # the index page links every panorama's viewer and report; the tour lists them all,
    # with travel links between the pans of the same place
    page = (out / "index.html").read_text()
    for name in ("a", "b", "c", "turn", "stills"):
        assert f'href="{name}/report.html"' in page
        assert f'href="_site/index.html?pano={name}"' in page
        assert (out / "_thumbs" / f"{name}.jpg").is_file()
    assert (out / "_site" / "index.html").is_file()
    tour = json.loads((out / "tour.json").read_text())
    assert {p["id"] for p in tour["panoramas"]} == {"a", "b", "c", "turn", "stills"}
    assert tour["links"] and all(x["auto"] for x in tour["links"])
    assert {x["from"] for x in tour["links"]} <= {"a", "b", "c", "turn", "stills"}
    import dmpano

    assert dmpano.batch is batch


def test_the_batch_runs_on_a_scheduler_and_a_worker_started_apart(videos, tmp_path):
    info = tmp_path / "scheduler.json"
    env = os.environ | {"PYTHONWARNINGS": "ignore"}
    sched = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "dask",
            "scheduler",
            "--host",
            "127.0.0.1",
            "--port",
            "0",
            "--no-dashboard",
            "--scheduler-file",
            str(info),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    worker = None
    try:
        end = time.monotonic() + 60
        while not info.is_file() or not info.read_text().strip():
            assert sched.poll() is None, "the scheduler exited"
            assert time.monotonic() < end, "the scheduler did not start"
            time.sleep(0.1)
        address = json.loads(info.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        worker = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "dask",
                "worker",
                address,
                "--nthreads",
                "1",
                "--nworkers",
                "1",
                "--no-dashboard",
                "--host",
                "127.0.0.1",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
        )
        out = tmp_path / "out"
        records = batch([videos / "a.mp4"], out, scheduler=address, build_config=FAST)
        assert [(r["name"], r["status"]) for r in records] == [("a", "built")]
        # built by the worker started apart: its address is on the scheduler's host
        assert records[0]["worker"].startswith("tcp://127.0.0.1:")
        for r in records:
            Bundle.open(out / r["name"])
    finally:
        for proc in (worker, sched):
            if proc is not None:
                proc.send_signal(signal.SIGTERM)
        for proc in (worker, sched):
            if proc is not None:
                try:
                    proc.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()


@contextlib.contextmanager
def _threads_client(n_workers: int):
    """A Client of an in-process LocalCluster (threads: a monkeypatched job reaches it)."""
    from distributed import Client, LocalCluster

    with (
        LocalCluster(
            n_workers=n_workers, threads_per_worker=1, processes=False, dashboard_address=":0"
        ) as cluster,
        Client(cluster) as client,
    ):
        yield client


def _crash_first(input_path, output, name, config, force, attempt=1, run=""):
    """A build that crashes (not a DmpanoError) on its first try, then runs; c always
    crashes."""
    from dmpano.many.job import build_job

    if attempt == 1 or name == "c":
        raise RuntimeError(f"segfault-like crash of {name}")
    return build_job(input_path, output, name, config, force, attempt, run)


def test_a_crashed_build_is_retried_and_one_that_keeps_crashing_is_recorded(
    videos, tmp_path, monkeypatch
):
    monkeypatch.setattr("dmpano.many.run.build_job", _crash_first)
    with _threads_client(2) as client:
        records = batch(
            [videos / "a.mp4", videos / "c.mp4"],
            tmp_path / "out",
            client,
            config=BatchConfig(retries=2, site=False),
            build_config=FAST,
        )
    a, c = records
    assert (a["status"], a["attempts"]) == ("built", 2)
    Bundle.open(tmp_path / "out" / "a")
    assert (c["status"], c["attempts"]) == ("failed", 3)
    assert c["error"] == ("the build crashed 3 times; last: RuntimeError: segfault-like crash of c")
    assert not (tmp_path / "out" / "c").exists()


def _run_twice(input_path, output, name, config, force, attempt=1, run=""):
    """A job Dask runs twice with the same arguments, as it does when the worker holding a
    finished job's result dies before the batch gathers it."""
    from dmpano.many.job import build_job

    build_job(input_path, output, name, config, force, attempt, run)
    return build_job(input_path, output, name, config, force, attempt, run)


def test_a_job_run_again_by_dask_replaces_its_own_bundle(videos, tmp_path, monkeypatch):
    """The second run finds the first's bundle: it is replaced, not refused ("b exists;
    pass --force", once, when a killed worker had held b's result)."""
    monkeypatch.setattr("dmpano.many.run.build_job", _run_twice)
    with _threads_client(1) as client:
        (a,) = batch(
            [videos / "a.mp4"],
            tmp_path / "out",
            client,
            config=BatchConfig(retries=0, site=False),
            build_config=FAST,
        )
    assert (a["status"], a["error"]) == ("built", None)
    Bundle.open(tmp_path / "out" / "a")


def test_an_unreachable_scheduler_is_one_clear_error(tmp_path, videos, monkeypatch):
    monkeypatch.setattr("dmpano.many.run.CONNECT_TIMEOUT_S", 1.0)
    with pytest.raises(ParameterError, match=r"--scheduler: cannot reach the Dask scheduler"):
        batch([videos / "a.mp4"], tmp_path / "out", scheduler="tcp://127.0.0.1:9")


def test_the_cli_prints_a_table_and_exits_1_when_an_input_failed(videos, tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "dmpano",
            "batch",
            str(videos / "a.mp4"),
            str(videos / "bad.mp4"),
            "-o",
            str(out),
            "--workers",
            "1",
            "--no-objects",
            "--no-site",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 1, proc.stderr
    lines = [x for x in proc.stderr.splitlines() if x.startswith("dmpano: batch:")]
    assert len(lines) == 1 and "bad.mp4" in lines[0] and "not a video" in lines[0]
    assert "Traceback" not in proc.stderr
    recs = _records(out)
    assert recs["a"]["status"] == "built" and recs["bad"]["status"] == "failed"
    assert re.search(r"^Dask dashboard: http://127\.0\.0\.1:\d+/status$", proc.stderr, re.M)


# --- inputs and names ---------------------------------------------------------------------


def test_inputs_are_found_in_folders_globs_and_lists(tmp_path):
    (tmp_path / "v").mkdir()
    for name in ("x.mp4", "y.MOV", "notes.txt"):
        (tmp_path / "v" / name).write_bytes(b"0")
    turn = tmp_path / "v" / "turn1"
    turn.mkdir()
    for i in range(3):
        (turn / f"{i}.jpg").write_bytes(b"0")
    bundle = tmp_path / "v" / "old"  # a bundle is never an input
    bundle.mkdir()
    (bundle / "manifest.json").write_text("{}")
    (bundle / "panorama.jpg").write_bytes(b"0")
    (bundle / "p2.jpg").write_bytes(b"0")
    listing = tmp_path / "list.txt"
    listing.write_text("# the site survey\n\nv/x.mp4\nv/missing.mp4\n")
    got = find_inputs([str(tmp_path / "v"), f"@{listing}", str(tmp_path / "v" / "*.MOV")])
    assert [(i.name, i.kind) for i in got] == [
        ("turn1", "stills"),
        ("x", "video"),
        ("y", "video"),
        ("missing", "missing"),
    ]
    # an image given (or matched) stands for its folder's turn
    assert [(i.name, i.kind) for i in find_inputs([str(turn / "0.jpg")])] == [("turn1", "stills")]
    # the batch's own output is never read as input
    assert [i.name for i in find_inputs([str(tmp_path / "v")], out_dir=turn)] == ["x", "y"]
    with pytest.raises(InputError, match="no video or still folder among the inputs"):
        find_inputs([str(tmp_path / "v" / "notes*")])
    with pytest.raises(InputError, match="cannot read the input list"):
        find_inputs(["@" + str(tmp_path / "nope.txt")])


def test_colliding_names_take_their_folder_then_a_digest(tmp_path):
    paths = [tmp_path / "day1" / "turn.mp4", tmp_path / "day2" / "turn.mp4", tmp_path / "x.mp4"]
    names = [i.name for i in name_inputs([(p, "video") for p in paths])]
    assert names == ["day1-turn", "day2-turn", "x"]
    twin = [tmp_path / "a" / "day1" / "turn.mp4", tmp_path / "b" / "day1" / "turn.mp4"]
    names = [i.name for i in name_inputs([(p, "video") for p in twin])]
    assert names[0] != names[1] and all(re.fullmatch(r"day1-turn-[0-9a-f]{6}", n) for n in names)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(st.sampled_from(["a", "b", "A", "ü"]), st.sampled_from(["t", "T", "t.x", "ü"])),
        min_size=1,
        max_size=8,
        unique=True,
    ),
    st.randoms(use_true_random=False),
)
def test_names_are_unique_ids_and_do_not_depend_on_the_order(parts, rnd):
    from dmpano.bundle.jsonfile import ID_PATTERN

    items = [(Path("/data") / d / f"{f}.mp4", "video") for d, f in parts]
    names = {str(i.path): i.name for i in name_inputs(items)}
    assert len(set(names.values())) == len(items)
    assert all(ID_PATTERN.match(n) for n in names.values())
    shuffled = items[:]
    rnd.shuffle(shuffled)
    assert {str(i.path): i.name for i in name_inputs(shuffled)} == names


def test_an_output_folder_of_other_files_is_refused(tmp_path, videos):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "holiday.jpg").write_bytes(b"keep me")
    with pytest.raises(OutputError, match="neither empty nor a batch's output"):
        batch([videos / "a.mp4"], out)
    assert (out / "holiday.jpg").read_bytes() == b"keep me"
    with pytest.raises(OutputError, match="does not exist"):
        batch([videos / "a.mp4"], tmp_path / "no" / "out")


def test_a_folder_in_the_way_of_a_bundle_is_a_failed_record_not_replaced(tmp_path, videos):
    out = tmp_path / "out"
    out.mkdir()
    (out / "batch.json").write_text(json.dumps({"format": "dmpano-batch", "version": 1}))
    (out / "a").mkdir()
    (out / "a" / "notes.txt").write_text("the user's")
    (rec,) = batch([videos / "a.mp4"], out, config=BatchConfig(workers=1), build_config=FAST)
    assert rec["status"] == "failed" and "refusing to replace" in rec["error"]
    assert (out / "a" / "notes.txt").read_text() == "the user's"


def test_batch_config_checks_its_fields():
    with pytest.raises(ParameterError, match="workers"):
        BatchConfig(workers=0)
    with pytest.raises(ParameterError, match="retries"):
        BatchConfig(retries=-1)


def test_the_dashboard_port_is_not_taken_twice():
    import socket

    from dmpano.many.run import _port_free

    with socket.socket() as s:
        s.bind(("", 0))
        s.listen()
        assert not _port_free(s.getsockname()[1])
    assert threading.active_count() >= 1


def test_a_name_that_is_not_utf8_is_recorded_as_bytes(tmp_path):
    gone = os.fsdecode(bytes(tmp_path) + b"/caf\xe9.mp4")  # Latin-1 bytes, never created
    (rec,) = batch([gone], tmp_path / "out")
    assert rec["status"] == "failed" and rec["name"] == "caf"
    text = (tmp_path / "out" / "batch.json").read_bytes().decode("utf-8")
    assert "caf\\\\xe9.mp4" in text  # JSON's escape of the backslash of \xe9
    assert rec["error"].endswith("caf\\xe9.mp4 does not exist")
