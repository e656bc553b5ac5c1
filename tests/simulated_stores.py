"""Small stores of simulated data for tests that need a store rather than its conversion."""

from __future__ import annotations

from pathlib import Path


def simulated_waymo_store(
    root: Path, frames: int, cameras: str | None = None, calibrations=None, options: tuple[str, ...] = ()
) -> Path:
    """``root/store``: a Waymo store of one simulated validation segment of ``frames`` frames (v1 TFRecord at
    ``root/validation``, converted with the defaults), for evaluation tests: no real range image exists here.

    ``cameras``: ``--cameras`` (the simulator has FRONT and FRONT_LEFT; ``calibrations``, e.g. a real frame's
    ``context.camera_calibrations``, add the cameras it lacks, so that ``"all"`` gives five); ``options``: more
    options of ``occdata convert waymo``."""
    from occdata.cli.main import main
    from occdata.synth import waymo as ws

    segment, t0 = "2000000000000000001_000_000_020_000", 1_553_735_853_462_203
    sims = [
        ws.simulate_frame(top_width=240, side_shape=(12, 40), segment=segment, timestamp_micros=t0 + 100_000 * k)
        for k in range(frames)
    ]
    if calibrations is not None:
        from test_machine_settings import _add_cameras

        sims = [_add_cameras(sim, calibrations) for sim in sims]
    (root / "validation").mkdir(parents=True)
    ws.write_v1(root / "validation" / f"segment-{segment}_with_camera_labels.tfrecord", sims)
    options = [*(["--cameras", cameras] if cameras else []), *options]
    assert main(["convert", "waymo", str(root), str(root / "store"), "--no-progress", *options]) == 0
    return root / "store"
