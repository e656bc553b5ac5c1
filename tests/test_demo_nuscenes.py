"""``occdata demo OUT --source nuscenes``: a simulated set in the official layout, converted, drawn, loaded, and a
simulated detector's results file scored whole and per camera."""

from __future__ import annotations

import re

import numpy as np

from occdata.cli.main import main
from occdata.eval.nuscenes_files import read_nuscenes_results
from occdata.eval.nuscenes_store import ground_truth
from occdata.store import Store


def test_demo_on_a_simulated_nuscenes_set(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", str(out), "--source", "nuscenes", "--epochs", "1"]) == 0
    printed = capsys.readouterr().out
    store = Store(out / "store")
    assert store.dataset == "nuscenes" and (out / "nuscenes" / "v1.0-mini").is_dir()
    # the pictures: the first key frame of each split, its six cameras, stored and augmented
    names = sorted(p.name for p in out.glob("*.png") if p.name != "batch.png")
    assert len(names) == 2 * 6 * 2
    for split in ("mini_train", "mini_val"):
        tokens = {n.split("_")[2] for n in names if n.startswith(split + "_")}
        assert len(tokens) == 1
        ids = np.asarray(store.column("frame_id")).astype(str)
        first = ids[np.asarray(store.column("split")).astype(str) == split][0].split("/")[0]
        assert tokens == {first}
    assert (out / "batch.png").is_file()
    # the results file holds one box per annotation a camera shows, in the global frame; both scores printed
    truth = ground_truth(store, "mini_val")
    pred, _ = read_nuscenes_results(out / "results.json", truth.sample_tokens)
    assert f"a simulated detector's {len(pred)} boxes on mini_val" in printed
    assert f"{len(truth.sample_tokens)} samples of split 'mini_val': {len(truth.boxes)} ground-truth boxes" in printed
    assert "cameras CAM_FRONT:" in printed
    maps = [float(m) for m in re.findall(r"^mAP: ([0-9.]+)$", printed, re.M)]
    assert len(maps) == 2 and all(0.2 < m < 1 for m in maps)
    # a second run reuses the simulated set and the store
    assert main(["demo", str(out), "--source", "nuscenes", "--epochs", "1"]) == 0
    again = capsys.readouterr().out
    assert "wrote a simulated nuScenes set" not in again and "2 parts were there already" in again
