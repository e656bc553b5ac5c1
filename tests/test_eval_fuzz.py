"""Fuzzing the prediction readers of ``occdata eval`` with seeded mutations of real prediction files.

Readers: a KITTI prediction folder (``<frame_id>.txt``, label_2's columns and the score: the real ground truth of
the shipped KITTI sample given back as predictions) and a Waymo ``metrics_pb2.Objects`` file (the ground truth of a
simulated store written with ``Evaluator.write_waymo_objects``).

Mutations, drawn from a seeded generator, an equal share each: bit flips, truncations, insertions of random bytes,
deletions of a slice, and binary junk in place of the file.

Property, per input, through the CLI entry ``occdata.cli.main.main``: it evaluates (exit 0), or it is refused with
exit 1 and one line on stderr, the project's own error (``occdata eval: error: ...``) naming the mutated file (and,
for KITTI, its line); never another exception (``main`` lets those through: they fail the test with their
traceback, which is what a user would have met).

The default run fuzzes :data:`INPUTS` inputs of each reader; the slow one (``-m slow``) ten times as many.
"""

from __future__ import annotations

import shutil
import traceback
from pathlib import Path

import numpy as np
import pytest
from simulated_stores import simulated_waymo_store

from occdata.cli.main import main
from occdata.converters.kitti.convert import convert_kitti
from occdata.eval.evaluator import Evaluator

SEED = 20250611
INPUTS = 60
"""Inputs of each reader in the default run."""
MUTATIONS = ("flip", "truncate", "insert", "delete", "junk")


def mutate(data: bytes, kind: str, rng: np.random.Generator) -> bytes:
    """One mutation of ``data`` (see the module docstring)."""
    b = bytearray(data)
    if kind == "junk" or not b:
        return rng.bytes(int(rng.integers(1, 513)))
    i = int(rng.integers(len(b)))
    if kind == "flip":
        for _ in range(int(rng.integers(1, 5))):
            b[int(rng.integers(len(b)))] ^= 1 << int(rng.integers(8))
    elif kind == "truncate":
        del b[i:]
    elif kind == "insert":
        b[i:i] = rng.bytes(int(rng.integers(1, 65)))
    elif kind == "delete":
        del b[i : i + int(rng.integers(1, 65))]
    else:
        raise ValueError(f"unknown mutation {kind!r}")
    return bytes(b)


def _run(argv: list[str], capsys) -> tuple[int, str]:
    code = main(argv)
    return code, capsys.readouterr().err


def _fuzz(n: int, seed: int, evaluate_one) -> dict[str, int]:
    """Run ``evaluate_one(kind, rng)`` n times; every problem is collected, then reported together."""
    rng = np.random.default_rng(seed)
    problems: list[str] = []
    outcome = {"evaluated": 0, "refused": 0}
    for k in range(n):
        kind = MUTATIONS[k % len(MUTATIONS)]
        try:
            problem = evaluate_one(kind, rng, outcome)
        except Exception:  # what main let through: a traceback the user would have seen
            problem = traceback.format_exc(limit=-3)
        if problem:
            problems.append(f"input {k} ({kind}): {problem}")
    assert not problems, "\n".join(problems)
    return outcome


# --- KITTI ---------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def kitti_case(kitti_root, tmp_path_factory) -> tuple[Path, Path]:
    """A store of the shipped real KITTI sample and its val ground truth written as a prediction folder."""
    base = tmp_path_factory.mktemp("eval_fuzz_kitti")
    convert_kitti(kitti_root, base / "store", workers=1, progress=False)
    ev = Evaluator(base / "store", split="val")
    for frame_id, gt in zip(ev.frame_ids, ev.ground_truth(), strict=True):
        keep = gt["names"] != "DontCare"
        scores = np.linspace(0.9, 0.1, keep.sum())
        ev.add(frame_id, gt["boxes_3d"][keep], scores, gt["names"][keep], gt["boxes_2d"][keep])
    ev.write_kitti_folder(base / "pred")
    return base / "store", base / "pred"


def _kitti_fuzz(kitti_case, tmp_path, capsys, n: int, seed: int) -> dict[str, int]:
    store, pred = kitti_case
    files = sorted(p.name for p in pred.iterdir())
    assert _run(["eval", str(store), str(pred)], capsys)[0] == 0  # the unmutated folder evaluates

    def one(kind, rng, outcome):
        folder = tmp_path / "pred"
        shutil.rmtree(folder, ignore_errors=True)
        shutil.copytree(pred, folder)
        target = folder / files[int(rng.integers(len(files)))]
        target.write_bytes(mutate(target.read_bytes(), kind, rng))
        return _judge(
            *_run(["eval", str(store), str(folder)], capsys), f"occdata eval: error: {target}, line ", outcome
        )

    return _fuzz(n, seed, one)


def _judge(code: int, err: str, message_start: str, outcome: dict[str, int]) -> str | None:
    """Count one run of ``occdata eval``: evaluated (exit 0), or refused with exit 1 and one line of stderr that
    starts with ``message_start`` (the file, and the line for KITTI); anything else is returned as a problem."""
    if code == 0:
        outcome["evaluated"] += 1
        return None
    outcome["refused"] += 1
    lines = err.strip().splitlines()
    if code != 1 or len(lines) != 1 or not lines[0].startswith(message_start):
        return f"exit {code}, stderr {err!r}"
    return None


def test_fuzzed_kitti_prediction_folders_evaluate_or_are_refused_by_file_and_line(kitti_case, tmp_path, capsys):
    outcome = _kitti_fuzz(kitti_case, tmp_path, capsys, INPUTS, SEED)
    assert outcome["refused"] > 0 and outcome["evaluated"] > 0, outcome  # both ends are met: a real fuzz


@pytest.mark.slow
def test_fuzzed_kitti_prediction_folders_many(kitti_case, tmp_path, capsys):
    _kitti_fuzz(kitti_case, tmp_path, capsys, 10 * INPUTS, SEED + 1)


# --- Waymo ---------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def waymo_case(tmp_path_factory) -> tuple[Path, Path]:
    """A simulated Waymo store (no real range image exists here) and its ground truth as an Objects file."""
    from occdata import OccDataset

    base = tmp_path_factory.mktemp("eval_fuzz_waymo")
    ds = OccDataset(simulated_waymo_store(base, frames=2), "val")
    ev = Evaluator(ds)
    for i in range(len(ds)):
        s = ds[(0, i)]
        ev.add(s["frame_id"], s["boxes_3d"], np.linspace(0.9, 0.1, len(s["labels"])), s["labels"])
    ev.write_waymo_objects(base / "pred.bin")
    return base / "store", base / "pred.bin"


def _waymo_fuzz(waymo_case, tmp_path, capsys, n: int, seed: int) -> dict[str, int]:
    store, pred = waymo_case
    assert _run(["eval", str(store), str(pred)], capsys)[0] == 0
    seed_bytes = pred.read_bytes()

    def one(kind, rng, outcome):
        target = tmp_path / "pred.bin"
        target.write_bytes(mutate(seed_bytes, kind, rng))
        return _judge(*_run(["eval", str(store), str(target)], capsys), f"occdata eval: error: {target}: ", outcome)

    return _fuzz(n, seed, one)


def test_fuzzed_waymo_objects_files_evaluate_or_are_refused_by_file(waymo_case, tmp_path, capsys):
    outcome = _waymo_fuzz(waymo_case, tmp_path, capsys, INPUTS, SEED)
    assert outcome["refused"] > 0 and outcome["evaluated"] > 0, outcome


@pytest.mark.slow
def test_fuzzed_waymo_objects_files_many(waymo_case, tmp_path, capsys):
    _waymo_fuzz(waymo_case, tmp_path, capsys, 10 * INPUTS, SEED + 1)
