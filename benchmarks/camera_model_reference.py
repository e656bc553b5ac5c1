"""occdata's rolling-shutter camera model (``occdata.geometry.waymo_camera``) against the official op.

The official op (``waymo_open_dataset.wdl_limited.camera.ops.py_camera_model_ops.world_to_image`` and
``image_to_world``, the C++ ``CameraModel`` of ``camera_model.cc``) lives in a separate venv, never a project
dependency (``/work/waymo-ref``, wheel waymo-open-dataset-tf-2-12-0 1.6.7). Run from the project venv::

    python benchmarks/camera_model_reference.py [--points 4000] [--seed 0] [--ref-python /work/waymo-ref/bin/python]
        [--record tests/data/waymo_camera_model_official.npz]

Steps, each also a sub-command: ``make OUT.npz`` (project venv) writes the scenes; ``official IN.npz OUT.npz``
(reference venv, TensorFlow; imports nothing of occdata) runs the op on them in float64; ``compare IN.npz
OUT.npz`` (project venv) runs occdata's model, prints per scene the largest pixel difference where the op says
the point is valid, whether the validity flags agree, the largest image_to_world difference, then the
rolling-vs-global table. Exit status 1 if a pixel difference exceeds ``--tol`` (1e-3 px) or a flag differs.

Scenes:

- ``real_<CAM>``: the five cameras of the real frame (``/work/shared/data/waymo/v1/pvps_data_one_frame.tfrecord``,
  read with ``occdata.converters.waymo.v1.read_v1_frames``), calibration and image metadata as recorded (all
  LEFT_TO_RIGHT; the vehicle is standing: linear velocity 0, angular < 0.004 rad/s); points: random points in
  and around the camera's view (up to 15 % of the image size beyond each side), 0.5-90 m, 10 % behind the
  camera (the file has no LiDAR data);
- ``real_FRONT_moving``: the real FRONT calibration and pose, 15 m/s along the heading, yaw rate 0.4 rad/s (and
  small roll / pitch rates);
- ``synth_<DIR>_<k>``: random cameras for each of the five directions (TOP_TO_BOTTOM, LEFT_TO_RIGHT,
  BOTTOM_TO_TOP, RIGHT_TO_LEFT, GLOBAL_SHUTTER), 4 each: focal 1000-2100 px, principal point +-5 % off centre,
  distortion like Waymo's (k1 +-0.05, k2 -0.35..0, p1, p2 +-2e-3, k3 +-0.02), 1920 x 1280 or 1920 x 886,
  mounted at any yaw, world poses thousands of metres from the origin, velocity 10-20 m/s in any horizontal
  direction plus up to 0.5 m/s vertical, yaw rate up to +-0.5 rad/s, roll / pitch rates up to +-0.05, readout
  20-50 ms, exposure 0.1-5 ms, pose_timestamp anywhere from 10 ms before the trigger to 10 ms after readout done.

Linear velocities are rounded to float32 before both run (the op stores them in float fields).
``image_to_world`` is compared on random pixels of each image at depths 1-80 m.

Rolling vs global (occdata's model only, equal to the op): the real FRONT camera, its recorded timing, 15 m/s
straight ahead; points 10 m and 40 m ahead (camera-frame depth) whose one-pose projection (the camera at
pose_timestamp) is the left edge, the centre and the right edge of the principal row: where the rolling shutter
puts them instead; also with a 0.3 rad/s yaw rate.

``--record PATH``: also write a small set (64 points of ``real_FRONT_moving`` and of one scene per direction,
inputs and the op's outputs) for ``tests/test_waymo_camera_model.py``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEFAULT_REF_PYTHON = "/work/waymo-ref/bin/python"
REAL_FRAME = REPO.parent / "shared" / "data" / "waymo" / "v1" / "pvps_data_one_frame.tfrecord"
WHEEL = "waymo-open-dataset-tf-2-12-0==1.6.7"
DIRECTIONS = {1: "TOP_TO_BOTTOM", 2: "LEFT_TO_RIGHT", 3: "BOTTOM_TO_TOP", 4: "RIGHT_TO_LEFT", 5: "GLOBAL_SHUTTER"}
CAMERAS = {1: "FRONT", 2: "FRONT_LEFT", 3: "FRONT_RIGHT", 4: "SIDE_LEFT", 5: "SIDE_RIGHT"}
KEYS = ("intrinsic", "extrinsic", "metadata", "camera_image_metadata", "points", "uvd")


# ----------------------------------------------------------------------------------------------- scenes


def _rot(yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    cy, sy, cp, sp, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]])
    Ry = np.array([[cp, 0, sp], [0, 1.0, 0], [-sp, 0, cp]])
    Rx = np.array([[1.0, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return Rz @ Ry @ Rx


def _transform(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _scene(intrinsic, extrinsic, width, height, direction, pose, velocity, ts, shutter, trigger, done, points, uvd):
    velocity = np.asarray(velocity, dtype=np.float64).copy()
    velocity[:3] = velocity[:3].astype(np.float32)  # Velocity.v_x is a float field
    cim = np.concatenate([np.asarray(pose, dtype=np.float64).reshape(16), velocity, [ts, shutter, trigger, done]])
    return {
        "intrinsic": np.asarray(intrinsic, dtype=np.float64),
        "extrinsic": np.asarray(extrinsic, dtype=np.float64),
        "metadata": np.array([width, height, direction], dtype=np.int32),
        "camera_image_metadata": cim,
        "points": np.asarray(points, dtype=np.float64),
        "uvd": np.asarray(uvd, dtype=np.float64),
    }


def _view_points(rng, intrinsic, width, height, cam_to_world: np.ndarray, n: int) -> np.ndarray:
    """Random world points in and around a camera's view (10 % of them behind it), 0.5-90 m."""
    f_u, f_v, c_u, c_v = intrinsic[:4]
    x = np.exp(rng.uniform(np.log(0.5), np.log(90.0), n))
    u = rng.uniform(-0.15 * width, 1.15 * width, n)
    v = rng.uniform(-0.15 * height, 1.15 * height, n)
    y, z = -(u - c_u) / f_u * x, -(v - c_v) / f_v * x
    p = np.stack([x, y, z], axis=1)
    back = rng.random(n) < 0.1
    p[back, 0] *= -1.0
    return p @ cam_to_world[:3, :3].T + cam_to_world[:3, 3]


def _pixels(rng, width, height, n: int) -> np.ndarray:
    return np.stack([rng.uniform(0, width, n), rng.uniform(0, height, n), rng.uniform(1.0, 80.0, n)], axis=1)


def make_scenes(n_points: int = 4000, seed: int = 0) -> dict[str, dict[str, np.ndarray]]:
    """All scenes as {name: {key: array}} (keys: ``KEYS``; the op's input layout)."""
    sys.path.insert(0, str(REPO))
    from occdata.converters.waymo.v1 import read_v1_frames

    rng = np.random.default_rng(seed)
    scenes: dict[str, dict[str, np.ndarray]] = {}
    (frame,) = list(read_v1_frames(REAL_FRAME, decode_lidar=False))  # the file has no LiDAR data
    for number, cam in CAMERAS.items():
        c, im = frame.camera_calibrations[number], frame.images[number]
        pts = _view_points(rng, c.intrinsic, c.width, c.height, im.pose @ c.extrinsic, n_points)
        scenes[f"real_{cam}"] = _scene(
            c.intrinsic, c.extrinsic, c.width, c.height, c.rolling_shutter_direction, im.pose, im.velocity,
            im.pose_timestamp, im.shutter, im.camera_trigger_time, im.camera_readout_done_time, pts,
            _pixels(rng, c.width, c.height, 500),
        )  # fmt: skip
    c, im = frame.camera_calibrations[1], frame.images[1]
    vel = np.concatenate([im.pose[:3, :3] @ [15.0, 0.0, 0.0], [0.01, -0.02, 0.4]])
    scenes["real_FRONT_moving"] = _scene(
        c.intrinsic, c.extrinsic, c.width, c.height, c.rolling_shutter_direction, im.pose, vel,
        im.pose_timestamp, im.shutter, im.camera_trigger_time, im.camera_readout_done_time,
        _view_points(rng, c.intrinsic, c.width, c.height, im.pose @ c.extrinsic, n_points),
        _pixels(rng, c.width, c.height, 500),
    )  # fmt: skip
    for direction, dname in DIRECTIONS.items():
        for k in range(4):
            width, height = (1920, 1280) if rng.random() < 0.6 else (1920, 886)
            f = rng.uniform(1000.0, 2100.0)
            intrinsic = [
                f, f * rng.uniform(0.995, 1.005), width * rng.uniform(0.45, 0.55), height * rng.uniform(0.45, 0.55),
                rng.uniform(-0.05, 0.05), rng.uniform(-0.35, 0.0), rng.uniform(-2e-3, 2e-3), rng.uniform(-2e-3, 2e-3),
                rng.uniform(-0.02, 0.02),
            ]  # fmt: skip
            extrinsic = _transform(
                _rot(rng.uniform(-np.pi, np.pi), rng.uniform(-0.05, 0.05), rng.uniform(-0.02, 0.02)),
                [rng.uniform(-1.0, 1.6), rng.uniform(-1.0, 1.0), rng.uniform(1.5, 2.3)],
            )
            heading = rng.uniform(-np.pi, np.pi)
            pose = _transform(
                _rot(heading, rng.uniform(-0.05, 0.05), rng.uniform(-0.03, 0.03)),
                [rng.uniform(-3e4, 3e4), rng.uniform(-3e4, 3e4), rng.uniform(-200.0, 200.0)],
            )
            speed, course = rng.uniform(10.0, 20.0), heading + rng.uniform(-0.2, 0.2)
            vel = [speed * np.cos(course), speed * np.sin(course), rng.uniform(-0.5, 0.5)]
            vel += [rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(-0.5, 0.5)]
            trigger = 1.55e9 + rng.uniform(0.0, 1000.0)
            readout, shutter = rng.uniform(0.02, 0.05), rng.uniform(1e-4, 5e-3)
            done = trigger + shutter + readout
            ts = rng.uniform(trigger - 0.01, done + 0.01)
            pts = _view_points(rng, np.array(intrinsic), width, height, pose @ extrinsic, n_points)
            scenes[f"synth_{dname}_{k}"] = _scene(
                intrinsic, extrinsic, width, height, direction, pose, vel, ts, shutter, trigger, done, pts,
                _pixels(rng, width, height, 500),
            )  # fmt: skip
    return scenes


def _save(path: Path, scenes: dict[str, dict[str, np.ndarray]], extra: dict[str, np.ndarray] | None = None) -> None:
    flat = {f"{name}__{k}": v for name, arrays in scenes.items() for k, v in arrays.items()}
    flat["names"] = np.array(list(scenes))
    np.savez(path, **flat, **(extra or {}))


def _load(path: Path) -> dict[str, dict[str, np.ndarray]]:
    out: dict[str, dict[str, np.ndarray]] = {}
    with np.load(path) as d:
        for name in (str(n) for n in d["names"]):
            prefix = f"{name}__"
            out[name] = {k[len(prefix) :]: d[k] for k in d.files if k.startswith(prefix)}
    return out


# --------------------------------------------------------------------------------------- the official op


def run_official(npz: Path, out: Path) -> None:
    """In the reference venv: the op on every scene, float64. Writes {name}__uv (N, 3), {name}__world (M, 3),
    {name}__seconds (the op's time on the points)."""
    import tensorflow as tf
    from waymo_open_dataset.wdl_limited.camera.ops import py_camera_model_ops as ops

    res = {}
    for name, s in _load(npz).items():
        args = [tf.constant(s[k]) for k in ("extrinsic", "intrinsic", "metadata", "camera_image_metadata")]
        t0 = time.perf_counter()
        uv = ops.world_to_image(*args, tf.constant(s["points"])).numpy()
        res[f"{name}__seconds"] = np.array(time.perf_counter() - t0)
        res[f"{name}__uv"] = uv
        res[f"{name}__world"] = ops.image_to_world(*args, tf.constant(s["uvd"])).numpy()
    np.savez(out, **res)


# ---------------------------------------------------------------------------------------------- compare


def _args(s: dict[str, np.ndarray]) -> dict:
    cim, md = s["camera_image_metadata"], s["metadata"]
    return dict(
        intrinsic=s["intrinsic"],
        extrinsic=s["extrinsic"],
        width=int(md[0]),
        height=int(md[1]),
        rolling_shutter_direction=int(md[2]),
        pose=cim[:16].reshape(4, 4),
        velocity=cim[16:22],
        pose_timestamp=float(cim[22]),
        shutter=float(cim[23]),
        trigger_time=float(cim[24]),
        readout_done_time=float(cim[25]),
    )


def rolling_vs_global(cm, frame_calib, frame_image, speed: float = 15.0, yaw_rate: float = 0.0) -> list[tuple]:
    """Rows (depth, where, t_h ms, du, dv) for the FRONT camera moving straight ahead."""
    kw = cm.camera_model_inputs(frame_calib, frame_image)
    pose = kw["pose"]
    kw["velocity"] = np.concatenate([pose[:3, :3] @ [speed, 0.0, 0.0], [0.0, 0.0, yaw_rate]])
    kw_global = dict(kw, rolling_shutter_direction=cm.GLOBAL_SHUTTER)
    W = kw["width"]
    c_v = kw["intrinsic"][3]
    rows = []
    for depth in (10.0, 40.0):
        for where, u in (("left edge", 0.5), ("centre", W / 2), ("right edge", W - 0.5)):
            pw = cm.image_to_world(np.array([[u, c_v, depth]]), **kw_global)
            g = cm.world_to_image(pw, **kw_global, check_visible=False)[0]
            r = cm.world_to_image(pw, **kw, check_visible=False)[0]
            t = cm.capture_times(pw, **kw)[0]
            rows.append((depth, where, 1e3 * t, r[0] - g[0], r[1] - g[1]))
    return rows


def compare(npz: Path, official: Path, tol: float = 1e-3, record: Path | None = None) -> int:
    sys.path.insert(0, str(REPO))
    from occdata.converters.waymo.v1 import read_v1_frames
    from occdata.geometry import waymo_camera as cm

    scenes = _load(npz)
    ref = np.load(official)
    print(f"{'scene':<28} {'dir':>3} {'points':>7} {'valid':>6} {'flags':>6} {'max |du|':>10} {'max |dv|':>10} "
          f"{'all px':>9} {'i2w (m)':>9} {'occdata ms':>10} {'op ms':>7}")  # fmt: skip
    worst, bad_flags, rows = 0.0, 0, []
    for name, s in scenes.items():
        kw = _args(s)
        t0 = time.perf_counter()
        ours = cm.world_to_image(s["points"], **kw, check_visible=False)
        ms = 1e3 * (time.perf_counter() - t0)
        op = ref[f"{name}__uv"]
        valid = op[:, 2] > 0
        flags = int(np.sum((ours[:, 2] > 0) != valid))
        d = np.abs(ours[valid, :2] - op[valid, :2])
        du, dv = (float(d[:, 0].max()), float(d[:, 1].max())) if len(d) else (0.0, 0.0)
        d_all = float(np.max(np.abs(ours[:, :2] - op[:, :2])))
        d_w = float(np.max(np.abs(cm.image_to_world(s["uvd"], **kw) - ref[f"{name}__world"])))
        worst, bad_flags = max(worst, du, dv), bad_flags + flags
        rows.append((name, du, dv))
        print(f"{name:<28} {kw['rolling_shutter_direction']:>3} {len(op):>7} {int(valid.sum()):>6} {flags:>6} "
              f"{du:>10.2e} {dv:>10.2e} {d_all:>9.1e} {d_w:>9.1e} {ms:>10.1f} "
              f"{1e3 * float(ref[f'{name}__seconds']):>7.1f}")  # fmt: skip
    print(f"largest pixel difference where the op says valid: {worst:.2e} px (tol {tol}); flags differing: {bad_flags}")

    (frame,) = list(read_v1_frames(REAL_FRAME, decode_lidar=False))
    calib, image = frame.camera_calibrations[1], frame.images[1]
    print("\nrolling shutter - global (camera at pose_timestamp), real FRONT camera, 15 m/s straight ahead:")
    print(f"{'depth':>6} {'where':<11} {'t_h ms':>7} {'du px':>8} {'dv px':>8}   with 0.3 rad/s yaw: du, dv px")
    yawing = rolling_vs_global(cm, calib, image, yaw_rate=0.3)
    for a, b in zip(rolling_vs_global(cm, calib, image), yawing, strict=True):
        print(f"{a[0]:>6.0f} {a[1]:<11} {a[2]:>7.2f} {a[3]:>8.2f} {a[4]:>8.3f}   {b[3]:>8.2f} {b[4]:>8.3f}")

    print("\nthe op's solve (4 Newton steps, its derivative) against the exact fixed point (exact=True), points in the")
    print("image of the moving scenes, by camera-frame depth: largest pixel difference")
    bins = ((0.5, 2.0), (2.0, 5.0), (5.0, 10.0), (10.0, 90.0))
    worst_bin = dict.fromkeys(bins, 0.0)
    unsolved = 0
    for s in scenes.values():
        kw = _args(s)
        if kw["rolling_shutter_direction"] == cm.GLOBAL_SHUTTER or not np.any(kw["velocity"][:3]):
            continue
        a = cm.world_to_image(s["points"], **kw)
        q, _, ok_exact = cm.camera_points_at_capture(s["points"], **kw, exact=True)
        b = cm.camera_to_image(q, kw["intrinsic"], kw["width"], kw["height"])
        unsolved += int(np.sum((a[:, 2] > 0) & ~ok_exact))
        both = (a[:, 2] > 0) & ok_exact
        d, x = np.max(np.abs(a[both, :2] - b[both, :2]), axis=1), q[both, 0]
        for lo, hi in bins:
            sel = (x >= lo) & (x < hi)
            worst_bin[(lo, hi)] = max(worst_bin[(lo, hi)], float(d[sel].max()) if sel.any() else 0.0)
    print("  " + "   ".join(f"{lo:g}-{hi:g} m: {v:.2g} px" for (lo, hi), v in worst_bin.items()))
    print(f"  valid for the op, no converged fixed point (exact=True says invalid): {unsolved} points")

    if record is not None:
        picks = ["real_FRONT_moving"] + [f"synth_{d}_0" for d in DIRECTIONS.values()]
        rng = np.random.default_rng(1)
        small, extra = {}, {}
        for name in picks:
            s = scenes[name]
            valid = np.flatnonzero(ref[f"{name}__uv"][:, 2] > 0)
            idx = np.sort(np.concatenate([rng.choice(valid, 56, replace=False), rng.choice(len(s["points"]), 8)]))
            small[name] = {k: s[k] for k in KEYS if k != "uvd"}
            small[name]["points"] = s["points"][idx]
            extra[f"{name}__official_uv"] = ref[f"{name}__uv"][idx]
        record.parent.mkdir(parents=True, exist_ok=True)
        _save(record, small, extra)
        print(f"\nrecorded {len(picks)} scenes x 64 points to {record}")
    return 0 if worst <= tol and bad_flags == 0 else 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd")
    mk = sub.add_parser("make")
    mk.add_argument("out")
    of = sub.add_parser("official")
    of.add_argument("npz")
    of.add_argument("out")
    cp = sub.add_parser("compare")
    cp.add_argument("npz")
    cp.add_argument("official")
    for p in (ap, mk):
        p.add_argument("--points", type=int, default=4000)
        p.add_argument("--seed", type=int, default=0)
    for p in (ap, cp):
        p.add_argument("--tol", type=float, default=1e-3)
        p.add_argument("--record", type=Path, default=None)
    ap.add_argument("--ref-python", default=DEFAULT_REF_PYTHON)
    args = ap.parse_args(argv)
    if args.cmd == "make":
        _save(Path(args.out), make_scenes(args.points, args.seed))
        return 0
    if args.cmd == "official":
        run_official(Path(args.npz), Path(args.out))
        return 0
    if args.cmd == "compare":
        return compare(Path(args.npz), Path(args.official), args.tol, args.record)
    if not Path(args.ref_python).exists():
        print(f"no reference venv at {args.ref_python}: pip install {WHEEL} into one", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        npz, out = Path(tmp) / "scenes.npz", Path(tmp) / "official.npz"
        _save(npz, make_scenes(args.points, args.seed))
        env = {"TF_CPP_MIN_LOG_LEVEL": "2", "PATH": "/usr/bin:/bin", "HOME": os.environ.get("HOME", "/tmp")}
        subprocess.run([args.ref_python, __file__, "official", str(npz), str(out)], check=True, env=env)
        return compare(npz, out, args.tol, args.record)


if __name__ == "__main__":
    sys.exit(main())
