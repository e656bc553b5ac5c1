"""``occdata verify STORE``: find anything wrong with a store."""

from __future__ import annotations

import argparse
import sys

from occdata.progress import progress_bar
from occdata.store import Store
from occdata.store.verify import verify_store


def add_parser(sub) -> None:
    p = sub.add_parser(
        "verify",
        help="check a store: manifest, schema version, tables against arrays, checksums",
        description="Check the manifest and schema version, the sha256 of every table and array file, the "
        "tables against each other, and (unless --quick) decode every array of every frame and check its "
        "shape and dtype. Prints what is wrong and exits 1, or exits 0 if all is well.",
    )
    p.add_argument("store", metavar="STORE")
    p.add_argument("--quick", action="store_true", help="checksums and tables only; do not decode the arrays")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    total = 0
    if not args.quick:
        try:
            total = len(Store(args.store))
        except Exception:  # verify_store reports why it cannot be opened
            total = 0
    with progress_bar(total=total, unit="frame", desc="verify", enabled=not (args.no_progress or args.quick)) as bar:
        problems = verify_store(args.store, deep=not args.quick, progress=bar.update)
    if problems:
        for p in problems:
            print(p, file=sys.stderr)
        print(f"{args.store}: {len(problems)} problem(s) found", file=sys.stderr)
        return 1
    print(f"{args.store}: verified, no problem found")
    return 0
