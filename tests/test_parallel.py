"""The converters' task runner, :func:`occdata.pipeline.tasks.run_tasks`, on its own.

- Results: every job's result comes back with its index, in job order with ``ordered=True``; the same
  results serially and with 2 worker processes; the bar moves per item in both.
- A task's exception is raised in the caller with its type and message, serially and from a worker.
- Workers do not inherit the caller's open files: a task lists ``/proc/self/fd`` while the caller holds a
  store's writer lock, and the lock file is not among them (a control run in a ``fork`` child shows that
  the listing would see it).
- Workers die with the caller: the caller, in a subprocess holding a store's lock, is SIGKILLed while its 2
  workers sleep in their tasks; the workers are gone within seconds and the lock is free at once.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from occdata.errors import StoreError
from occdata.pipeline.tasks import run_tasks
from occdata.store.lock import StoreLock

HERE = Path(__file__).resolve().parent


def _square(x: int, progress=None) -> dict:
    for _ in range(x):
        if progress is not None:
            progress(1)
    time.sleep(0.01 * (5 - x))  # the first jobs finish last
    return {"x": x, "square": x * x, "pid": os.getpid()}


def _fail_on_3(x: int, progress=None) -> int:
    if x == 3:
        raise ValueError(f"task {x} could not read its input")
    return x


def _open_files(job=None, progress=None) -> list[str]:
    out = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            out.append(os.readlink(f"/proc/self/fd/{fd}"))
        except OSError:
            pass
    return out


def _sleep_and_record(job: tuple[str, int], progress=None) -> int:
    folder, k = job
    Path(folder, f"worker-{k}.pid").write_text(str(os.getpid()))
    time.sleep(60)
    return k


class _Bar:
    def __init__(self):
        self.n = 0

    def update(self, n: int = 1) -> None:
        self.n += n


JOBS = list(range(5))


@pytest.mark.parametrize("workers", [1, 2])
def test_results_come_back_with_their_index(workers):
    bar = _Bar()
    got = list(run_tasks(_square, JOBS, workers=workers, bar=bar, ordered=True))
    assert [i for i, _ in got] == [0, 1, 2, 3, 4]
    assert [(r["x"], r["square"]) for _, r in got] == [(x, x * x) for x in range(5)]
    assert bar.n == sum(range(5))  # per item, from the workers too (through the queue)
    pids = {r["pid"] for _, r in got}
    assert (pids == {os.getpid()}) == (workers == 1)
    unordered = list(run_tasks(_square, JOBS, workers=workers))
    assert sorted(i for i, _ in unordered) == [0, 1, 2, 3, 4]
    assert all(r["x"] == JOBS[i] for i, r in unordered)


def test_one_and_two_workers_give_the_same_results():
    def strip(results):
        return sorted((i, r["x"], r["square"]) for i, r in results)

    assert strip(run_tasks(_square, JOBS, workers=1)) == strip(run_tasks(_square, JOBS, workers=2, ordered=True))


@pytest.mark.parametrize("workers", [1, 2])
def test_a_task_exception_is_raised_with_its_message(workers):
    results = run_tasks(_fail_on_3, list(range(6)), workers=workers, ordered=True)
    seen = []
    try:
        with pytest.raises(ValueError, match="task 3 could not read its input"):
            for _, r in results:
                seen.append(r)
    finally:
        results.close()
    assert seen == [0, 1, 2][: len(seen)]


def test_workers_do_not_inherit_the_store_lock(tmp_path):
    lock_path = os.fspath(tmp_path / ".lock")
    with StoreLock(tmp_path):
        with pytest.raises(StoreError, match="being written by another process"):
            StoreLock(tmp_path).acquire()  # it is held
        here = _open_files()
        assert lock_path in here  # the caller holds it open
        listings = [r for _, r in run_tasks(_open_files, [None, None], workers=2)]
        assert len(listings) == 2
        for files in listings:
            assert files and lock_path not in files, files
        # the control: a forked child does see the caller's lock file, so the check above can fail
        ctx = multiprocessing.get_context("fork")
        with ctx.Pool(1) as pool:
            assert lock_path in pool.apply(_open_files)


def test_workers_die_with_the_main_process_and_the_lock_is_free(tmp_path):
    store = tmp_path / "store"
    store.mkdir()
    script = textwrap.dedent(
        f"""
        import sys
        sys.path.insert(0, {os.fspath(HERE)!r})
        from test_parallel import _sleep_and_record
        from occdata.pipeline.tasks import run_tasks
        from occdata.store.lock import StoreLock

        if __name__ == "__main__":
            with StoreLock({os.fspath(store)!r}):
                for _ in run_tasks(_sleep_and_record, [({os.fspath(tmp_path)!r}, k) for k in range(2)], workers=2):
                    pass
        """
    )
    (tmp_path / "main.py").write_text(script)
    log = open(tmp_path / "stderr.txt", "wb")  # closed in the finally below
    # (the killed process's resource tracker reports its semaphores as leaked there: expected)
    p = subprocess.Popen([sys.executable, os.fspath(tmp_path / "main.py")], stderr=log, start_new_session=True)
    pids: list[int] = []
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(pids) < 2:
            assert p.poll() is None, f"the main process ended early: {(tmp_path / 'stderr.txt').read_text()}"
            pids = [int(f.read_text()) for f in tmp_path.glob("worker-*.pid") if f.read_text()]
            time.sleep(0.02)
        assert len(pids) == 2, "the workers never started their tasks"
        with pytest.raises(StoreError, match="being written by another process"):
            StoreLock(store).acquire()
        os.kill(p.pid, signal.SIGKILL)  # the main process only, as the OOM killer does
        p.wait(timeout=10)
        StoreLock(store).acquire().release()  # free at once: the workers never held it
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(_alive(pid) for pid in pids):
            time.sleep(0.02)
        assert not [pid for pid in pids if _alive(pid)], "workers outlived the main process (in a 60 s sleep)"
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        for pid in pids:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
        log.close()


def _alive(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    return "State:\tZ" not in status
