"""Benchmark of the evaluation: the KITTI and Waymo metrics on val-sized sets, by stage (issue 12's goals).

Run from anywhere::

    python benchmarks/eval.py kitti [ARGS]     # benchmarks/eval_kitti.py: 3,769 frames, goal 10 s on one core
    python benchmarks/eval.py waymo [ARGS]     # benchmarks/eval_waymo.py: 40,000 FRONT frames, goal 2 minutes
    python benchmarks/eval.py                  # both, with their defaults

The official Waymo op's time on the same input is printed by ``benchmarks/eval_waymo_reference.py``, run in a
separate venv that holds the official wheel (see its docstring).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import eval_kitti  # noqa: E402
import eval_waymo  # noqa: E402

SCRIPTS = {"kitti": eval_kitti.main, "waymo": eval_waymo.main}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    if argv and argv[0] in SCRIPTS:
        return int(SCRIPTS[argv[0]](argv[1:]) or 0)
    if argv:
        print(f"unknown benchmark {argv[0]!r}: kitti or waymo (see --help)", file=sys.stderr)
        return 2
    for name, run in SCRIPTS.items():
        print(f"== {name} ==")
        run([])
    return 0


if __name__ == "__main__":
    sys.exit(main())
