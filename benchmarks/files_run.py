"""How many of the project's files run from a raw frame to a training batch (issue 20's measure of the path).

Converts one raw frame (a real KITTI frame of ../shared/data, or the shipped sample; a simulated Waymo v1
frame) in this process, then loads one batch of it through ``OccDataset`` with a random flip and a
crop-scale (both forced on) and the default fields, and lists the project's ``.py`` files whose functions
ran, by tracing every Python call (functions only: a module or class body run on import, and the functions
it calls while the module is imported, are not counted). Package ``__init__`` files and the CLI are not counted
(they run on any path). The list is printed with the count; the goal of issue 20 is at most 28 files for KITTI,
36 for Waymo.

    python benchmarks/files_run.py [--source kitti|waymo|both] [--list]
"""

from __future__ import annotations

import argparse
import inspect
import shutil
import sys
import tempfile
import threading
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from common import default_kitti_root  # noqa: E402

import occdata  # noqa: E402

PACKAGE = Path(occdata.__file__).resolve().parent
CONVERTERS = (REPO / "converters").resolve()


def project_file(filename: str) -> str | None:
    """The repository path of a project source file, or None for anything else (and for the uncounted)."""
    path = Path(filename)
    if not path.is_absolute() or path.suffix != ".py":
        return None
    path = path.resolve()
    for base, shown in ((PACKAGE, "occdata"), (CONVERTERS, "converters")):
        if path.is_relative_to(base):
            relative = path.relative_to(base)
            if path.name == "__init__.py" or relative.parts[0] == "cli":
                return None
            return f"{shown}/{relative.as_posix()}"
    return None


def _importing(frame) -> bool:
    """Whether ``frame`` runs under the body of a module being imported (any module but ``__main__``)."""
    f = frame.f_back
    while f is not None:
        if f.f_code.co_name == "<module>" and f.f_globals.get("__name__") != "__main__":
            return True
        f = f.f_back
    return False


class CallTracer:
    """Collects the project files whose code is called while active (every thread of this process)."""

    def __init__(self) -> None:
        self.files: set[str] = set()
        self._seen: set[str] = set()

    def _profile(self, frame, event, arg):
        # functions only (CO_OPTIMIZED), and not while a module is being imported: a module or class body run on
        # import, and what it calls to build its tables, is not a function run on the path
        if event == "call" and frame.f_code.co_flags & inspect.CO_OPTIMIZED:
            name = frame.f_code.co_filename
            if name not in self._seen and not _importing(frame):
                self._seen.add(name)
                shown = project_file(name)
                if shown:
                    self.files.add(shown)

    def __enter__(self) -> CallTracer:
        sys.setprofile(self._profile)
        threading.setprofile(self._profile)
        return self

    def __exit__(self, *exc) -> None:
        sys.setprofile(None)
        threading.setprofile(None)


def one_kitti_frame(folder: Path) -> Path:
    """A KITTI root holding one real training frame (symbolic links)."""
    source = default_kitti_root() / "training"
    frame = sorted(p.stem for p in (source / "image_2").glob("*.png"))[0]
    for sub, ext in (("image_2", ".png"), ("velodyne", ".bin"), ("calib", ".txt"), ("label_2", ".txt")):
        (folder / "training" / sub).mkdir(parents=True)
        (folder / "training" / sub / f"{frame}{ext}").symlink_to(source / sub / f"{frame}{ext}")
    return folder


def one_waymo_frame(folder: Path) -> Path:
    """A Waymo root holding one simulated validation frame (v1 TFRecord), made before tracing starts."""
    from occdata.synth import waymo as ws

    segment = "2000000000000000001_000_000_020_000"
    (folder / "validation").mkdir(parents=True)
    sim = ws.simulate_frame(top_width=240, side_shape=(12, 40), segment=segment)
    ws.write_v1(folder / "validation" / f"segment-{segment}_with_camera_labels.tfrecord", [sim])
    return folder


def files_from_frame_to_batch(source: str, work: Path) -> tuple[list[str], list[str]]:
    """The project files run converting one ``source`` frame, and those run loading a batch of it (sorted)."""
    import torch

    from occdata.cli.main import main
    from occdata.dataset import OccDataset
    from occdata.transforms import Compose, RandomCropScale, RandomFlip

    raw = (one_kitti_frame if source == "kitti" else one_waymo_frame)(work / "raw")
    store = work / "store"
    split = "train" if source == "kitti" else "val"
    with CallTracer() as converting:
        if main(["convert", source, str(raw), str(store), "--no-progress"]) != 0:
            raise SystemExit(f"converting {raw} failed")
    with CallTracer() as loading:
        transforms = Compose([RandomFlip(p=1.0), RandomCropScale(p=1.0)])
        dataset = OccDataset(store, split=split, transforms=transforms)
        loader = torch.utils.data.DataLoader(dataset, batch_size=1, collate_fn=OccDataset.collate)
        next(iter(loader))
    return sorted(converting.files), sorted(loading.files)


GOALS = {"kitti": 28, "waymo": 36}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--source", choices=("kitti", "waymo", "both"), default="both")
    parser.add_argument("--list", action="store_true", help="print the files, not only their count")
    args = parser.parse_args()
    for source in ("kitti", "waymo") if args.source == "both" else (args.source,):
        work = Path(tempfile.mkdtemp(prefix=f"files-run-{source}-"))
        try:
            converting, loading = files_from_frame_to_batch(source, work)
        finally:
            shutil.rmtree(work, ignore_errors=True)
        files = sorted(set(converting) | set(loading))
        print(
            f"{source}: {len(files)} files run from a raw frame to a batch (goal <= {GOALS[source]}): "
            f"{len(converting)} converting the frame, {len(loading)} loading the batch"
        )
        if args.list:
            for f in files:
                where = "both" if f in converting and f in loading else "convert" if f in converting else "load"
                print(f"  {f:45s} {where}")


if __name__ == "__main__":
    main()
