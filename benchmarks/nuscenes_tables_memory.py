"""The planner's peak memory for ``occdata convert nuscenes`` against the size of the database's JSON tables.

    python benchmarks/nuscenes_tables_memory.py [--scenes 85 340 850] [--samples 40]

``occdata synth nuscenes`` writes one simulated scene of ``--samples`` key frames (a real scene has ~40: 20 s),
whose tables are then cloned into a ``v1.0-trainval`` version folder of N scenes (each clone with its own tokens,
log and calibrated sensors, named as the official trainval scenes; the small tables shared), as the devkit's
files are laid out. For each N, a fresh process reads the folder as the converter's planner does
(``NuScenesTables`` + ``plan_scenes``: every table loaded, checked and indexed, one part per scene) and reports
its peak resident memory (VmHWM) beside the JSON's size. Only tables are read: no image or point file is
opened by the planner. The simulated scenes have no radar, so their sample_data tables hold ~60 % of a real
scene's records; the ratio to the JSON's size is what carries over.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import table  # noqa: E402

from occdata.converters.nuscenes.scene_splits import split_scenes  # noqa: E402
from occdata.formats.nuscenes_tables import TABLES  # noqa: E402
from occdata.synth.nuscenes import write_synthetic_nuscenes  # noqa: E402

SHARED = ("category", "attribute", "visibility", "sensor")  # one record per kind in the real database too

MEASURE = r"""
import json, sys, time
from occdata.converters.nuscenes.convert import plan_scenes
from occdata.formats.nuscenes_tables import NuScenesTables

def high_water_kib():  # this process's peak RSS (VmHWM: ru_maxrss would start at the parent's)
    line = next(x for x in open("/proc/self/status") if x.startswith("VmHWM:"))
    return int(line.split()[1])

before = high_water_kib()
t0 = time.perf_counter()
tables = NuScenesTables(sys.argv[1], "v1.0-trainval")
parts = plan_scenes(tables, None)
seconds = time.perf_counter() - t0
print(json.dumps({"parts": len(parts), "records": sum(len(r) for r in tables.records.values()),
                  "seconds": seconds, "peak_kib": high_water_kib(), "imports_kib": before}))
"""


def clone_tables(base: dict[str, list[dict]], names: list[str]) -> dict[str, list[dict]]:
    """The base scene's tables repeated once per name, each copy with its own tokens (shared tables kept)."""
    own = {rec["token"] for t, recs in base.items() if t not in SHARED for rec in recs}
    out: dict[str, list[dict]] = {t: list(base[t]) if t in SHARED else [] for t in TABLES}
    maps = base["map"]
    for k, name in enumerate(names):
        salt = (k * 2654435761) & 0xFFFFFFFF

        def moved(value, salt=salt):
            if isinstance(value, str) and value in own:
                return value[:24] + f"{int(value[24:], 16) ^ salt:08x}"
            if isinstance(value, list):
                return [moved(v) for v in value]
            return value

        for t in TABLES:
            if t in SHARED or t == "map":
                continue
            for rec in base[t]:
                copy = {key: moved(v) for key, v in rec.items()}
                if t == "scene":
                    copy["name"] = name
                out[t].append(copy)
    out["map"] = [{**m, "log_tokens": [rec["token"] for rec in out["log"]]} for m in maps[:1]]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, nargs="+", default=[85, 340, 850])
    ap.add_argument("--samples", type=int, default=40)
    args = ap.parse_args(argv)
    official = [n for pair in zip(split_scenes("train"), split_scenes("val") * 5, strict=False) for n in pair]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        synth = Path(tmp) / "one"
        t0 = time.perf_counter()
        write_synthetic_nuscenes(synth, ["scene-0061"], samples=args.samples, seed=0)
        print(f"one simulated scene of {args.samples} key frames in {time.perf_counter() - t0:.0f} s")
        base = {t: json.loads((synth / "v1.0-mini" / f"{t}.json").read_text()) for t in TABLES}
        names = list(dict.fromkeys(official))
        for n in args.scenes:
            root = Path(tmp) / f"db{n}"
            folder = root / "v1.0-trainval"
            folder.mkdir(parents=True)
            cloned = clone_tables(base, names[:n])
            size = 0
            for t, recs in cloned.items():
                text = json.dumps(recs, indent=0)  # the devkit's files: one field a line
                (folder / f"{t}.json").write_text(text)
                size += len(text)
            del cloned
            env = {**os.environ, "PYTHONPATH": str(REPO)}  # this checkout's occdata, whatever is installed
            got = json.loads(subprocess.run([sys.executable, "-c", MEASURE, str(root)], check=True, env=env,
                                            capture_output=True, text=True).stdout)  # fmt: skip
            peak = got["peak_kib"] * 1024
            rows.append([n, got["records"], f"{size / 2**20:.0f}", f"{peak / 2**20:.0f}",
                         f"{(peak - got['imports_kib'] * 1024) / size:.2f}", f"{got['seconds']:.1f}"])  # fmt: skip
            print(table(["scenes", "records", "JSON MiB", "peak MiB", "(peak - imports) / JSON", "s"], rows))
            for t in TABLES:
                (folder / f"{t}.json").unlink()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
