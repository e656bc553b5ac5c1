"""The ``occdata`` command: one subcommand a module, each with ``add_parser(subparsers)`` and ``run(args)``."""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from occdata import __version__
from occdata.errors import OccDataError

# subcommand name -> module under occdata.cli; imported lazily so that `occdata --help` stays fast
SUBCOMMANDS = ("convert", "labels", "info", "show", "eval", "export", "verify", "demo", "synth")

DESCRIPTION = """\
occdata: exact occupancy labels for monocular 3D detection (OccupancyM3D), from KITTI, Waymo and nuScenes.

  occdata demo OUT                      convert the shipped KITTI sample, load it, draw pictures
  occdata convert kitti KITTI_ROOT STORE
  occdata convert waymo WAYMO_ROOT STORE --one-third
  occdata convert nuscenes NUSCENES_ROOT STORE --version v1.0-trainval
  occdata info STORE                    what a store holds
  occdata show STORE FRAME OUT.png      one frame: boxes, depth overlay, bird's-eye view (--all-classes)
  occdata labels STORE --voxel-size 0.2 add a label set from the stored points
  occdata verify STORE                  check manifest, tables, arrays and checksums
  occdata eval STORE PREDICTIONS        score predictions (KITTI AP_R40, Waymo AP / APH, LET, nuScenes NDS)
  occdata export kitti STORE OUT        write a store as a KITTI object folder (image_2, calib, velodyne, label_2)
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="occdata", description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--version", action="version", version=f"occdata {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMANDS:
        module = importlib.import_module(f"occdata.cli.{name}")
        module.add_parser(sub)
        if hasattr(module, "run"):
            sub.choices[name].set_defaults(run=module.run)
    return parser


EXIT_BROKEN_PIPE = 141
"""The exit status when stdout's reader went away (``occdata info STORE | head``): 128 + SIGPIPE, what a
shell reports for any Unix tool stopped that way, so that ``set -o pipefail`` treats occdata as it treats
``cat``, and a command stopped before its work was done (a conversion whose output was closed) is never
reported as a success."""


def main(argv: list[str] | None = None) -> int:
    """Run the ``occdata`` command; returns its exit status.

    A reader that closes stdout early (``occdata info STORE | head``) ends the command quietly with
    :data:`EXIT_BROKEN_PIPE`, whatever was writing (a subcommand, ``--help``, a usage error).
    """
    try:
        try:
            return _run(argv)
        finally:
            sys.stdout.flush()  # a closed pipe is met here, not at interpreter exit
    except BrokenPipeError:
        if not _stdout_is_broken():
            raise  # another pipe (a worker's): a real error, with its traceback
        _silence_stdout()
        return EXIT_BROKEN_PIPE


def _run(argv: list[str] | None) -> int:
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
        print(f"occdata {args.command}: interrupted; finished work is kept, re-run to resume", file=sys.stderr)
        return 130


def _stdout_is_broken() -> bool:
    """Whether stdout is a pipe or socket whose reader has gone (poll says POLLERR); True if it cannot be
    told (no poll, no file descriptor): the recipe's assumption."""
    try:
        import select

        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & (select.POLLERR | select.POLLHUP) for _, events in poller.poll(0))
    except (AttributeError, OSError, ValueError):
        return True


def _silence_stdout() -> None:
    """Point stdout's file descriptor at /dev/null: Python flushes stdout again at exit, and that flush
    would print a second BrokenPipeError ("Exception ignored ...") on stderr."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (AttributeError, OSError, ValueError):  # no real file descriptor (an in-process capture)
        pass


if __name__ == "__main__":
    sys.exit(main())
