"""The ``occdata`` command: one subcommand a module, each with ``add_parser(subparsers)`` and ``run(args)``."""

from __future__ import annotations

import argparse
import importlib
import sys

from occdata import __version__
from occdata.errors import OccDataError

# subcommand name -> module under occdata.cli; imported lazily so that `occdata --help` stays fast
SUBCOMMANDS = ("convert", "labels", "info", "show", "verify", "demo", "synth")

DESCRIPTION = """\
occdata: exact occupancy labels for monocular 3D detection (OccupancyM3D), from KITTI and Waymo.

  occdata demo OUT                      convert the shipped KITTI sample, load it, draw pictures
  occdata convert kitti KITTI_ROOT STORE
  occdata convert waymo WAYMO_ROOT STORE --one-third
  occdata info STORE                    what a store holds
  occdata show STORE FRAME OUT.png      image with boxes, depth-index overlay, bird's-eye voxel view
  occdata labels STORE --voxel-size 0.2 add a label set from the stored points
  occdata verify STORE                  check manifest, tables, arrays and checksums
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="occdata", description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--version", action="version", version=f"occdata {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMANDS:
        try:
            module = importlib.import_module(f"occdata.cli.{name}")
        except ModuleNotFoundError as e:  # a subcommand not built yet must not break the others
            if e.name != f"occdata.cli.{name}":
                raise
            continue
        module.add_parser(sub)
        if hasattr(module, "run"):
            sub.choices[name].set_defaults(run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None) or not hasattr(args, "run"):
        parser.print_help()
        return 2
    try:
        return int(args.run(args) or 0)
    except OccDataError as e:
        print(f"occdata {args.command}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(
            f"occdata {args.command}: interrupted; finished work is kept, re-run to resume", file=sys.stderr
        )
        return 130


if __name__ == "__main__":
    sys.exit(main())
