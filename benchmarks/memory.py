"""Memory of conversion and loading: does it stay bounded as the dataset grows, and flat across epochs?

1. **Conversion**: ``occdata convert kitti ROOT STORE --workers W`` (a subprocess, the real CLI) on synthetic
   KITTI roots of N1 and N2 frames (``occdata.synth.kitti.write_synthetic_kitti``, KITTI's formats and sizes:
   375 x 1242 PNG, ~120k points a scan). While it runs, every process of its tree is sampled from
   ``/proc/<pid>/status`` every 20 ms: the peak RSS (``VmHWM``) of the main process and of each worker, and
   the largest sum of the tree's RSS seen at one moment (pages shared between processes counted in each);
   (``ru_maxrss`` from ``os.wait4`` is NOT used: Linux keeps it across ``execve``, so the child starts with the
   RSS of this benchmark process at the fork, ~1.2 GB after simulating a Waymo frame). Bounded memory means the same
   figures for N1 and N2.
2. **Loading**: ``OccDataset`` (training split of the larger store, default fields, no augmentation) in a
   ``DataLoader`` with 2 persistent workers, batch 4, for 3 epochs: RSS of the main process and of each
   worker after every epoch. Flat means no growth from epoch to epoch.

Usage::

    /work/venv/bin/python benchmarks/memory.py                       # 100 and 600 frames, 2 workers, 3 epochs
    /work/venv/bin/python benchmarks/memory.py --frames 100 2000     # if the machine has the time
    /work/venv/bin/python benchmarks/memory.py --work /tmp/mem --keep   # keep (and reuse) roots and stores

On a 2-core machine the synthetic roots take ~0.12 s a frame to write (2 processes) and the conversion
~0.1 s a frame (10 frames/s with 2 workers): the default pair (100 vs 600) takes ~3 minutes, adding 2,000
frames ~8 more. Linux only (``/proc``). Prints the figures; asserts nothing.

Measured here (2 cores, shared with another job; the KITTI converter of the working tree at the time, parts
of 64 frames converted and written by the workers), ``--frames 100 600 2000``::

     frames  seconds frames/s  main VmHWM  worker VmHWM  tree RSS peak     store
        100     16.2     6.16      390 MB        443 MB        1228 MB     79 MB
        600     65.8     9.12      401 MB        617 MB        1584 MB    469 MB
       2000    201.2     9.94      418 MB        625 MB        1602 MB   1566 MB

    loading the 2000-frame store (667 train samples an epoch, 2 persistent workers, batch 4):
    epoch 1: main 406 MB, workers 450 / 450 MB; epoch 2: 406, 452 / 450; epoch 3: 406, 452 / 441 MB

Waymo (``--waymo-frames 10 199 --waymo-only``, one validation segment = one part, realistic simulated frames of
4.4 MB decoded each; 2026-12-13): the converting process peaks at 315 MB for 10 frames and 346 MB for 199,
since parts are written frame by frame (``PartBuilder``). Before that change the same conversion, run
in-process from the previous ``convert_segment`` (which kept the segment's records for one final write),
peaked at 360 MB and 1,193 MB.

Since parts are written frame by frame (2026-12-13), ``--frames 100 600``: main 216 / 227 MB, worker
319 / 341 MB (the table above is from before, when a worker held one part's records: 100 frames made parts of
~34 frames, hence its lower figure; from ~200 frames on the parts were full). The main
process grows by 28 MB from 100 to 2,000 frames (~15 KB a frame). About 185 MB of the main process is
torch, which the CLI imports for every command (``occdata/cli/demo.py`` and ``show.py`` import it at module
level and ``build_parser`` imports every subcommand).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # proc_tree
from proc_tree import descendants  # noqa: E402

MB = 1 << 20


# ----------------------------------------------------------------------------------------------------------
# /proc


def proc_status(pid: int) -> dict[str, int]:
    """VmRSS, VmHWM, VmSize of a process in bytes (empty if it is gone)."""
    out = {}
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return out
    for line in text.splitlines():
        key, _, rest = line.partition(":")
        if key in ("VmRSS", "VmHWM", "VmSize"):
            out[key] = int(rest.split()[0]) * 1024
    return out


def parent(pid: int) -> int:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return -1


def role(pid: int, main_pid: int) -> str:
    """main, worker, or a helper of multiprocessing (the forkserver's server, the resource tracker)."""
    if pid == main_pid:
        return "main"
    c = cmdline(pid)
    if "resource_tracker" in c:
        return "resource_tracker"
    if "forkserver" in c and parent(pid) == main_pid:
        return "forkserver"
    return "worker"


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


# ----------------------------------------------------------------------------------------------------------
# conversion


def synthetic_root(work: Path, frames: int) -> Path:
    """A synthetic KITTI root of ``frames`` frames under ``work`` (reused if it is there already)."""
    from occdata.synth.kitti import write_synthetic_kitti

    root = work / f"kitti-{frames}"
    meta = root / "synth.json"
    if meta.is_file() and json.loads(meta.read_text()).get("frames") == frames:
        return root
    shutil.rmtree(root, ignore_errors=True)
    t0 = time.perf_counter()
    write_synthetic_kitti(root, frames, seed=0, workers=2)
    print(f"  wrote a synthetic KITTI root of {frames} frames in {time.perf_counter() - t0:.0f} s", flush=True)
    return root


def waymo_root(work: Path, frames: int) -> Path:
    """A v1 Waymo root under ``work`` of ONE validation segment of ``frames`` frames (every frame is kept): one
    real-size frame of the realistic simulated scene (``benchmarks/convert_waymo.py``), repeated."""
    from convert_waymo import make_frame, write_root

    from occdata.synth.waymo import PRESETS

    root = work / f"waymo-{frames}"
    meta = root / "synth.json"
    if meta.is_file() and json.loads(meta.read_text()).get("frames") == frames:
        return root / "v1"
    shutil.rmtree(root, ignore_errors=True)
    write_root(root, make_frame(PRESETS["realistic"]), segments=0, frames=0, val_frames=frames, v2=False)
    meta.write_text(json.dumps({"frames": frames}))
    return root / "v1"


def measure_conversion(root: Path, store: Path, workers: int, interval: float = 0.02, dataset: str = "kitti") -> dict:
    """Run the CLI conversion; sample the RSS of its process tree until it exits."""
    shutil.rmtree(store, ignore_errors=True)
    cmd = [sys.executable, "-m", "occdata", "convert", dataset, str(root), str(store), "--workers", str(workers),
           "--no-progress"]  # fmt: skip
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    peaks: dict[int, int] = {}  # pid -> VmHWM (largest seen)
    roles: dict[int, str] = {}
    tree_peak = 0
    rusage = None
    while True:
        pid_done, status, ru = os.wait4(p.pid, os.WNOHANG)
        if pid_done:
            rusage = ru
            p.returncode = os.waitstatus_to_exitcode(status)
            break
        total = 0
        for pid in [p.pid, *descendants(p.pid)]:
            st = proc_status(pid)
            if not st:
                continue
            total += st.get("VmRSS", 0)
            peaks[pid] = max(peaks.get(pid, 0), st.get("VmHWM", 0))
            if pid not in roles:
                roles[pid] = role(pid, p.pid)
        tree_peak = max(tree_peak, total)
        time.sleep(interval)
    seconds = time.perf_counter() - t0
    out, err = p.communicate()
    if p.returncode != 0:
        raise SystemExit(f"conversion failed ({p.returncode}):\n{err.decode()}")
    workers_peaks = sorted((peaks[q] for q, r in roles.items() if r == "worker"), reverse=True)
    return {
        "seconds": seconds,
        "main_hwm": peaks.get(p.pid, 0),  # VmHWM is monotonic: the last sample holds the peak
        "main_ru_maxrss": rusage.ru_maxrss * 1024,
        "worker_hwm": workers_peaks[0] if workers_peaks else 0,
        "n_workers_seen": len(workers_peaks),
        "tree_peak": tree_peak,
        "store_bytes": sum(f.stat().st_size for f in store.rglob("*") if f.is_file() and not f.is_symlink()),
        "stdout": out.decode().strip(),
    }


def measure_waymo(work: Path, sizes: list[int], workers: int) -> None:
    """``occdata convert waymo`` of one segment of each size; prints the peaks."""
    rows = {}
    for n in sizes:
        root = waymo_root(work, n)
        print(f"conversion of one Waymo segment of {n} simulated frames, --workers {workers}", flush=True)
        rows[n] = measure_conversion(root, work / f"waymo-store-{n}", workers, dataset="waymo")
    print()
    print("Conversion (occdata convert waymo, subprocess, one segment = one part): peak RSS")
    print(f"{'frames':>7} {'seconds':>8} {'main VmHWM':>11} {'worker VmHWM':>13} {'tree RSS peak':>14} {'store':>9}")
    for n, r in rows.items():
        print(
            f"{n:>7} {r['seconds']:>8.1f} {r['main_hwm'] / MB:>8.0f} MB {r['worker_hwm'] / MB:>10.0f} MB "
            f"{r['tree_peak'] / MB:>11.0f} MB {r['store_bytes'] / MB:>6.0f} MB"
        )
    print()


# ----------------------------------------------------------------------------------------------------------
# loading


def measure_loader(store: Path, epochs: int, workers: int, batch_size: int) -> list[dict]:
    import torch
    from torch.utils.data import DataLoader

    from occdata.dataset import OccDataset

    torch.set_num_threads(1)
    ds = OccDataset(store, split="train")
    loader = DataLoader(
        ds, batch_size=batch_size, num_workers=workers, persistent_workers=True, collate_fn=OccDataset.collate
    )
    rows = []
    me = os.getpid()
    for epoch in range(epochs):
        t0 = time.perf_counter()
        n = 0
        worker_hwm: dict[int, int] = {}
        for k, batch in enumerate(loader):
            n += len(batch["index"])
            if k % 8 == 0:
                for pid in descendants(me):
                    worker_hwm[pid] = max(worker_hwm.get(pid, 0), proc_status(pid).get("VmHWM", 0))
        seconds = time.perf_counter() - t0
        kids = [pid for pid in descendants(me) if role(pid, me) == "worker"]
        rows.append(
            {
                "epoch": epoch + 1,
                "samples": n,
                "seconds": seconds,
                "main_rss": proc_status(me)["VmRSS"],
                "main_hwm": proc_status(me)["VmHWM"],
                "workers_rss": {pid: proc_status(pid).get("VmRSS", 0) for pid in kids},
                "workers_hwm": {pid: max(worker_hwm.get(pid, 0), proc_status(pid).get("VmHWM", 0)) for pid in kids},
            }
        )
        print(f"  epoch {epoch + 1}: {n} samples in {seconds:.1f} s", flush=True)
    del loader
    return rows


# ----------------------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, nargs="+", default=[100, 600], help="dataset sizes (default 100 600)")
    ap.add_argument("--workers", type=int, default=2, help="conversion workers (default 2)")
    ap.add_argument("--epochs", type=int, default=3, help="DataLoader epochs (default 3)")
    ap.add_argument("--loader-workers", type=int, default=2, help="DataLoader workers (default 2)")
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--work", type=Path, default=None, help="folder for the roots and stores (default: a temp dir)")
    ap.add_argument("--keep", action="store_true", help="keep the roots and stores")
    ap.add_argument(
        "--waymo-frames",
        type=int,
        nargs="*",
        default=[],
        metavar="N",
        help="also convert one Waymo segment of N simulated real-size frames for each N (e.g. 20 100): a segment "
        "is one part, written frame by frame, so a worker's peak should not grow with N",
    )
    ap.add_argument("--waymo-only", action="store_true", help="only the Waymo conversions")
    args = ap.parse_args(argv)
    if not Path("/proc/self/status").exists():
        raise SystemExit("needs Linux /proc")
    work = args.work or Path(tempfile.mkdtemp(prefix="occdata-memory-"))
    work.mkdir(parents=True, exist_ok=True)
    print(f"work folder: {work}")
    results = {}
    try:
        if args.waymo_frames:
            measure_waymo(work, args.waymo_frames, args.workers)
        if args.waymo_only:
            return 0
        for n in args.frames:
            print(f"conversion of {n} synthetic KITTI frames, --workers {args.workers}", flush=True)
            root = synthetic_root(work, n)
            results[n] = measure_conversion(root, work / f"store-{n}", args.workers)
            print(f"  {results[n]['stdout']}", flush=True)
        print()
        print("Conversion (occdata convert kitti, subprocess): peak RSS")
        print(f"{'frames':>7} {'seconds':>8} {'frames/s':>8} {'main VmHWM':>11} {'worker VmHWM':>13} "
              f"{'tree RSS peak':>14} {'store':>9}")  # fmt: skip
        for n, r in results.items():
            print(
                f"{n:>7} {r['seconds']:>8.1f} {n / r['seconds']:>8.2f} {r['main_hwm'] / MB:>8.0f} MB "
                f"{r['worker_hwm'] / MB:>10.0f} MB {r['tree_peak'] / MB:>11.0f} MB {r['store_bytes'] / MB:>6.0f} MB"
            )
        if len(results) >= 2:
            a, b = min(results), max(results)
            for key, what in (("main_hwm", "main process"), ("worker_hwm", "largest worker"), ("tree_peak", "tree")):
                print(
                    f"  {what}: {results[a][key] / MB:.0f} MB at {a} frames, {results[b][key] / MB:.0f} MB at {b} "
                    f"frames ({results[b][key] / max(results[a][key], 1):.2f}x for {b / a:.0f}x the frames)"
                )
        big = work / f"store-{max(args.frames)}"
        print()
        print(f"Loading: OccDataset(split='train') of the {max(args.frames)}-frame store, DataLoader "
              f"{args.loader_workers} persistent workers, batch {args.batch_size}, {args.epochs} epochs")  # fmt: skip
        rows = measure_loader(big, args.epochs, args.loader_workers, args.batch_size)
        pids = sorted({pid for r in rows for pid in r["workers_rss"]})
        head = f"{'epoch':>5} {'samples':>7} {'s':>6} {'main RSS':>9} " + " ".join(
            f"{'worker ' + str(k + 1) + ' RSS':>13}" for k in range(len(pids))
        )
        print(head)
        for r in rows:
            cells = " ".join(f"{r['workers_rss'].get(pid, 0) / MB:>10.0f} MB" for pid in pids)
            print(f"{r['epoch']:>5} {r['samples']:>7} {r['seconds']:>6.1f} {r['main_rss'] / MB:>6.0f} MB {cells}")
        first, last = rows[0], rows[-1]
        growth = [last["main_rss"] - first["main_rss"]] + [
            last["workers_rss"].get(pid, 0) - first["workers_rss"].get(pid, 0) for pid in pids
        ]
        print(
            f"  RSS change from epoch 1 to epoch {last['epoch']}: main {growth[0] / MB:+.1f} MB, workers "
            + ", ".join(f"{g / MB:+.1f} MB" for g in growth[1:])
        )
        print(
            "  peak RSS (VmHWM) after the last epoch: main "
            f"{last['main_hwm'] / MB:.0f} MB, workers "
            + ", ".join(f"{last['workers_hwm'].get(pid, 0) / MB:.0f} MB" for pid in pids)
        )
    finally:
        if not args.keep and args.work is None:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
