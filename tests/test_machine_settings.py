"""A conversion writes the same bytes whatever the BLAS kernel, numpy's SIMD dispatch and numba's CPU target.

The same inputs are converted in subprocesses under each machine setting of :data:`SETTINGS` (what processors
choose by themselves: OpenBLAS's kernels by ``OPENBLAS_CORETYPE``, numpy's SIMD loops by
``NPY_DISABLE_CPU_FEATURES``, numba's code by ``NUMBA_CPU_NAME``; and numpy's transcendental functions one
ULP off, :mod:`numpy_ulp_off`, the dispatch this machine cannot select), and every file of each store is
compared with the store converted with none of them: byte for byte, but for who and when (the ``created`` /
``committed`` records of the manifest and the parts, and the checksums of the files that hold them).

Inputs: the real KITTI frames of ../shared/data (training and testing), and a Waymo v1 folder of one simulated
segment whose five cameras are rolling shutters of a moving, turning vehicle (the FRONT and FRONT_LEFT
calibrations of the simulator, the other three the real frame's) beside the real v1 frame (five cameras, real
readout timing, 75 laser labels), converted with ``--cameras all``.

The default run checks the strongest combined setting (every kernel changed at once); ``pytest -m slow``
checks each setting on its own, and the golden record (tests/test_store_golden.py) under each.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from occdata.formats import waymo_protos as schema
from occdata.formats.tfrecord import iter_records_with_spans
from occdata.synth import waymo as ws

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
T0 = 1_553_735_853_462_203
SEGMENT = "9200000000000000001_000_000_020_000"
REAL_SEGMENT = "1024360143612057520_3580_000_3600_000"
NO_AVX512 = "X86_V4 AVX512_ICL AVX512_SPR"
NO_AVX2 = "X86_V3 " + NO_AVX512
SETTING_KEYS = ("OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES", "NUMBA_CPU_NAME", "OCCDATA_TEST_ULP_OFF")

SETTINGS: dict[str, dict[str, str]] = {
    "openblas-haswell": {"OPENBLAS_CORETYPE": "Haswell"},
    "openblas-skylakex": {"OPENBLAS_CORETYPE": "SkylakeX"},
    "openblas-sandybridge": {"OPENBLAS_CORETYPE": "Sandybridge"},
    "openblas-prescott": {"OPENBLAS_CORETYPE": "Prescott"},
    "numpy-no-avx512": {"NPY_DISABLE_CPU_FEATURES": NO_AVX512},
    "numpy-no-avx2": {"NPY_DISABLE_CPU_FEATURES": NO_AVX2},
    "numba-generic": {"NUMBA_CPU_NAME": "generic"},
    "numpy-ulp-off": {"OCCDATA_TEST_ULP_OFF": "1"},
}
"""Each machine setting on its own (``OCCDATA_TEST_ULP_OFF``: run through :mod:`numpy_ulp_off`)."""

COMBINED = {
    "OPENBLAS_CORETYPE": "Prescott",
    "NPY_DISABLE_CPU_FEATURES": NO_AVX2,
    "NUMBA_CPU_NAME": "generic",
    "OCCDATA_TEST_ULP_OFF": "1",
}
"""Every kernel changed at once: the oldest OpenBLAS kernels, numpy's baseline loops, numba's generic target,
numpy's transcendental functions off by one ULP."""

WHO_AND_WHEN = ("created", "committed", "manifest_sha256")
"""Manifest and part.json entries that record the writing process (argv with the store's path, pid, host,
time) and the manifest's own checksum."""


def _env(setting: dict[str, str]) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in SETTING_KEYS}
    env.update(setting)
    return env


def _occdata(args: list[str], setting: dict[str, str]) -> None:
    """Run ``occdata ARGS`` in a fresh interpreter under ``setting``; fail with its output if it fails."""
    runner = [str(TESTS / "numpy_ulp_off.py")] if setting.get("OCCDATA_TEST_ULP_OFF") else ["-m", "occdata"]
    run = subprocess.run([sys.executable, *runner, *args], env=_env(setting), cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, f"occdata {' '.join(args)} under {setting}:\n{run.stdout}\n{run.stderr}"


def _add_cameras(sim: ws.SimFrame, calibrations) -> ws.SimFrame:
    """``sim`` with the cameras of ``calibrations`` it lacks (each an image of its calibration's size)."""
    have = {c.name for c in sim.frame.context.camera_calibrations}
    front = sim.frame.images[0]
    for c in calibrations:
        if c.name in have:
            continue
        sim.frame.context.camera_calibrations.add().CopyFrom(c)
        image = sim.frame.images.add()
        image.CopyFrom(front)
        image.name = c.name
        image.image = ws._rounded_jpeg(c.width, c.height)
    return sim


@pytest.fixture(scope="module")
def sources(tmp_path_factory, shared_data) -> dict[str, Path]:
    real = shared_data / "waymo" / "v1" / "pvps_data_one_frame.tfrecord"
    ((_, data),) = list(iter_records_with_spans(real))
    real_frame = schema.Frame()
    real_frame.ParseFromString(data)
    cameras = real_frame.context.camera_calibrations
    sims = [
        ws.simulate_frame(top_width=240, side_shape=(12, 40), segment=SEGMENT, timestamp_micros=T0 + 100_000 * k)
        for k in range(2)
    ]
    sims = [ws.with_readout(_add_cameras(sim, cameras), 15.0, 0.3) for sim in sims]  # 15 m/s, 0.3 rad/s
    waymo = tmp_path_factory.mktemp("machine-settings") / "waymo"
    (waymo / "validation").mkdir(parents=True)
    ws.write_v1(waymo / "validation" / f"segment-{SEGMENT}_with_camera_labels.tfrecord", sims)
    (waymo / "validation" / f"segment-{REAL_SEGMENT}_with_camera_labels.tfrecord").write_bytes(real.read_bytes())
    return {"kitti": shared_data / "kitti", "waymo": waymo}


def _convert(sources: dict[str, Path], out: Path, setting: dict[str, str]) -> Path:
    _occdata(["convert", "kitti", str(sources["kitti"]), str(out / "kitti"), "--no-progress"], setting)
    args = ["convert", "waymo", str(sources["waymo"]), str(out / "waymo"), "--cameras", "all", "--no-progress"]
    _occdata(args, setting)
    return out


def _without_who_and_when(doc):
    """A manifest or part.json without :data:`WHO_AND_WHEN`, and without part.json's checksum (it holds them)."""
    if isinstance(doc, dict):
        return {k: _without_who_and_when(v) for k, v in doc.items() if k not in WHO_AND_WHEN and k != "part.json"}
    if isinstance(doc, list):
        return [_without_who_and_when(v) for v in doc]
    return doc


def _store_files(root: Path) -> dict[str, object]:
    """Every file of a store: relative path -> its bytes (manifest.json and part.json: their stable content)."""
    out: dict[str, object] = {}
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        rel = path.relative_to(root).as_posix()
        if path.name in ("manifest.json", "part.json"):
            out[rel] = _without_who_and_when(json.loads(path.read_text()))
        else:
            out[rel] = path.read_bytes()
    return out


def _differences(a: Path, b: Path) -> list[str]:
    fa, fb = _store_files(a), _store_files(b)
    return sorted(k for k in set(fa) | set(fb) if fa.get(k) != fb.get(k))


@pytest.fixture(scope="module")
def reference(sources, tmp_path_factory) -> Path:
    """The stores converted with none of the settings."""
    return _convert(sources, tmp_path_factory.mktemp("reference"), {})


def _check_same_stores(reference: Path, other: Path, name: str) -> None:
    for dataset in ("kitti", "waymo"):
        files = _store_files(reference / dataset)
        assert any(k.endswith(".parquet") for k in files) and any("/zarr/" in k for k in files)
        differ = _differences(reference / dataset, other / dataset)
        assert not differ, f"{dataset} under {name}: these files differ from the default conversion's: {differ}"


def test_every_setting_at_once_writes_the_same_stores(sources, reference, tmp_path):
    _check_same_stores(reference, _convert(sources, tmp_path, COMBINED), "the combined setting")


def test_the_comparison_sees_content_not_who_and_when(reference, tmp_path):
    import shutil

    copy = tmp_path / "kitti"
    shutil.copytree(reference / "kitti", copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["committed"]["pid"] = -1  # another process, another time: the same store
    (copy / "manifest.json").write_text(json.dumps(manifest))
    assert _differences(reference / "kitti", copy) == []
    chunk = next(p for p in sorted(copy.rglob("c/*")) if p.is_file())
    data = bytearray(chunk.read_bytes())
    data[-1] ^= 1  # one bit of one chunk
    chunk.write_bytes(bytes(data))
    assert _differences(reference / "kitti", copy) == [chunk.relative_to(copy).as_posix()]


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SETTINGS))
def test_each_setting_writes_the_same_stores(sources, reference, tmp_path, name):
    _check_same_stores(reference, _convert(sources, tmp_path, SETTINGS[name]), name)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(k for k in SETTINGS if k != "numpy-ulp-off"))
def test_the_golden_record_holds_under_each_setting(shared_data, name):
    # the whole golden test (it simulates its Waymo inputs in the same process: those are fixed too)
    args = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(TESTS / "test_store_golden.py")]
    env = _env(SETTINGS[name])
    env.pop("OCCDATA_RECORD_GOLDEN", None)
    run = subprocess.run(args, env=env, cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, f"the golden record under {name}:\n{run.stdout[-3000:]}\n{run.stderr[-2000:]}"
