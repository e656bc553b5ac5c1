"""Real folders as users have them (issue 11, part 6), through the ``occdata`` command.

The folders are built from the real KITTI frames (the shipped sample, and ../shared/data when present) the
way users have them: a subset without ImageSets/, a partial download, their own split lists, damaged files.
Expected splits come from the standard list files read here, not through the converter's layout code.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from occdata.cli.info import summarize_skipped
from occdata.cli.label_options import readable_name
from occdata.cli.main import main
from occdata.errors import InputError
from occdata.labels import DepthBins, LabelConfig, VoxelGrid
from occdata.store import Store
from occdata.store.manifest import check_label_set_name

STANDARD = Path(__file__).resolve().parents[1] / "converters" / "kitti" / "splits"
FILES = {"training": (("image_2", ".png"), ("velodyne", ".bin"), ("calib", ".txt"), ("label_2", ".txt"))}
FILES["testing"] = FILES["training"][:3]
OCCDATA = Path(sys.executable).with_name("occdata")  # the venv's console script


def standard(split: str) -> set[str]:
    return set((STANDARD / f"{split}.txt").read_text().split())


def link_frame(src: Path, dst: Path, folder: str, frame_id: str, as_id: str | None = None) -> None:
    """Symlink one real frame's files from KITTI root ``src`` into ``dst`` (under another id if asked)."""
    for sub, suffix in FILES[folder]:
        (dst / folder / sub).mkdir(parents=True, exist_ok=True)
        (dst / folder / sub / f"{as_id or frame_id}{suffix}").symlink_to(src / folder / sub / f"{frame_id}{suffix}")


def replace(path: Path, data: bytes) -> None:
    """Write ``data`` in place of a (symlinked) file without touching the real file it points to."""
    path.unlink()
    path.write_bytes(data)


def run(capsys, *argv: str) -> tuple[int, str, str]:
    capsys.readouterr()
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def convert(capsys, src: Path, store: Path, *options: str) -> tuple[int, str, str]:
    return run(capsys, "convert", "kitti", str(src), str(store), "--no-progress", *options)


def frames_by_split(store: Path) -> dict[str, set[str]]:
    s = Store(store)
    out: dict[str, set[str]] = {}
    for split, frame_id in zip(s.column("split"), s.column("frame_id"), strict=True):
        out.setdefault(str(split), set()).add(str(frame_id))
    return out


def lines_with(text: str, prefix: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith(prefix)]


@pytest.fixture(scope="module")
def demo_store(tmp_path_factory, kitti_root) -> Path:
    """The shipped sample converted once (read-only tests copy it before changing it)."""
    store = tmp_path_factory.mktemp("demo") / "store"
    assert main(["convert", "kitti", str(kitti_root), str(store), "--no-progress"]) == 0
    return store


# ---------------------------------------------------------------------------------------------------------
# split lists: a subset, a partial download, the user's own lists


def test_subset_without_imagesets_converts_the_frames_present(shared_data, tmp_path, capsys):
    """5 real training frames, no ImageSets/: the standard lists name 7481, the 5 are converted into the
    standard train / val, said in one line; a frame no list names is reported, not converted."""
    kitti = shared_data / "kitti"
    src = tmp_path / "kitti"
    present = ["000000", "000001", "000003", "000004", "000007"]
    for frame_id in present:
        link_frame(kitti, src, "training", frame_id)
    link_frame(kitti, src, "training", "000002", as_id="009000")  # beyond the benchmark's 7481 ids
    rc, out, err = convert(capsys, src, tmp_path / "store")
    assert rc == 0, err
    split_lines = lines_with(out, "splits: ")
    assert split_lines == [
        "splits: the standard lists (converters/kitti/splits), 5 of 7481 training frames present; "
        "7476 listed frames absent (a subset?)",
        "splits: 1 frame on disk is in no split list and is not converted: training/009000",
    ]
    assert len(standard("trainval")) == 7481
    want = {s: {f for f in present if f in standard(s)} for s in ("train", "val")}
    assert want == {"train": {"000000", "000003", "000007"}, "val": {"000001", "000004"}}
    assert frames_by_split(tmp_path / "store") == want
    assert not Store(tmp_path / "store").skipped
    # info says where the splits came from
    rc, out, _ = run(capsys, "info", str(tmp_path / "store"))
    assert rc == 0 and split_lines[0].replace("splits: ", "splits     ", 1) in out.splitlines()


def test_sample_without_imagesets_counts_both_folders(kitti_root, tmp_path, capsys):
    """The shipped sample without its ImageSets/: training and testing frames counted against the lists."""
    src = tmp_path / "kitti"
    shutil.copytree(kitti_root, src, ignore=shutil.ignore_patterns("ImageSets"))
    rc, out, err = convert(capsys, src, tmp_path / "store")
    assert rc == 0, err
    assert lines_with(out, "splits: ") == [
        "splits: the standard lists (converters/kitti/splits), 4 of 7481 training frames and 1 of 7518 testing "
        "frames present; 14994 listed frames absent (a subset?)"
    ]
    ids = {"000000", "000001", "000003", "000006"}
    want = {s: ids & standard(s) for s in ("train", "val")} | {"test": {"000000"}}
    assert frames_by_split(tmp_path / "store") == want


def test_complete_imagesets_is_named(kitti_root, tmp_path, capsys):
    rc, out, err = convert(capsys, kitti_root, tmp_path / "store")
    assert rc == 0, err
    assert lines_with(out, "splits: ") == [
        "splits: ImageSets/ of the dataset, 4 of 4 training frames and 1 of 1 testing frames present"
    ]


def test_imagesets_equal_to_the_standard_lists_take_the_frames_present(shared_data, tmp_path, capsys):
    """KITTI's own ImageSets/ (the standard lists) beside 8 + 3 frames: a partial download, converted."""
    kitti = shared_data / "kitti"
    rc, out, err = convert(capsys, kitti, tmp_path / "store")
    assert rc == 0, err
    assert lines_with(out, "splits: ") == [
        "splits: ImageSets/ of the dataset (the standard lists), 8 of 7481 training frames and 3 of 7518 "
        "testing frames present; 14988 listed frames absent (a subset?)"
    ]
    training = {p.stem for p in (kitti / "training" / "image_2").iterdir()}
    got = frames_by_split(tmp_path / "store")
    assert got["train"] == training & standard("train") and got["val"] == training & standard("val")
    assert got["test"] == {p.stem for p in (kitti / "testing" / "image_2").iterdir()}


def test_own_imagesets_naming_absent_frames_is_refused_with_a_hint(kitti_root, tmp_path, capsys):
    """A list of the dataset's own that names frames not on disk: refused (which frames are the val split is
    the list's to say), naming the list and how many; --skip-bad converts the rest and records them."""
    src = tmp_path / "kitti"
    shutil.copytree(kitti_root, src)
    val = src / "ImageSets" / "val.txt"
    val.write_text("000001\n000002\n000006\n000005\n")
    rc, out, err = convert(capsys, src, tmp_path / "store")
    assert rc == 1
    assert str(val) in err and "2 of its 4 frames" in err and "000002, 000005" in err
    assert "--split-lists" in err and "--skip-bad" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "store" / "manifest.json").exists()

    rc, out, err = convert(capsys, src, tmp_path / "skip", "--skip-bad")
    assert rc == 0, err
    assert "2 listed frames absent, recorded as skipped (--skip-bad)" in lines_with(out, "splits: ")[0]
    s = Store(tmp_path / "skip")
    assert [(k["split"], k["frame_id"]) for k in s.skipped] == [("val", "000002"), ("val", "000005")]
    assert frames_by_split(tmp_path / "skip")["val"] == {"000001", "000006"}
    assert "skipped 2 frames, for 1 reason:" in out
    assert "image_2/*.png: is missing: frame N is listed in the val split by" in out


def test_split_lists_folder(kitti_root, tmp_path, capsys):
    """--split-lists DIR replaces ImageSets/ and the standard lists: only the splits DIR lists."""
    lists = tmp_path / "lists"
    lists.mkdir()
    (lists / "train.txt").write_text("000000\n000001\n")
    (lists / "val.txt").write_text("000003\n")
    rc, out, err = convert(capsys, kitti_root, tmp_path / "store", "--split-lists", str(lists))
    assert rc == 0, err
    assert lines_with(out, "splits: ") == [
        f"splits: the lists in {lists}/, 3 of 3 training frames present",
        "splits: 1 frame on disk is in no split list and is not converted: training/000006",
    ]
    assert frames_by_split(tmp_path / "store") == {"train": {"000000", "000001"}, "val": {"000003"}}
    # a given list is the user's own: naming a frame that is not there is refused, naming the list
    (lists / "val.txt").write_text("000003\n000004\n")
    rc, out, err = convert(capsys, kitti_root, tmp_path / "other", "--split-lists", str(lists))
    assert rc == 1 and str(lists / "val.txt") in err and "1 of its 2 frames" in err
    # a split DIR has no list for, asked for by name
    rc, out, err = convert(capsys, kitti_root, tmp_path / "other", "--split-lists", str(lists), "--splits", "test")
    assert rc == 1 and f"{lists / 'test.txt'}: is missing" in err
    rc, out, err = convert(capsys, kitti_root, tmp_path / "other", "--split-lists", str(tmp_path / "nowhere"))
    assert rc == 1 and f"{tmp_path / 'nowhere'}: is not a folder of split lists" in err
    empty = tmp_path / "empty"
    empty.mkdir()
    rc, out, err = convert(capsys, kitti_root, tmp_path / "other", "--split-lists", str(empty))
    assert rc == 1 and f"{empty}: holds no split list" in err


def test_incomplete_frame_names_the_missing_file(kitti_root, tmp_path, capsys):
    """A frame with some of its files (an interrupted copy) is an error whatever its list, with the count."""
    src = tmp_path / "kitti"
    shutil.copytree(kitti_root, src, ignore=shutil.ignore_patterns("ImageSets"))
    (src / "training" / "velodyne" / "000003.bin").unlink()
    (src / "training" / "velodyne" / "000006.bin").unlink()
    rc, out, err = convert(capsys, src, tmp_path / "store")
    assert rc == 1
    assert f"{src / 'training' / 'velodyne' / '000003.bin'}: is missing" in err
    assert "1 more listed frames lack some of their files" in err and "--skip-bad" in err


# ---------------------------------------------------------------------------------------------------------
# --skip-bad: a summary, not a line per frame; the same in occdata info


def test_skip_bad_summarises_by_reason_and_info_says_the_same(kitti_root, tmp_path, capsys):
    src = tmp_path / "kitti"
    shutil.copytree(kitti_root, src)
    for frame_id, keep in (("000000", 5), ("000003", 9)):  # P2 cut to `keep` - 1 values: two messages, one reason
        calib = src / "training" / "calib" / f"{frame_id}.txt"
        lines = calib.read_text().splitlines()
        lines[2] = " ".join(lines[2].split()[:keep])
        calib.write_text("\n".join(lines) + "\n")
    velodyne = src / "training" / "velodyne" / "000001.bin"
    velodyne.write_bytes(velodyne.read_bytes()[:1000])
    rc, out, err = convert(capsys, src, tmp_path / "store", "--skip-bad")
    assert rc == 0, err
    summary = [
        "skipped 3 frames, for 2 reasons:",
        "  2  calib/*.txt: P2 must have 12 values, found N  (train/000000, train/000003)",
        "  1  velodyne/*.bin: holds 1000 bytes, not a multiple of 16 (4 float32 per point): truncated or not "
        "a scan  (val/000001)",
    ]
    assert out.splitlines()[-3:] == summary
    assert sum("000000" in line or "000003" in line for line in out.splitlines()) == 1  # not a line per frame
    s = Store(tmp_path / "store")
    assert [(k["split"], k["frame_id"]) for k in s.skipped] == [("train", "000000"), ("train", "000003"),
                                                               ("val", "000001")]  # fmt: skip
    assert str(velodyne) in s.skipped[2]["reason"]  # the manifest keeps every frame's full reason
    rc, out, _ = run(capsys, "info", str(tmp_path / "store"))
    assert rc == 0
    assert out.splitlines()[-3:] == ["skipped    " + summary[0].removeprefix("skipped "), *summary[1:]]


def test_summary_of_a_large_subset_is_a_few_lines():
    """14,991 missing frames (the issue's subset) and two bad ones: 3 reason lines, 5 ids each at most."""
    skipped = [
        {"split": "val" if i % 2 else "train", "frame_id": f"{i:06d}",
         "reason": str(InputError(f"/data/kitti/training/image_2/{i:06d}.png", "the file does not exist"))}
        for i in range(14991)
    ]  # fmt: skip
    skipped.append(
        {
            "split": "test",
            "frame_id": "000004",
            "reason": str(
                InputError("/data/kitti/testing/calib/000004.txt", "P2 must have 12 values, found 3", line=3)
            ),
        }
    )
    skipped.append({"split": "val", "segment": "segment-1", "frame_index": 7, "frame_id": "",
                    "reason": "segment-1.tfrecord: a record fails its CRC check"})  # fmt: skip
    lines = summarize_skipped(skipped)
    assert lines == [
        "14993 frames, for 3 reasons:",
        "  14991  image_2/*.png: the file does not exist  (train/000000, val/000001, train/000002, val/000003, "
        "train/000004, ... (14986 more))",
        "      1  calib/*.txt: P2 must have 12 values, found 3  (test/000004)",
        "      1  segment-1.tfrecord: a record fails its CRC check  (val/segment-1 frame index 7)",
    ]
    assert summarize_skipped([]) == []


# ---------------------------------------------------------------------------------------------------------
# label sets: readable names, described by occdata info


def test_labels_get_a_readable_name_listed_with_their_configuration(demo_store, tmp_path, capsys):
    store = tmp_path / "store"
    shutil.copytree(demo_store, store)
    rc, out, err = run(capsys, "labels", str(store), "--voxel-size", "0.2", "--no-progress")
    assert rc == 0, err
    assert "label set 'vox0.2' added" in out
    s = Store(store)
    assert sorted(s.label_sets) == ["default", "vox0.2"]
    grid = s.label_sets["vox0.2"].grid
    # the paper's KITTI extent [2, 46.8] x [-30.08, 30.08] x [-3, 1] grown to whole 0.2 m voxels
    assert grid.voxel_size == (0.2, 0.2, 0.2) and grid.shape == (224, 302, 20)
    rc, out, _ = run(capsys, "info", str(store))
    assert rc == 0
    assert (
        "labels     vox0.2: grid 224x302x20 of 0.2 m over x 2..46.8, y -30.2..30.2, z -3..1 m; depth LID 80 bins "
        "2..46.8 m; stride 4; rays from lidar" in out.splitlines()
    )
    assert "labels     default (default): grid 280x376x25 of 0.16 m over x 2..46.8, y -30.08..30.08" in out
    # the same configuration again: not made twice, whatever the name would be
    rc, out, _ = run(capsys, "labels", str(store), "--voxel-size", "0.2", "--no-progress")
    assert rc == 0 and "label set 'vox0.2' already there" in out
    rc, out, _ = run(capsys, "labels", str(store), "--no-progress")
    assert rc == 0 and "label set 'default' already there" in out
    assert sorted(Store(store).label_sets) == ["default", "vox0.2"]


def test_a_name_taken_by_another_configuration_gets_its_key(demo_store, tmp_path, capsys):
    store = tmp_path / "store"
    shutil.copytree(demo_store, store)
    # an older set named by hand "ud64", of SID bins, and one of the old default style, set-<key>
    assert run(capsys, "labels", str(store), "--label-set", "ud64", "--depth-mode", "SID", "--no-progress")[0] == 0
    old = LabelConfig(grid=LabelConfig.paper_default("kitti").grid, bins=DepthBins("LID", 80, 2.0, 40.0))
    old_name = f"set-{old.key}"
    rc, _, err = run(capsys, "labels", str(store), "--label-set", old_name, "--depth-max", "40", "--no-progress")
    assert rc == 0, err
    rc, out, err = run(capsys, "labels", str(store), "--depth-mode", "UD", "--num-bins", "64", "--no-progress")
    assert rc == 0, err
    want = LabelConfig(grid=old.grid, bins=DepthBins("UD", 64, 2.0, 46.8))
    assert f"label set 'ud64-{want.key[:8]}' added" in out
    s = Store(store)
    assert s.label_sets[f"ud64-{want.key[:8]}"].key == want.key and s.label_sets["ud64"].bins.mode == "SID"
    # an old set-<key> store still reads, is listed, and is found again by its configuration
    assert s.label_sets[old_name].key == old.key
    assert s.label(0, "voxel_occupancy", old_name).shape == (280, 376, 25)
    rc, out, _ = run(capsys, "info", str(store))
    assert f"labels     {old_name}: grid 280x376x25 of 0.16 m" in out and "depth LID 80 bins 2..40 m" in out
    rc, out, _ = run(capsys, "labels", str(store), "--depth-max", "40", "--no-progress")
    assert rc == 0 and f"label set {old_name!r} already there" in out


def test_readable_names_are_deterministic_valid_and_unique():
    paper = LabelConfig.paper_default("kitti")
    assert readable_name(paper, "kitti") == "paper"
    cases = {
        "vox0.2": dict(grid=VoxelGrid((2.0, -30.2, -3.0), (46.8, 30.2, 1.0), 0.2)),
        "x0to40_y-20to20": dict(grid=VoxelGrid((0.0, -20.0, -3.0), (40.0, 20.0, 1.0), 0.16)),
        "vox0.2x0.2x0.1": dict(grid=VoxelGrid((2.0, -30.2, -3.0), (46.8, 30.2, 1.0), (0.2, 0.2, 0.1))),
        "ud64": dict(bins=DepthBins("UD", 64, 2.0, 46.8)),
        "d1to60": dict(bins=DepthBins("LID", 80, 1.0, 60.0)),  # the paper's mode and bin count: not named
        "sid96_d1to60": dict(bins=DepthBins("SID", 96, 1.0, 60.0)),
        "s8_camerarays": dict(stride=8, ray_origin="camera"),
    }
    for want, change in cases.items():
        config = LabelConfig(**{**dict(grid=paper.grid, bins=paper.bins), **change})
        assert readable_name(config, "kitti") == want
    # many configurations: one name each, valid, the same every time
    configs = [
        LabelConfig(grid=VoxelGrid((2.0, -25.6 - v * k, -2.0), (59.6, 25.6 + v * k, 2.0), v),
                    bins=DepthBins(mode, n, 2.0, 59.6), stride=stride)
        for k in range(3) for v in (0.1, 0.16, 0.2) for mode in ("UD", "LID", "SID") for n in (64, 80)
        for stride in (4, 8)
    ]  # fmt: skip
    names = [readable_name(c, "waymo") for c in configs]
    assert len(set(names)) == len({c.key for c in configs}) == len(configs)
    assert names == [readable_name(c, "waymo") for c in configs]
    for name in names:
        assert check_label_set_name(name) == name
    # a name that would be too long is cut and carries the key
    grid = VoxelGrid((0.1234567891, -20.1234567891, -3.1234567891), (40.1234567891, 19.8765432109, 0.8765432109), 0.1)
    bins = DepthBins("SID", 77, 1.2345678912, 55.123456789)
    long = LabelConfig(grid=grid, bins=bins, stride=3, ray_origin="camera")
    name = readable_name(long, "kitti")
    assert len(name) <= 100 and name.endswith(long.key[:8]) and check_label_set_name(name) == name


# ---------------------------------------------------------------------------------------------------------
# a reader that closes stdout early


def _bash(command: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PATH": f"{OCCDATA.parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    return subprocess.run(["bash", "-c", command], capture_output=True, text=True, env=env, timeout=300, check=False)


def test_info_into_a_reader_that_closes_early_ends_quietly(demo_store):
    assert OCCDATA.is_file(), OCCDATA
    r = _bash(f"occdata info {demo_store} | head -1")
    assert r.returncode == 0 and r.stdout == f"store      {demo_store}\n"
    assert r.stderr == "", r.stderr
    # a reader gone before anything is written: the write fails, quietly, with the status of SIGPIPE
    r = _bash(f'occdata info {demo_store} | true; echo "occdata: ${{PIPESTATUS[0]}}"')
    assert r.stderr == "", r.stderr
    assert r.stdout == "occdata: 141\n"


def test_a_broken_pipe_that_is_not_stdout_is_not_hidden(demo_store):
    """Only stdout's reader going away is quiet: a BrokenPipeError with stdout healthy keeps its traceback."""
    code = (
        "import sys, occdata.cli.info as info, occdata.cli.main as m\n"
        "def run(args):\n    raise BrokenPipeError(32, 'a worker pipe')\n"
        "info.run = run\n"
        f"sys.exit(m.main(['info', {str(demo_store)!r}]))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=False)
    assert r.returncode == 1 and "BrokenPipeError" in r.stderr and "a worker pipe" in r.stderr


# ---------------------------------------------------------------------------------------------------------
# sample ids: occdata info --ids lists them, occdata show finds them (or says which are close)


def _listed(kitti_root: Path, name: str) -> list[str]:
    return (kitti_root / "ImageSets" / f"{name}.txt").read_text().split()


def test_info_ids_lists_the_sample_ids_one_a_line(demo_store, kitti_root, capsys):
    on_disk = {folder: sorted(p.stem for p in (kitti_root / folder / "image_2").iterdir()) for folder in FILES}
    rc, out, err = run(capsys, "info", str(demo_store), "--ids")
    assert rc == 0 and err == ""
    assert sorted(out.splitlines()) == sorted(on_disk["training"] + on_disk["testing"])  # nothing else on stdout
    for split in ("train", "val", "test"):
        rc, out, _ = run(capsys, "info", str(demo_store), "--ids", "--split", split)
        assert rc == 0 and sorted(out.splitlines()) == sorted(_listed(kitti_root, split))
    rc, out, _ = run(capsys, "info", str(demo_store), "--ids", "--split", "trainval")
    assert rc == 0 and sorted(out.splitlines()) == on_disk["training"]
    rc, out, _ = run(capsys, "info", str(demo_store), "--ids", "--split", "test", "--camera", "image_2")
    assert rc == 0 and out.splitlines() == on_disk["testing"]


def test_info_ids_refuses_an_unknown_split_or_camera_naming_the_known_ones(demo_store, capsys):
    rc, out, err = run(capsys, "info", str(demo_store), "--ids", "--split", "validation")
    assert rc == 1 and out == ""
    assert err.startswith("occdata info: error: ") and "no split 'validation' (it has: test, train, val)" in err
    rc, out, err = run(capsys, "info", str(demo_store), "--ids", "--camera", "FRONT")
    assert rc == 1 and out == "" and "no camera 'FRONT' (the store holds image_2)" in err
    rc, out, err = run(capsys, "info", str(demo_store), "--split", "val")  # a filter without --ids
    assert rc == 1 and out == "" and "give --ids with them" in err


def test_info_ids_into_a_reader_that_closes_early_ends_quietly(demo_store):
    r = _bash(f'occdata info {demo_store} --ids | head -1; echo "occdata: ${{PIPESTATUS[0]}}"')
    first, status = r.stdout.splitlines()
    assert r.stderr == "", r.stderr
    assert first in {"000000", "000001", "000003", "000006"} and status in {"occdata: 0", "occdata: 141"}
    r = _bash(f'occdata info {demo_store} --ids | true; echo "occdata: ${{PIPESTATUS[0]}}"')
    assert r.stderr == "" and r.stdout == "occdata: 141\n"


def test_show_names_the_splits_of_an_id_in_several_and_suggests_close_ids(demo_store, tmp_path, capsys):
    out_png = tmp_path / "f.png"
    rc, _, err = run(capsys, "show", str(demo_store), "000000", str(out_png))  # training 000000 and testing 000000
    assert rc == 1 and not out_png.exists()
    assert "frame '000000' is in splits test and train: give --split test or --split train" in err
    rc, out, err = run(capsys, "show", str(demo_store), "000000", str(out_png), "--split", "test")
    assert rc == 0 and out_png.is_file() and "frame 000000 (test)" in out, err
    rc, _, err = run(capsys, "show", str(demo_store), "00003", str(tmp_path / "g.png"))  # a digit short
    assert rc == 1 and "has no frame '00003'; did you mean 000003, " in err
    rc, _, err = run(capsys, "show", str(demo_store), "000003", str(tmp_path / "g.png"), "--split", "val")
    assert rc == 1 and "has no frame '000003' in split 'val'; it is in split train" in err
    rc, _, err = run(capsys, "show", str(demo_store), "cat", str(tmp_path / "g.png"))
    assert rc == 1 and "has no frame 'cat'; 'occdata info STORE --ids' lists them" in err
    assert not (tmp_path / "g.png").exists()


def test_show_help_says_what_a_waymo_id_is_with_cameras(capsys):
    with pytest.raises(SystemExit):
        main(["show", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "<segment>/<timestamp>/<CAMERA> in a store converted with --cameras" in text
    assert "occdata info STORE --ids" in text


def test_another_source_into_a_finished_store_says_what_it_holds(demo_store, kitti_root, tmp_path, capsys):
    """A copy of the sample elsewhere (same frame ids) and a subset of other frames: both are refused naming
    the source the store holds and the one this run converts; the store is left as it was."""
    store = tmp_path / "store"
    shutil.copytree(demo_store, store, symlinks=True)
    manifest = (store / "manifest.json").read_bytes()
    held = Store(demo_store).manifest["extra"]["source"]
    assert held == str(kitti_root.resolve())
    other = tmp_path / "kitti"
    shutil.copytree(kitti_root, other)
    subset = tmp_path / "subset"
    link_frame(kitti_root, subset, "training", "000001", as_id="000002")
    for src in (other, subset):
        rc, out, err = convert(capsys, src, store)
        assert rc == 1, out
        assert err == (
            f"occdata convert: error: {store} holds a finished conversion of {held} (kitti); this run converts "
            f"{src.resolve()} (kitti); use --overwrite to replace it\n"
        )
        assert (store / "manifest.json").read_bytes() == manifest
    rc, out, err = convert(capsys, kitti_root, store)  # the same source: nothing to do
    assert rc == 0 and "0 frames written" in out, err
    rc, _, err = convert(capsys, other, store, "--overwrite")
    assert rc == 0 and Store(store).manifest["extra"]["source"] == str(other.resolve()), err


# ---------------------------------------------------------------------------------------------------------
# a sample with no LiDAR point in view is named by convert and info, not silent


def test_a_scan_with_points_behind_the_camera_only_is_named(kitti_root, tmp_path, capsys):
    """Real frame 000003 with its scan cut to the points behind the car (velodyne x < -1 m, 52k of 113k):
    its depth index has no point and its grid is all unknown; convert and info name it, the others not."""
    import numpy as np

    src = tmp_path / "kitti"
    shutil.copytree(kitti_root, src)
    velodyne = src / "training" / "velodyne" / "000003.bin"
    scan = np.fromfile(velodyne, dtype=np.float32).reshape(-1, 4)
    behind = scan[scan[:, 0] < -1.0]
    assert 0 < len(behind) < len(scan)
    behind.tofile(velodyne)
    store = tmp_path / "store"
    rc, out, err = convert(capsys, src, store)
    assert rc == 0, err
    named = [
        "1 sample with no LiDAR point in view:",
        "  1  label set default: depth index all -1, voxel grid all unknown  (train/000003)",
    ]
    assert out.splitlines()[-2:] == named
    s = Store(store)
    assert s.empty_views == [
        {"split": "train", "frame_id": "000003", "label_set": "default", "empty": ["depth_index", "voxel_occupancy"]}
    ]
    for i in range(len(s)):  # what was recorded is what the stored labels say
        empty = not (s.label(i, "depth_index") >= 0).any() and not (s.label(i, "voxel_occupancy") >= 0).any()
        assert empty == (s.frame_id(i) == "000003" and s.column("split")[i] == "train")
    rc, out, _ = run(capsys, "info", str(store))
    assert rc == 0 and out.splitlines()[-2:] == ["empty view " + named[0], named[1]]
    # a resumed conversion (manifest lost) finds it again in its part
    (store / "manifest.json").unlink()
    rc, out, err = convert(capsys, src, store)
    assert rc == 0 and "3 parts already done" in out, err
    assert Store(store).empty_views == s.empty_views
