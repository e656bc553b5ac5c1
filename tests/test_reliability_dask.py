"""A dask.distributed Waymo conversion survives a worker killed in the middle of a task.

The tests share a ``LocalCluster`` of 2 worker processes (1 thread each, under nannies) and run
``occdata convert waymo ROOT STORE --dask ADDRESS`` (the CLI's ``main``, in this process) on 3 simulated v1
segments of 2 frames (one part each). The first attempt of one segment is held, on whichever worker runs it,
right after it has written its whole scratch part and before the task returns: the worker's
``occdata.store.parts.PartBuilder.finish`` is wrapped (through ``client.run``) to create a marker file with
its pid and wait. The test SIGKILLs that worker process as soon as the marker appears, so the kill lands
mid-task, with a complete part on disk that nobody may adopt. Dask reschedules the task (a worker death is
not a task error) on the other worker or on the one its nanny restarts.

Checked: the conversion exits 0; the segment's published part was written by another process than the
killed one (the retry's, not the orphan); no scratch folder is left; verify finds nothing; the store's
content hash (:mod:`store_hash`) equals a serial ``--workers 1`` run's; the nanny brought the cluster back
to 2 workers, without the killed pid. And with the scheduler allowing no worker death per task (its
``allowed_failures``, which ``distributed.scheduler.allowed-failures`` sets when a scheduler starts, set to 0 on
the running scheduler for that test) the same kill fails the conversion with a sentence naming the task (exit
1, no traceback, nothing committed), and the next run completes with the same store.
"""

from __future__ import annotations

import json
import os
import re
import signal
import threading
import time
from pathlib import Path

import distributed
import pytest
from store_hash import diff_digests, store_digests

from occdata.cli.main import main
from occdata.store.verify import verify_store
from occdata.synth import waymo as ws

SEGMENTS = 3
FRAMES_PER_SEGMENT = 2
OPTIONS = ["--voxel-size", "0.4", "--image-scale", "0.25"]
T0 = 1_553_735_853_462_203
HOLD_S = 60.0  # how long the held attempt waits for its kill (it never gets that far)


def _segment(s: int) -> str:
    return f"100000000000000000{s}_000_000_020_000"


VICTIM = f"train-{_segment(1)}"


@pytest.fixture(scope="module")
def waymo_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("dask") / "waymo"
    (root / "training").mkdir(parents=True)
    for s in range(SEGMENTS):
        seg = _segment(s)
        frames = [
            ws.simulate_frame(top_width=240, side_shape=(12, 40), segment=seg, timestamp_micros=T0 + 100_000 * k)
            for k in range(FRAMES_PER_SEGMENT)
        ]
        ws.write_v1(root / "training" / f"segment-{seg}_with_camera_labels.tfrecord", frames)
    return root


@pytest.fixture(scope="module")
def reference(waymo_root, tmp_path_factory) -> dict:
    store = tmp_path_factory.mktemp("dask-ref") / "serial"
    assert main(["convert", "waymo", str(waymo_root), str(store), "--workers", "1", "--no-progress", *OPTIONS]) == 0
    return store_digests(store)


@pytest.fixture(scope="module")
def local_cluster():
    """(cluster, client): 2 worker processes of 1 thread each, under nannies, for the tests of this module (each
    waits for its 2 workers first: a worker a test killed is restarted by its nanny)."""
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=50
    )
    client = distributed.Client(cluster)
    try:
        yield cluster, client
    finally:
        client.close()
        cluster.close()


def _set_allowed_failures(dask_scheduler, n: int) -> int:
    """Run on the scheduler (client.run_on_scheduler): set how many worker deaths a task survives; returns the
    previous value."""
    old = dask_scheduler.allowed_failures  # an AttributeError here, if distributed renames it, fails the test
    dask_scheduler.allowed_failures = n
    return old


def _hold_first_attempt(part: str, marker: str, hold_s: float) -> int:
    """Run in each dask worker (client.run): wrap PartBuilder.finish so that the first attempt at ``part``, in
    whichever worker, writes its files, then records its pid in ``marker`` and waits ``hold_s``."""
    from occdata.store.parts import PartBuilder

    real = getattr(PartBuilder.finish, "__wrapped__", PartBuilder.finish)

    def finish(self, *args, **kwargs):
        info = real(self, *args, **kwargs)
        if self.part_name == part:
            try:
                fd = os.open(marker, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:  # a later attempt: not held
                return info
            os.write(fd, json.dumps({"pid": os.getpid(), "scratch": os.fspath(self.folder)}).encode())
            os.close(fd)
            time.sleep(hold_s)
        return info

    finish.__wrapped__ = real
    PartBuilder.finish = finish
    return os.getpid()


def _scratch_left(store: Path) -> list[Path]:
    return [*store.glob(".staging-*"), *store.glob("gen-*/parts/.staging-*"), *store.glob("gen-*/parts/*/.staging-*")]


def _convert_killing_the_held_attempt(waymo_root: Path, store: Path, marker: Path, client, address: str):
    """Run the conversion on the cluster at ``address``; SIGKILL the worker of the held attempt as soon as it
    is held. Returns (exit status, seconds, what was killed, the workers' pids before)."""
    killed: dict = {}
    pids = client.run(_hold_first_attempt, VICTIM, os.fspath(marker), HOLD_S)
    assert len(set(pids.values())) == 2, pids
    done = threading.Event()

    def killer() -> None:
        while not done.is_set():
            try:
                held = json.loads(marker.read_text())
            except (OSError, ValueError):  # not there yet, or being written
                time.sleep(0.005)
                continue
            killed.update(held, scratch_at_kill=Path(held["scratch"]).is_dir())
            if held["pid"] in pids.values():  # one of this cluster's workers, started by this test
                os.kill(held["pid"], signal.SIGKILL)
            return

    watcher = threading.Thread(target=killer, daemon=True)
    watcher.start()
    t0 = time.monotonic()
    try:
        rc = main(["convert", "waymo", str(waymo_root), str(store), "--dask", address, "--no-progress", *OPTIONS])
    finally:
        done.set()
        watcher.join(timeout=5)
    seconds = time.monotonic() - t0
    assert killed, "the held attempt never ran: no worker was killed"
    assert killed["pid"] in pids.values(), (killed, pids)
    assert seconds < HOLD_S, "the held attempt was not killed: the conversion waited for it"
    assert killed["scratch_at_kill"], "the killed attempt had not written its scratch part"
    return rc, seconds, killed, pids


@pytest.mark.slow  # the exhaustive tier: worker kills (test_convert_waymo runs dask by default)
def test_a_worker_killed_mid_task_gives_the_same_store(waymo_root, reference, local_cluster, tmp_path):
    store = tmp_path / "dask"
    cluster, client = local_cluster
    client.wait_for_workers(2, timeout=30)
    rc, seconds, killed, _ = _convert_killing_the_held_attempt(
        waymo_root, store, tmp_path / "held.json", client, cluster.scheduler_address
    )
    assert rc == 0
    # the published part is the retry's, written by another process than the killed one
    part_json = next(store.glob(f"gen-*/parts/{VICTIM}/part.json"))
    writer_pid = json.loads(part_json.read_text())["created"]["pid"]
    assert writer_pid != killed["pid"], "the killed attempt's part was adopted"
    assert not Path(killed["scratch"]).exists(), "the killed attempt's scratch part was left behind"
    assert not _scratch_left(store), _scratch_left(store)
    assert verify_store(store) == []
    got = store_digests(store)
    assert got == reference, diff_digests(got, reference)
    # the nanny restarted the killed worker: 2 workers again, the killed one not among them
    client.wait_for_workers(2, timeout=30)
    now = client.run(os.getpid)
    assert len(now) == 2 and killed["pid"] not in now.values(), (now, killed)
    print(
        f"dask: worker pid {killed['pid']} SIGKILLed mid-task ({VICTIM}, its scratch part written), the task "
        f"re-run by pid {writer_pid}; conversion {seconds:.1f} s, store equal to the serial run's"
    )


@pytest.mark.slow  # the exhaustive tier: worker kills (test_convert_waymo runs dask by default)
def test_a_task_that_kills_every_worker_allowed_fails_clearly_and_the_rerun_completes(
    waymo_root, reference, local_cluster, tmp_path, capsys
):
    """With the scheduler allowing no worker death per task, the same kill fails the conversion: exit 1, a
    sentence naming the segment's task (no traceback), nothing committed; the next run completes."""
    store = tmp_path / "dask"
    cluster, client = local_cluster
    client.wait_for_workers(2, timeout=30)
    old = client.run_on_scheduler(_set_allowed_failures, n=0)
    try:
        capsys.readouterr()
        rc, _, killed, _ = _convert_killing_the_held_attempt(
            waymo_root, store, tmp_path / "held.json", client, cluster.scheduler_address
        )
        err = capsys.readouterr().err
        assert rc == 1, err
        # the held segment's task, or one the scheduler had queued on the same worker (it died with it too)
        assert re.search(
            r"dask: every worker that ran task occdata-waymo-train-\d{19}_000_000_020_000-\S+ died", err
        ), err
        assert "Traceback" not in err
        assert not (store / "manifest.json").exists()  # nothing committed
        client.wait_for_workers(2, timeout=30)
        assert main(["convert", "waymo", str(waymo_root), str(store), "--dask", cluster.scheduler_address,
                     "--no-progress", *OPTIONS]) == 0  # fmt: skip
        assert not _scratch_left(store) and verify_store(store) == []
        got = store_digests(store)
        assert got == reference, diff_digests(got, reference)
    finally:
        client.run_on_scheduler(_set_allowed_failures, n=old)
