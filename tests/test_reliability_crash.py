"""Crash safety and the writer lock, through the real CLI in subprocesses.

- A conversion killed with SIGKILL at a random moment, then re-run, ends with a store identical (content hash
  over table rows and array bytes, :mod:`store_hash`) to an uninterrupted run: KITTI (a synthetic root of 12
  frames in KITTI's formats: 3 splits of 4 frames, a part each, since the CLI cannot set frames per part) and
  Waymo (4 simulated v1 segments of 2 frames, one part each), killed runs with ``--workers 2``. The same for
  ``occdata labels STORE --voxel-size 0.2 --workers 2`` adding a label set to the KITTI store. The
  uninterrupted reference runs use 1 worker and the re-runs (the CLI's ``main`` in this process: no second
  interpreter start-up) 2 workers for one seed and 1 for the others, so the hash also shows that the store
  does not depend on the number of workers.
- Each seed kills at a random delay after an anchor event seen from outside (the lock file naming the
  process, the k-th part published), so kills land at every stage whatever the machine's speed: workers
  starting, a part being written, between parts, during the commit (a conversion's three seeds are anchored
  on the lock, the first part and the last part; the labels' two on the lock and the first part). The state
  each kill left is recorded and printed (``pytest -s``), with how many kills landed mid-run (process alive,
  nothing committed yet).
- KITTI and labels are killed as a process group (main process and workers, as a power cut or a container
  kill does); Waymo's main process alone (``kill -9 PID``, as the OOM killer does), its orphaned workers
  (which exit when it dies) not killed by the test. A main-process-only kill of the KITTI conversion and of
  ``occdata labels`` must not leave the store locked either: their workers (started by forkserver through
  the shared runner, occdata/pipeline/tasks.py) never hold the lock, and exit by themselves, mid-task.
- Two conversions into one store: the second is refused at once, naming the store and the first one's pid,
  and the first completes with the same store as a lone run.
"""

from __future__ import annotations

import contextlib
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from proc_tree import descendants
from store_hash import diff_digests, store_digests

from occdata.cli.main import main
from occdata.store import Store
from occdata.store.verify import verify_store
from occdata.synth import waymo as ws
from occdata.synth.kitti import write_synthetic_kitti

KITTI_FRAMES = 12
KITTI_PARTS = 3
WAYMO_SEGMENTS = {"training": 3, "validation": 1}
WAYMO_FRAMES_PER_SEGMENT = 2
WAYMO_PARTS = sum(WAYMO_SEGMENTS.values())
# a coarser grid and a smaller image than the defaults: the same code paths, 3x faster
WAYMO_OPTIONS = ["--voxel-size", "0.4", "--image-scale", "0.25"]
LABEL_OPTIONS = ["--voxel-size", "0.2"]
T0 = 1_553_735_853_462_203

# (seed, anchor, delay range in s). Anchor 0: the lock file names the process (the writer is open: workers
# starting, the first part being made); k >= 1: k parts published (the next ones being made). The last entry
# of each plan is anchored on the last part, so that kill lands during the commit (or just after it).
# (A part of 4 synthetic frames takes ~0.3 s: the delays after an anchor stay well inside the parts still to make.)
KITTI_PLAN = ((11, 0, (0.1, 1.0)), (22, 1, (0.0, 0.15)), (55, KITTI_PARTS, (0.0, 0.1)))
WAYMO_PLAN = ((101, 0, (0.2, 1.5)), (202, 1, (0.0, 0.2)), (404, WAYMO_PARTS, (0.0, 0.1)))
LABELS_PLAN = ((7, 0, (0.3, 1.5)), (8, 1, (0.0, 0.3)))


def plans(plan: tuple) -> list:
    """The default run kills once mid-run (after one part is published); the exhaustive tier (``pytest -m
    slow``) every kill of the plan."""
    return [pytest.param(plan[1:2], id="one-kill"), pytest.param(plan, id="every-kill", marks=pytest.mark.slow)]


KILL_LOG: list[tuple[str, int, str, str, str]] = []  # (what, seed, when, state left, re-run)


# ----------------------------------------------------------------------------------------------------------
# processes


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "occdata", *args]


def _status(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return ""


def _alive(pid: int) -> bool:
    s = _status(pid)
    return bool(s) and "State:\tZ" not in s


def _kill_group(pgid: int) -> None:
    """SIGKILL the process group ``pgid`` (a ``kill -9`` of the whole conversion), but for Python's resource
    tracker, which then unlinks the named semaphores of the processes it served and exits (killed with them,
    it leaves them in /dev/shm, ~20 a run). The group is stopped first, so that no process escapes the kill."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(pgid, signal.SIGSTOP)
    spared = []
    for pid in _group(pgid):
        if _is_resource_tracker(pid):
            spared.append(pid)
        else:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
    for pid in spared:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGCONT)


def _group(pgid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                fields = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[2]) == pgid:  # the stat line's pgrp
                out.append(int(entry))
    return out


def _is_resource_tracker(pid: int) -> bool:
    try:
        return b"resource_tracker" in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False


def _kill_pids(pids: list[int]) -> None:
    """SIGKILL processes this test started, by pid; wait until they are gone."""
    for pid in pids:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, signal.SIGKILL)
    end = time.monotonic() + 10
    while time.monotonic() < end and any(_alive(p) for p in pids):
        time.sleep(0.02)


# ----------------------------------------------------------------------------------------------------------
# store states


def _lock_names(store: Path, pid: int) -> bool:
    try:
        return f'"pid": {pid}' in (store / ".lock").read_text()
    except OSError:
        return False


def _published_parts(store: Path) -> int:
    return sum(1 for p in store.glob("gen-*/parts/*/part.json") if not p.parent.name.startswith("."))


def _published_label_parts(store: Path) -> int:
    return sum(1 for _ in store.glob("gen-*/parts/*/zarr/labels/*/label.json"))


def _staging(store: Path) -> list[Path]:
    return [
        *store.glob(".staging-*"),
        *store.glob("gen-*/parts/.staging-*"),
        *store.glob("gen-*/tables/.staging-*"),
        *store.glob("gen-*/parts/*/.staging-*"),
    ]


def _convert_state(store: Path, n_parts: int) -> str:
    if (store / "manifest.json").is_file():
        return "committed"
    s = f"uncommitted, {_published_parts(store)}/{n_parts} parts published"
    n = len(_staging(store))
    return s + (f", {n} staging folder(s)" if n else "")


def _labels_state(store: Path, n_parts: int, sets_before: int) -> str:
    if len(Store(store).label_sets) > sets_before:
        return "committed"
    s = f"uncommitted, the set published in {_published_label_parts(store)}/{n_parts} parts"
    n = len(_staging(store))
    return s + (f", {n} staging folder(s)" if n else "")


def _no_staging_left(store: Path) -> None:
    left = [p for p in _staging(store) if p.parent.name != store.name]  # the main process's own folders
    assert not left, f"staging leftovers after a completed re-run: {left}"


# ----------------------------------------------------------------------------------------------------------
# kill, re-run, compare


def _run_and_kill(
    cmd: list[str], store: Path, published: Callable[[Path], int], anchor: int, delay: float, group: bool
) -> tuple[bool, list[int]]:
    """Start cmd; wait until the lock names it and ``published(store) >= anchor``; sleep ``delay``; SIGKILL
    it (its process group if ``group``, else the main process only).

    Returns (whether it was still running when killed, its descendants still alive after the kill).
    """
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while p.poll() is None and time.monotonic() < deadline:
            if _lock_names(store, p.pid) and (anchor == 0 or published(store) >= anchor):
                break
            time.sleep(0.003)
        time.sleep(delay)
        children = descendants(p.pid)
        running = p.poll() is None
        if running:
            if group:
                _kill_group(p.pid)
            else:
                os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=60)
        if running and p.returncode == 0:  # it finished between the poll and the signal
            running = False
        if running:
            assert p.returncode == -signal.SIGKILL
        else:
            assert p.returncode == 0, p.stderr.read().decode()
        return running, [c for c in children if _alive(c)]
    finally:
        if p.poll() is None:
            _kill_group(p.pid)
            p.wait()
        p.stderr.close()


def _crash_and_resume(
    what: str,
    make_store: Callable[[int], Path],
    args_for: Callable[[Path], list[str]],
    reference: dict,
    plan,
    published: Callable[[Path], int],
    state: Callable[[Path], str],
    group: bool,
) -> None:
    """For each (seed, anchor, (lo, hi)) of ``plan``: kill at uniform(lo, hi) s after the anchor, re-run to
    completion, and compare the store's content hash with ``reference``."""
    mismatches = []
    for k, (seed, anchor, (lo, hi)) in enumerate(plan):
        delay = random.Random(seed).uniform(lo, hi)
        store = make_store(seed)
        running, orphans = _run_and_kill(_cli(*args_for(store)), store, published, anchor, delay, group)
        left = state(store) if running else "finished before the kill"
        where = "the lock named it" if anchor == 0 else f"{anchor} part(s) were published"
        # re-run to completion in this process (the same CLI entry point): once with the killed run's 2
        # workers, else with 1 (the store must not depend on it; 1 is faster here: no worker start-up)
        rerun = args_for(store)
        workers = "2" if k == 1 else "1"
        rerun[rerun.index("--workers") + 1] = workers
        KILL_LOG.append((what, seed, f"+{delay:.2f} s after {where}", left, f"re-run with --workers {workers}"))
        try:
            rc = main(rerun)
        finally:
            _kill_pids(orphans)
        assert rc == 0, f"{what} seed {seed}: the re-run after a kill ({left}) failed"
        assert verify_store(store, deep=False) == []  # checksums; the arrays are all decoded just below
        _no_staging_left(store)
        got = store_digests(store)
        if got != reference:
            mismatches.append((seed, left, diff_digests(got, reference)))
        shutil.rmtree(store)
    rows = [r for r in KILL_LOG if r[0] == what]
    for r in rows:
        print(f"kill {r[0]} seed {r[1]} {r[2]}: {r[3]}; {r[4]}")
    mid = [r for r in rows if r[3].startswith("uncommitted")]
    print(f"{what}: {len(rows)} kills survived, {len(mid)} landed mid-run")
    assert not mismatches, f"{what}: stores differ from the uninterrupted run: {mismatches}"
    # every kill but the one anchored on the last part has whole parts still to make: it lands mid-run
    assert len(mid) >= len(rows) - 1, rows


def _main_only_kill_then_rerun(cmd_args: list[str], store: Path, n_workers: int) -> None:
    """Kill the main process (only) while its workers are busy, and re-run at once: it must not be refused
    (the lock is the main process's: "a crashed writer never leaves a stale lock behind", lock.py)."""
    p = subprocess.Popen(_cli(*cmd_args), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    orphans: list[int] = []
    try:
        deadline = time.monotonic() + 60
        while p.poll() is None and time.monotonic() < deadline:
            if _lock_names(store, p.pid) and len(descendants(p.pid)) >= n_workers:
                break
            time.sleep(0.005)
        time.sleep(0.3)  # the workers are busy with their first part (4 frames: > 0.7 s here)
        orphans = descendants(p.pid)
        assert p.poll() is None, "it finished before it could be killed"
        os.kill(p.pid, signal.SIGKILL)  # what `kill -9 PID` and the OOM killer do
        p.wait(timeout=30)
        survivors = [c for c in orphans if _alive(c)]
        rerun = list(cmd_args)
        rerun[rerun.index("--workers") + 1] = "1"
        rc = main(rerun)
        assert rc == 0, f"re-run refused: processes {survivors} of the killed run were alive and held the lock"
        assert verify_store(store) == []
        # the killed run's workers (and forkserver, resource tracker) exit by themselves, mid-task
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(_alive(c) for c in orphans):
            time.sleep(0.02)
        assert not [c for c in orphans if _alive(c)], f"processes of the killed run outlived it: {survivors}"
    finally:
        if p.poll() is None:
            _kill_group(p.pid)
            p.wait()
        _kill_pids(orphans)


# ----------------------------------------------------------------------------------------------------------
# KITTI


@pytest.fixture(scope="module")
def kitti_synth(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("crash") / "kitti"
    write_synthetic_kitti(root, KITTI_FRAMES, seed=7)  # in this process: faster than 2 spawned workers here
    return root


def _kitti_args(root: Path) -> Callable[[Path], list[str]]:
    return lambda store: ["convert", "kitti", str(root), str(store), "--workers", "2", "--no-progress"]


@pytest.fixture(scope="module")
def kitti_reference(kitti_synth, tmp_path_factory) -> tuple[Path, dict]:
    store = tmp_path_factory.mktemp("crash-ref") / "kitti"
    args = _kitti_args(kitti_synth)(store)
    args[args.index("--workers") + 1] = "1"  # uninterrupted, the same CLI entry point, 1 worker (faster here)
    assert main(args) == 0
    return store, store_digests(store)


@pytest.mark.parametrize("plan", plans(KITTI_PLAN))
def test_kitti_sigkill_then_rerun_gives_the_same_store(kitti_synth, kitti_reference, tmp_path, plan):
    _store, reference = kitti_reference
    assert int(reference["frames"]) == KITTI_FRAMES
    _crash_and_resume(
        "convert kitti",
        lambda seed: tmp_path / f"kitti-{seed}",
        _kitti_args(kitti_synth),
        reference,
        plan,
        _published_parts,
        lambda s: _convert_state(s, KITTI_PARTS),
        group=True,
    )


def test_kitti_sigkill_of_the_main_process_only_does_not_leave_the_store_locked(kitti_synth, tmp_path):
    store = tmp_path / "kitti-main-only"
    _main_only_kill_then_rerun(_kitti_args(kitti_synth)(store), store, n_workers=2)


# ----------------------------------------------------------------------------------------------------------
# occdata labels


@pytest.fixture(scope="module")
def labels_reference(kitti_reference, tmp_path_factory) -> tuple[Path, dict]:
    src, _ = kitti_reference
    store = tmp_path_factory.mktemp("crash-ref") / "kitti-labels"
    shutil.copytree(src, store, symlinks=True)
    assert main(["labels", str(store), *LABEL_OPTIONS, "--workers", "1", "--no-progress"]) == 0
    assert len(Store(store).label_sets) == 2
    return store, store_digests(store)


def _labels_args(store: Path) -> list[str]:
    return ["labels", str(store), *LABEL_OPTIONS, "--workers", "2", "--no-progress"]


@pytest.mark.parametrize("plan", plans(LABELS_PLAN))
def test_labels_sigkill_then_rerun_gives_the_same_store(kitti_reference, labels_reference, tmp_path, plan):
    src, _ = kitti_reference
    _store, reference = labels_reference

    def make(seed: int) -> Path:
        store = tmp_path / f"labels-{seed}"
        shutil.copytree(src, store, symlinks=True)
        return store

    _crash_and_resume(
        "labels",
        make,
        _labels_args,
        reference,
        plan,
        _published_label_parts,
        lambda s: _labels_state(s, KITTI_PARTS, sets_before=1),
        group=True,
    )


def test_labels_sigkill_of_the_main_process_only_does_not_leave_the_store_locked(kitti_reference, tmp_path):
    src, _ = kitti_reference
    store = tmp_path / "labels-main-only"
    shutil.copytree(src, store, symlinks=True)
    _main_only_kill_then_rerun(_labels_args(store), store, n_workers=2)


# ----------------------------------------------------------------------------------------------------------
# Waymo


@pytest.fixture(scope="module")
def waymo_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("crash") / "waymo"
    for folder, n_segments in WAYMO_SEGMENTS.items():
        (root / folder).mkdir(parents=True)
        for s in range(n_segments):
            seg = f"{1 if folder == 'training' else 2}00000000000000000{s}_000_000_020_000"
            frames = [
                ws.simulate_frame(top_width=240, side_shape=(12, 40), segment=seg, timestamp_micros=T0 + 100_000 * k)
                for k in range(WAYMO_FRAMES_PER_SEGMENT)
            ]
            ws.write_v1(root / folder / f"segment-{seg}_with_camera_labels.tfrecord", frames)
    return root


def _waymo_args(root: Path) -> Callable[[Path], list[str]]:
    return lambda store: ["convert", "waymo", str(root), str(store), "--workers", "2", "--no-progress", *WAYMO_OPTIONS]


@pytest.fixture(scope="module")
def waymo_reference(waymo_root, tmp_path_factory) -> tuple[Path, dict]:
    store = tmp_path_factory.mktemp("crash-ref") / "waymo"
    args = _waymo_args(waymo_root)(store)
    args[args.index("--workers") + 1] = "1"
    assert main(args) == 0
    return store, store_digests(store)


@pytest.mark.parametrize("plan", plans(WAYMO_PLAN))
def test_waymo_sigkill_then_rerun_gives_the_same_store(waymo_root, waymo_reference, tmp_path, plan):
    _store, reference = waymo_reference
    assert int(reference["frames"]) == WAYMO_PARTS * WAYMO_FRAMES_PER_SEGMENT
    _crash_and_resume(
        "convert waymo",
        lambda seed: tmp_path / f"waymo-{seed}",
        _waymo_args(waymo_root),
        reference,
        plan,
        _published_parts,
        lambda s: _convert_state(s, WAYMO_PARTS),
        group=False,
    )


# ----------------------------------------------------------------------------------------------------------
# Two writers


def test_second_conversion_into_the_same_store_is_refused_and_the_first_completes(
    kitti_synth, kitti_reference, tmp_path, capsys
):
    _ref, reference = kitti_reference
    store = tmp_path / "contended"
    args = _kitti_args(kitti_synth)(store)
    args[args.index("--workers") + 1] = "1"
    first = subprocess.Popen(_cli(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while first.poll() is None and time.monotonic() < deadline and not _lock_names(store, first.pid):
            time.sleep(0.003)
        assert first.poll() is None, "the first conversion ended before the second could start"
        capsys.readouterr()
        rc = main(args)  # the second writer, while the first holds the lock
        err = capsys.readouterr().err
        assert first.poll() is None, "the first conversion ended during the second's attempt: no contention"
        assert rc == 1
        assert f"{store} is being written by another process (pid {first.pid}" in err, err
        out, err1 = first.communicate(timeout=180)
    finally:
        if first.poll() is None:
            _kill_group(first.pid)
            first.wait()
    assert first.returncode == 0, err1.decode()
    assert verify_store(store) == []
    assert store_digests(store) == reference
