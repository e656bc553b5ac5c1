"""A training loop's fit (issue 11): labels only on image content, new augmentations under any sampler, DDP,
and the public API a user guesses. On the shipped real KITTI frames."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from gloo_ranks import run_ranks
from reference_labels import ref_depth_index_map
from stage_calls import depth_index_of
from torch.utils.data import DataLoader, DistributedSampler, RandomSampler

import occdata
from occdata.converters.kitti.convert import convert_kitti
from occdata.geometry import invert, transform_points
from occdata.geometry.camera import full_extent
from occdata.labels import frustum_occupancy
from occdata.labels.frustum_torch import frustum_occupancy_batch
from occdata.labels.image_content import valid_cells, valid_pixels
from occdata.sample import Image
from occdata.transforms import Compose, RandomCropScale, RandomFlip, Resize

TRAINVAL = ("000000", "000001", "000003", "000006")


@pytest.fixture(scope="module")
def store_root(kitti_root, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("training_loop") / "store"
    convert_kitti(kitti_root, root, workers=1, progress=False)
    return root


def zoom_out(p: float = 1.0) -> Compose:
    """Flip and the crop of GUPNet with a wide scale, so that most windows reach past the image."""
    return Compose([RandomFlip(p=0.5), RandomCropScale(scale=0.6, shift=0.15, p=p)])


# --- 1. labels only where the image shows the source image ----------------------------------------------


def _pixel_map(raw_K: np.ndarray, sample: dict) -> np.ndarray:
    """Raw pixel -> sample pixel (3, 3), from the two intrinsics alone: K' = M K without a flip, and
    K' = A F K diag(-1, 1, 1) with M = A F after one (F the pixel flip), so M = K' diag(-1, 1, 1) K^-1."""
    flipped = np.linalg.det(sample["lidar_to_frame"][:3, :3]) < 0
    return sample["K"] @ np.diag([-1.0 if flipped else 1.0, 1.0, 1.0]) @ np.linalg.inv(raw_K)


def test_no_depth_label_in_padding_and_the_rule_written_out(store_root):
    """A point labels only if the centre of the pixel it falls in maps back onto a source pixel: the labels
    equal a loop over the points with that rule; all-padding cells are -1, cells inside are unchanged."""
    plain = occdata.OccDataset(store_root, "trainval")
    ds = occdata.OccDataset(
        store_root,
        "trainval",
        transforms=zoom_out(),
        fields=("image", "depth_index", "frustum_occupancy", "image_valid", "valid_cells", "points"),
    )
    config = ds.label_config
    padding_cells = straddling = would_have_labelled = 0
    for epoch in range(3):
        for i in range(len(ds)):
            s = ds.load_numpy(i, epoch=epoch)
            raw = plain.load_numpy(i, epoch=0)
            h_raw, w_raw = raw["image_size"]
            h, w = s["image_size"]
            M = _pixel_map(raw["K"], s)
            points_cam = transform_points(invert(s["cam_to_frame"]), s["points"][:, :3])
            # the rule, written out: output pixel centre -> source coordinates inside the source image
            hom = points_cam @ s["K"].T
            with np.errstate(divide="ignore", invalid="ignore"):
                u, v = hom[:, 0] / hom[:, 2], hom[:, 1] / hom[:, 2]
            c, r = np.floor(u + 0.5), np.floor(v + 0.5)
            src = np.linalg.inv(M) @ np.stack([c, r, np.ones_like(c)])
            inside = (src[0] >= -0.5) & (src[0] < w_raw - 0.5) & (src[1] >= -0.5) & (src[1] < h_raw - 0.5)
            b = config.bins
            kept = points_cam[inside]
            expected = ref_depth_index_map(  # the bins are tested elsewhere: here, which points count
                kept, s["K"], (h, w), config.stride, b.mode, b.num_bins, b.depth_min, b.depth_max, b.index(kept[:, 2])
            )
            np.testing.assert_array_equal(s["depth_index"], expected)
            np.testing.assert_array_equal(s["frustum_occupancy"], frustum_occupancy(expected, b.num_bins))
            # the masks: pixel centres that map onto the source image; cells with at least one such pixel
            cols, rows = np.meshgrid(np.arange(w), np.arange(h))
            back = np.linalg.inv(M) @ np.stack([cols.ravel(), rows.ravel(), np.ones(h * w)])
            image_valid = (
                (back[0] >= -0.5) & (back[0] < w_raw - 0.5) & (back[1] >= -0.5) & (back[1] < h_raw - 0.5)
            ).reshape(h, w)
            np.testing.assert_array_equal(s["image_valid"], image_valid)
            hf, wf = s["depth_index"].shape
            padded = np.zeros((hf * 4, wf * 4), bool)
            padded[:h, :w] = image_valid
            blocks = padded.reshape(hf, 4, wf, 4)
            np.testing.assert_array_equal(s["valid_cells"], blocks.any(axis=(1, 3)))
            # padding is black in the warped image (bilinear: a valid pixel is at least half image)
            assert s["image"][~image_valid].max(initial=0) <= s["image"][image_valid].max()
            assert not (s["depth_index"][~s["valid_cells"]] >= 0).any()
            # cells entirely inside are what the whole-image rule gives
            unrestricted = depth_index_of(s["points"][:, :3], s["K"], (h, w), s["cam_to_frame"], config)
            full_cells = blocks.all(axis=(1, 3))
            np.testing.assert_array_equal(s["depth_index"][full_cells], unrestricted[full_cells])
            padding_cells += int((~s["valid_cells"]).sum())
            straddling += int((s["valid_cells"] & ~full_cells).sum())
            would_have_labelled += int((unrestricted[~s["valid_cells"]] >= 0).sum())
    # not vacuous: the zoom-outs made padding, and the old rule labelled thousands of its cells
    assert padding_cells > 10_000 and straddling > 100 and would_have_labelled > 1_000


def test_padding_pixels_are_black_in_a_warp_of_a_white_image():
    """image_valid against cv2's own warp: a white source warped by the extent's affine map."""
    from occdata.sample import Camera, Image
    from occdata.transforms.functional import affine

    size = (375, 1242)
    K = np.array([[721.5, 0, 609.6], [0, 721.5, 172.9], [0, 0, 1]])
    image, camera = Image(np.full(size + (3,), 255, np.uint8)), Camera(K, np.eye(4), size, full_extent(size))
    for a, b, c in ((0.6, 300.0, 120.0), (1.3, -200.0, 60.0), (0.8, 10.5, 0.25)):
        A = np.array([[a, 0, b], [0, a, c], [0, 0, 1.0]])
        warped, moved = affine(image, A, (384, 1280)).pixels, affine(camera, A, (384, 1280))
        valid = valid_pixels(moved.source_extent, (384, 1280))
        assert valid.any() and (~valid).any()
        assert warped[valid].min() >= 127  # at least half the source pixel
        assert warped[~valid].max() <= 128  # at most half
        assert (warped[~valid] == 0).mean() > 0.95


def test_valid_cells_with_a_stride_that_does_not_divide_the_image():
    extent = np.array([4.4, -0.5, 9.5, 4.6])  # columns 5..9, rows 0..4 valid
    image = valid_pixels(extent, (7, 10))
    assert image.sum() == 5 * 5 and image[:5, 5:].all() and not image[:, :5].any() and not image[5:].any()
    cells = valid_cells(extent, (7, 10), 4)
    assert cells.shape == (2, 3)
    np.testing.assert_array_equal(cells, np.array([[False, True, True], [False, True, True]]))


def test_masks_without_augmentation_are_all_true_and_collate(store_root):
    ds = occdata.OccDataset(store_root, "trainval", fields=("depth_index", "image_valid", "valid_cells"))
    s = ds[0]
    assert s["image_valid"].dtype == torch.bool and s["image_valid"].all()
    assert s["valid_cells"].shape == s["depth_index"].shape and s["valid_cells"].all()
    aug = occdata.OccDataset(
        store_root,
        "trainval",
        transforms=Compose([RandomFlip(), Resize((400, 1280))]),
        fields=("image", "depth_index", "image_valid", "valid_cells"),
    )
    batch = aug.collate([aug[(0, i)] for i in range(4)])
    assert batch["image_valid"].shape == (4, 400, 1280) and batch["image_valid"].dtype == torch.bool
    assert batch["valid_cells"].shape == (4, 100, 320)
    # Resize to 400 rows of a 1242 x 375 image (scale 1.03, 386.5 rows) pads a few rows top and bottom
    assert not batch["image_valid"][:, 0].any() and batch["image_valid"][:, 200].all()


# --- 2. new augmentations each epoch under any sampler; EpochSampler reproducible -------------------------


def _crops_by_epoch(ds, make_sampler, workers: int, persistent: bool, epochs: int = 3) -> list[dict]:
    sampler = make_sampler(ds)
    loader = DataLoader(
        ds,
        batch_size=2,
        sampler=sampler,
        num_workers=workers,
        persistent_workers=persistent,
        collate_fn=ds.collate,
    )
    out = []
    for epoch in range(epochs):
        if hasattr(sampler, "set_epoch"):
            sampler.set_epoch(epoch)
        out.append({fid: b["K"][j].clone() for b in loader for j, fid in enumerate(b["frame_id"])})
    return out


SAMPLERS = {
    "RandomSampler": lambda ds: RandomSampler(ds),
    "DistributedSampler": lambda ds: DistributedSampler(ds, num_replicas=1, rank=0, shuffle=True, seed=0),
    "EpochSampler": lambda ds: occdata.EpochSampler(ds, shuffle=True, seed=0),
}


@pytest.mark.parametrize("workers,persistent", [(0, False), (2, False), (2, True)], ids=["0w", "2w", "2w-persist"])
@pytest.mark.parametrize("sampler", list(SAMPLERS))
def test_every_sampler_gives_new_crops_each_epoch(store_root, sampler, workers, persistent):
    # objects only: the crop is drawn from the image size, so no pixels need reading; K records the crop
    ds = occdata.OccDataset(store_root, "trainval", transforms=zoom_out(), fields=("objects",))
    epochs = _crops_by_epoch(ds, SAMPLERS[sampler], workers, persistent)
    for fid in TRAINVAL:
        ks = [e[fid] for e in epochs]
        assert all(not torch.equal(ks[a], ks[b]) for a, b in ((0, 1), (0, 2), (1, 2))), fid
    if sampler == "EpochSampler":
        again = _crops_by_epoch(ds, SAMPLERS[sampler], workers, persistent)
        for a, b in zip(epochs, again, strict=True):
            assert a.keys() == b.keys() and all(torch.equal(a[f], b[f]) for f in a)
        # and what a single process draws for (epoch, i), in any worker layout
        for epoch, crops in enumerate(epochs):
            for i in range(len(ds)):
                s = ds[(epoch, i)]
                assert torch.equal(crops[s["frame_id"]], s["K"])


def test_plain_indices_are_reproducible_after_manual_seed(store_root):
    ds = occdata.OccDataset(store_root, "trainval", transforms=zoom_out(), fields=("objects",))
    runs = []
    for _ in range(2):
        torch.manual_seed(123)
        runs.append(_crops_by_epoch(ds, SAMPLERS["RandomSampler"], 2, False, epochs=2))
    for a, b in zip(*runs, strict=True):
        assert all(torch.equal(a[f], b[f]) for f in a)


# --- 3. EpochSampler with DistributedSampler's semantics, and two processes ----------------------------


@pytest.mark.parametrize("n,replicas,drop_last", [(4, 2, False), (5, 2, False), (5, 2, True), (3, 4, False)])
def test_epoch_sampler_shards_like_distributed_sampler(n, replicas, drop_last):
    data = list(range(n))
    for shuffle in (True, False):
        shards = [
            list(occdata.EpochSampler(data, shuffle, 7, num_replicas=replicas, rank=r, drop_last=drop_last))
            for r in range(replicas)
        ]
        ref = [
            DistributedSampler(data, num_replicas=replicas, rank=r, shuffle=False, drop_last=drop_last)
            for r in range(replicas)
        ]
        assert [len(s) for s in shards] == [len(s) for s in ref]
        assert len({len(s) for s in shards}) == 1
        order = np.random.default_rng([7, 0]).permutation(n) if shuffle else np.arange(n)
        for r, (shard, dist) in enumerate(zip(shards, ref, strict=True)):
            assert all(e == 0 for e, _ in shard)
            assert [i for _, i in shard] == [int(order[j]) for j in dist], r
        union = [i for s in shards for _, i in s]
        if drop_last:
            assert len(set(union)) == len(union) == n - n % replicas
        else:
            assert set(union) == set(range(n)) and len(union) == -(-n // replicas) * replicas


def test_epoch_sampler_is_a_distributed_sampler():
    """Lightning keeps a sampler that is a DistributedSampler; it wraps (and shards again) any other."""
    assert isinstance(occdata.EpochSampler(list(range(3))), DistributedSampler)


def _ddp_rank(rank: int, world: int, store: str, out: str) -> None:
    ds = occdata.OccDataset(store, "trainval", transforms=zoom_out(), fields=("objects",))
    sampler = occdata.EpochSampler(ds, shuffle=True, seed=5)  # rank and world size from torch.distributed
    loader = DataLoader(ds, batch_size=1, sampler=sampler, collate_fn=ds.collate)
    mine = []
    for epoch in range(2):
        sampler.set_epoch(epoch)
        for batch in loader:
            mine.append([epoch, int(batch["index"][0]), batch["K"][0].tolist()])
    gathered = [None] * world
    torch.distributed.all_gather_object(gathered, mine)
    if rank == 0:
        Path(out).write_text(json.dumps({"world": sampler.num_replicas, "ranks": gathered}))


def test_two_processes_share_the_epoch_and_its_augmentations(store_root, tmp_path):
    out = tmp_path / "ddp.json"
    run_ranks(_ddp_rank, 2, str(store_root), str(out))
    result = json.loads(out.read_text())
    assert result["world"] == 2
    ds = occdata.OccDataset(store_root, "trainval", transforms=zoom_out(), fields=("objects",))
    position = {int(row): i for i, row in enumerate(ds.indices)}
    for epoch in range(2):
        shards = [[(idx, k) for e, idx, k in rank if e == epoch] for rank in result["ranks"]]
        assert [len(s) for s in shards] == [2, 2]
        assert sorted(idx for s in shards for idx, _ in s) == sorted(int(i) for i in ds.indices)
        for shard in shards:
            for idx, k in shard:  # each rank's sample is the one a single process draws for (epoch, i)
                np.testing.assert_array_equal(np.float32(k), ds[(epoch, position[idx])]["K"].numpy())


# --- 4. the API a user guesses ---------------------------------------------------------------------------


def test_top_level_imports():
    from occdata import EpochSampler, OccDataset

    assert OccDataset is occdata.dataset.OccDataset and EpochSampler is occdata.dataset.EpochSampler
    assert occdata.transforms.Compose is Compose


def test_unknown_class_is_an_error_listing_the_known_ones(store_root):
    with pytest.raises(ValueError, match=r"unknown class 'car' \(did you mean 'Car'\?\).*Car, Van, Truck"):
        occdata.OccDataset(store_root, "trainval", classes=("car",))
    with pytest.raises(ValueError, match="Pedestrain.*did you mean 'Pedestrian'"):
        occdata.OccDataset(store_root, "trainval", classes=("Car", "Pedestrain"))
    ds = occdata.OccDataset(store_root, "trainval", classes=("Tram", "Van"))  # known to KITTI, maybe absent here
    assert ds.classes == ("Tram", "Van")


def test_a_one_argument_transform_works_and_others_fail_at_construction(store_root):
    def brighten(sample):  # a transform of the typed sample's Image leaf (occdata.sample)
        pixels = sample["image"].pixels
        return {**sample, "image": Image(np.minimum(pixels.astype(np.int16) + 10, 255).astype(np.uint8))}

    ds = occdata.OccDataset(store_root, "trainval", transforms=brighten, fields=("image",))
    plain = occdata.OccDataset(store_root, "trainval", fields=("image",))
    np.testing.assert_array_equal(
        ds[0]["image"].numpy(), np.minimum(plain[0]["image"].numpy().astype(np.int16) + 10, 255)
    )
    with pytest.raises(TypeError, match=r"calls its transforms as transform\(sample, rng\)"):
        occdata.OccDataset(store_root, "trainval", transforms=lambda: None)
    with pytest.raises(TypeError, match="must be callable"):
        occdata.OccDataset(store_root, "trainval", transforms=[RandomFlip()])


def test_the_readme_lists_every_key_a_sample_carries(store_root):
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    fields = [f for f in occdata.dataset.ALL_FIELDS]
    ds = occdata.OccDataset(store_root, "trainval", transforms=zoom_out(), fields=fields)
    keys = set(ds[(0, 0)]) | set(ds.collate([ds[(0, i)] for i in range(2)]))
    missing = sorted(k for k in keys if f"`{k}`" not in readme)
    assert not missing, f"README.md does not describe {missing}"


# --- 7. frustum occupancy where training runs --------------------------------------------------------


def test_frustum_from_a_batch_equals_the_field(store_root):
    fields = ("depth_index", "frustum_occupancy")
    ds = occdata.OccDataset(store_root, "trainval", transforms=zoom_out(), fields=fields)
    batch = ds.collate([ds[(1, i)] for i in range(4)])
    num_bins = ds.label_config.bins.num_bins
    made = frustum_occupancy_batch(batch["depth_index"], num_bins)
    assert made.dtype == torch.int8 and made.shape == batch["frustum_occupancy"].shape
    assert torch.equal(made, batch["frustum_occupancy"])
    one = frustum_occupancy_batch(batch["depth_index"][2].t().contiguous().t(), num_bins)  # a strided view
    assert torch.equal(one, batch["frustum_occupancy"][2])
    assert "frustum_occupancy" not in occdata.dataset.DEFAULT_FIELDS
    with pytest.raises(ValueError, match=r"\[-1, 80\)"):
        frustum_occupancy_batch(torch.full((2, 3), 80, dtype=torch.int16), num_bins)


@pytest.mark.skipif(os.environ.get("CUDA_VISIBLE_DEVICES") == "" or not torch.cuda.is_available(), reason="no GPU")
def test_frustum_on_the_gpu(store_root):
    di = torch.tensor([[[-1, 0, 3], [79, 5, -1]]], dtype=torch.int16)
    assert torch.equal(frustum_occupancy_batch(di.cuda(), 80).cpu(), frustum_occupancy_batch(di, 80))
