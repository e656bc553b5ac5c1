"""Blosc settings for the store's arrays, measured on real KITTI frames.

For each array a store holds per frame — ``voxel_occupancy`` (280 x 376 x 25 int8), ``depth_index``
(94 x 311 int16), ``points`` (N x 4 float32, chunked in 2^16 rows), ``laser`` (N uint8) and the image pixels
(375 x 1242 x 3 uint8, against the original PNG bytes) — this encodes every frame with Blosc zstd at clevel
1/3/5 x shuffle none/byte/bit, and lz4, exactly as the store does (:func:`occdata.store.shards.encode_chunk`
and the store's decoder), and prints bytes per frame and encode/decode milliseconds per frame (single-threaded
Blosc, as in a DataLoader worker; median of repeats).

Run: ``python benchmarks/store_codecs.py [--kitti PATH] [--repeat N] [--markdown]``. The data default is the
real KITTI sample beside the checkout: ``<repo>/../shared/data/kitti/training`` (8 frames).

``--waymo-points`` measures instead the candidates for Waymo's quantized points (:data:`POINT_SETTINGS`: the
present float32 codec against the ``occdata.quantized_delta`` filter + Blosc, :mod:`occdata.store.point_codec`)
on one frame simulated at real size by :mod:`occdata.synth.waymo` (the ``realistic`` preset: 165k first-return
points, 151k from TOP, the side LiDARs' returns thinned to 4 %), converted by the converter's own
``frame_points`` with x, y, z rounded to 2^-8 m, at 0 and 2 cm (1 sigma) range noise, with the simulation's
intensities (a few values: they encode the surface) and with continuous log-normal ones (what a real
LiDAR's look like to a compressor; ``benchmarks/convert_waymo.py`` uses the same), in chunks of 2^16 rows as
the store writes them. Printed: bytes per point, encode and decode ms per 100k points (the filter included,
single-threaded, median of repeats): ``python benchmarks/store_codecs.py --waymo-points [--markdown]``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from occdata.geometry import kitti_frame, transform_points
from occdata.labels import LabelConfig
from occdata.labels.stage import STORED_LABELS, make_labels
from occdata.sample import Camera, Points
from occdata.store.shards import _blosc_decode, decode_chunk, encode_chunk
from occdata.store.specs import DEFAULT_CHUNK_ROWS, codecs_from_json, describe_codecs

REPO = Path(__file__).resolve().parents[1]
DEFAULT_KITTI = REPO.parent / "shared" / "data" / "kitti" / "training"


def Codec(cname: str = "zstd", clevel: int = 3, shuffle: str = "bitshuffle", **more) -> tuple:  # noqa: N802
    """A zarr codec chain from the store's JSON description of one (:func:`codecs_from_json`)."""
    return codecs_from_json({"cname": cname, "clevel": clevel, "shuffle": shuffle, **more})


SETTINGS: list[tuple | None] = [None]
SETTINGS += [Codec("zstd", level, shuffle) for level in (1, 3, 5) for shuffle in ("noshuffle", "shuffle", "bitshuffle")]
SETTINGS += [Codec("lz4", 5, shuffle) for shuffle in ("noshuffle", "shuffle", "bitshuffle")]

POINT_QUANTUM = 2.0**-8
WAYMO_POINTS_CODEC = Codec("zstd", 2, "bitshuffle", typesize=16, blocksize=1 << 18)  # the float32 one
POINT_SETTINGS: list[tuple] = [WAYMO_POINTS_CODEC]
POINT_SETTINGS += [
    Codec("zstd", level, shuffle, typesize=typesize, blocksize=blocksize, quantum=POINT_QUANTUM, quantized_columns=3)
    for typesize in (16, 4)
    for shuffle in ("bitshuffle", "shuffle")
    for level in (1, 2, 3, 5)
    for blocksize in (1 << 18, 1 << 20)
]


def _read_calib(path: Path):
    try:
        from occdata.formats.kitti_files import read_calib

        return read_calib(path)
    except ImportError:  # the converter is not there yet: a few local lines
        from occdata.geometry import KittiCalibration

        rows = {}
        for line in path.read_text().splitlines():
            if ":" in line:
                key, values = line.split(":", 1)
                rows[key.strip()] = np.array(values.split(), dtype=np.float64)
        return KittiCalibration(
            P0=rows["P0"].reshape(3, 4),
            P1=rows["P1"].reshape(3, 4),
            P2=rows["P2"].reshape(3, 4),
            P3=rows["P3"].reshape(3, 4),
            R0_rect=rows["R0_rect"].reshape(3, 3),
            Tr_velo_to_cam=rows["Tr_velo_to_cam"].reshape(3, 4),
        )


def _decode_png(data: bytes) -> np.ndarray:
    import cv2

    return cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)


def load_frames(root: Path) -> list[dict]:
    """Real arrays of every frame under ``root`` (calib, velodyne, image_2), labels by the paper's setting."""
    config = LabelConfig.paper_default("kitti")
    frames = []
    for calib_path in sorted((root / "calib").glob("*.txt")):
        fid = calib_path.stem
        geo = kitti_frame(_read_calib(calib_path))
        raw = np.fromfile(root / "velodyne" / f"{fid}.bin", dtype="<f4").reshape(-1, 4)
        png = (root / "image_2" / f"{fid}.png").read_bytes()
        image = np.ascontiguousarray(_decode_png(png)[:, :, ::-1])
        pts = transform_points(geo.lidar_to_frame, raw[:, :3].astype(np.float64))
        keep = np.all(np.isfinite(raw), axis=1) & (pts[:, 0] > 0)  # what the KITTI converter keeps
        camera = Camera(geo.K, geo.cam_to_frame, image.shape[:2])
        labels = make_labels(STORED_LABELS, config, camera, Points(pts[keep], geo.lidar_origin))
        frames.append(
            {
                "voxel_occupancy": labels["voxel_occupancy"],
                "depth_index": labels["depth_index"],
                "points": np.ascontiguousarray(raw[keep]),
                "laser": np.zeros(int(keep.sum()), dtype=np.uint8),
                "image": image,
                "png": png,
            }
        )
    if not frames:
        raise SystemExit(f"no KITTI frames under {root} (expected calib/, velodyne/, image_2/)")
    return frames


def waymo_points(noise: float, seed: int = 0) -> np.ndarray:
    """The first-return points (N, 4) float32 of one real-size ``realistic`` simulated frame, x, y, z rounded to
    :data:`POINT_QUANTUM` by the converter (module docstring), with range noise ``noise`` metres."""
    from occdata.converters.waymo import frame as F
    from occdata.converters.waymo import points as P
    from occdata.converters.waymo import records as R
    from occdata.converters.waymo.model import Source
    from occdata.converters.waymo.v1 import frame_from_proto, parse_frame
    from occdata.synth import waymo as ws

    kw = ws.PRESETS["realistic"].frame_kwargs() | {"range_noise": noise, "seed": seed}
    sim = ws.simulate_frame(top_width=2650, side_shape=(200, 600), **kw)
    src = Source("simulated", 1)
    frame = frame_from_proto(
        parse_frame(sim.frame.SerializeToString(), src), src, camera_projections=False, returns=(0,)
    )
    cam = F.front_camera(frame)
    _, row_of = R.lidar_origins(frame, cam.lidar_to_frame)
    points, _ = P.frame_points(frame, (0,), row_of, POINT_QUANTUM)
    return points


def measure_points(points: np.ndarray, codec: tuple, repeat: int) -> tuple[float, float, float]:
    """(bytes per point, encode ms per 100k points, decode ms per 100k points) in the store's 2^16-row chunks."""
    chunks = _chunks(points, True)
    encoded = [encode_chunk(c, codec) for c in chunks]
    size = sum(len(e) for e in encoded)
    enc = _timed(lambda: [encode_chunk(c, codec) for c in chunks], repeat)
    pairs = list(zip(encoded, chunks, strict=True))
    dec = _timed(lambda: [decode_chunk(e, c.shape, c.dtype, codec, "bench") for e, c in pairs], repeat)
    for e, c in pairs:  # lossless, bit for bit
        assert np.array_equal(decode_chunk(e, c.shape, c.dtype, codec, "bench").view(np.uint32), c.view(np.uint32))
    per = 1e5 / len(points)
    return size / len(points), 1e3 * enc * per, 1e3 * dec * per


def main_points(repeat: int, markdown: bool) -> None:
    rng = np.random.default_rng(0)
    for noise in (0.0, 0.02):
        t = time.perf_counter()
        points = waymo_points(noise)
        lognormal = points.copy()
        lognormal[:, 3] = rng.lognormal(-2.5, 1.2, len(points)).astype(np.float32)
        print(
            f"\n{len(points)} points of a simulated real-size frame, range noise {100 * noise:.0f} cm, "
            f"simulated in {time.perf_counter() - t:.1f} s"
        )
        for label, data in (("simulated intensities", points), ("log-normal intensities", lognormal)):
            rows = []
            for codec in POINT_SETTINGS:
                bpp, enc, dec = measure_points(data, codec, repeat)
                rows.append((describe_codecs(codec, data.dtype, data.shape), bpp, enc, dec))
            title = f"points, {100 * noise:.0f} cm noise, {label}: B/point, ms per 100k points"
            if markdown:
                print(f"**{title}**\n\n| setting | B/point | encode ms | decode ms |\n|---|---:|---:|---:|")
                for name, bpp, enc, dec in rows:
                    print(f"| {name} | {bpp:.3f} | {enc:.2f} | {dec:.2f} |")
            else:
                print(title)
                for name, bpp, enc, dec in rows:
                    print(f"  {name:60s} {bpp:7.3f} {enc:8.2f} {dec:8.2f}")


def _chunks(a: np.ndarray, ragged: bool) -> list[np.ndarray]:
    if not ragged:
        return [a[None]]
    r = DEFAULT_CHUNK_ROWS
    out = []
    for k in range(0, max(1, len(a)), r):
        block = a[k : k + r]
        if len(block) < r:
            pad = np.zeros((r, *a.shape[1:]), dtype=a.dtype)
            pad[: len(block)] = block
            block = pad
        out.append(block)
    return out


def _timed(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def measure(frames: list[dict], name: str, codec: tuple | None, repeat: int) -> tuple[float, float, float]:
    """(bytes per frame, encode ms per frame, decode ms per frame) of array ``name``."""
    ragged = name in ("points", "laser")
    sizes, enc, dec = [], [], []
    for f in frames:
        chunks = _chunks(f[name], ragged)
        encoded = [encode_chunk(c, codec) for c in chunks]
        sizes.append(sum(len(e) for e in encoded))
        enc.append(_timed(lambda chunks=chunks: [encode_chunk(c, codec) for c in chunks], max(1, repeat // 2)))

        def decode(encoded=encoded, chunks=chunks):
            for e, c in zip(encoded, chunks, strict=True):
                out = np.empty(c.shape, dtype=c.dtype)
                if codec is None:
                    out.reshape(-1).view(np.uint8)[:] = np.frombuffer(e, dtype=np.uint8)
                else:
                    _blosc_decode(e, out, Path(name))

        dec.append(_timed(decode, repeat))
    return statistics.mean(sizes), 1e3 * statistics.mean(enc), 1e3 * statistics.mean(dec)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kitti", type=Path, default=DEFAULT_KITTI, help="a KITTI training folder")
    ap.add_argument("--repeat", type=int, default=7, help="timing repeats per frame (median)")
    ap.add_argument("--markdown", action="store_true", help="print Markdown tables")
    ap.add_argument(
        "--waymo-points", action="store_true", help="the quantized-points candidates on simulated Waymo frames"
    )
    args = ap.parse_args(argv)

    from numcodecs import blosc

    blosc.use_threads = False  # one thread, as in a DataLoader worker (zarr sets the same)
    if args.waymo_points:
        main_points(args.repeat, args.markdown)
        return
    frames = load_frames(args.kitti)
    print(
        f"{len(frames)} KITTI frames from {args.kitti}; mean points per frame "
        f"{statistics.mean(len(f['points']) for f in frames):.0f}"
    )
    for name in ("voxel_occupancy", "depth_index", "points", "laser", "image"):
        raw = statistics.mean(f[name].nbytes for f in frames)
        shape = frames[0][name].shape
        print()
        title = f"{name} {frames[0][name].dtype} {shape} (frame 0), raw {raw / 1024:.1f} KiB/frame"
        rows = []
        for codec in SETTINGS:
            size, enc, dec = measure(frames, name, codec, args.repeat)
            rows.append((_describe(codec, frames, name), size, raw / size, enc, dec))
        if name == "image":
            png = statistics.mean(len(f["png"]) for f in frames)
            dec = statistics.mean(_timed(lambda f=f: _decode_png(f["png"]), args.repeat) for f in frames) * 1e3
            rows.append(("PNG file (original bytes), cv2 decode", png, raw / png, float("nan"), dec))
        _print_table(title, rows, args.markdown)


def _print_table(title: str, rows: list[tuple], markdown: bool) -> None:
    if markdown:
        print(f"**{title}**\n")
        print("| setting | KiB/frame | ratio | encode ms | decode ms |")
        print("|---|---:|---:|---:|---:|")
        for setting, size, ratio, enc, dec in rows:
            print(f"| {setting} | {size / 1024:.1f} | {ratio:.1f} | {enc:.2f} | {dec:.2f} |")
        return
    print(title)
    print(f"  {'setting':40s} {'KiB/frame':>10s} {'ratio':>7s} {'enc ms':>8s} {'dec ms':>8s}")
    for setting, size, ratio, enc, dec in rows:
        print(f"  {setting:40s} {size / 1024:10.1f} {ratio:7.1f} {enc:8.2f} {dec:8.2f}")


if __name__ == "__main__":
    main()


def _describe(codec: tuple | None, frames: list[dict], name: str) -> str:
    if codec is None:
        return "none (raw bytes)"
    a = np.asarray(frames[0][name])
    return describe_codecs(codec, a.dtype, a.shape)
