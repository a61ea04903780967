"""The PyTorch loader serves (rgb, scan, mask, labels) from generated shards."""

import pytest
import torch

from ncl.data import FrameDataset


def test_loader_shapes_and_types(tiny_dataset):
    root, manifest = tiny_dataset
    ds = FrameDataset(root)
    assert len(ds) == manifest["total_samples"]
    item = ds[0]
    assert item["rgb"].shape == (3, 48, 64) and item["rgb"].dtype == torch.float32
    assert 0.0 <= item["rgb"].min() and item["rgb"].max() <= 1.0
    assert item["scan"].shape == (360,) and item["mask"].dtype == torch.int64
    assert torch.equal(item["mask"], (item["labels"] == 1).long())
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=8)))
    assert batch["rgb"].shape == (8, 3, 48, 64) and batch["scan"].shape == (8, 360)


def test_filter_by_domain_and_errors(tiny_dataset):
    root, _ = tiny_dataset
    lab = FrameDataset(root, domains=["lab"], preload=True)
    assert len(lab) == 30 and {lab[i]["domain"] for i in range(len(lab))} == {"lab"}
    with pytest.raises(KeyError, match="warehouse"):
        FrameDataset(root, domains=["warehouse"])
    with pytest.raises(IndexError):
        lab[30]
    assert len(FrameDataset(root, domains="office, lab")) == 60
    first = FrameDataset(root, shards=[2])
    assert len(first) == 15 and first[0]["shard"] == 2 and first[0]["domain"] == "lab"
    with pytest.raises(KeyError, match="shards"):
        FrameDataset(root, shards=[9])
    with pytest.raises(FileNotFoundError, match="manifest"):
        FrameDataset(root / "nope")


def test_flip_mirrors_the_scan_with_the_image():
    """A beam's hit point projects to column u; in the mirrored scene the mirrored beam's hit
    projects to column W-1-u — so flipping the image must mirror the scan too."""
    import numpy as np

    from envs.specs import CameraConfig, LidarConfig
    from ncl.data import flip_frame, mirror_scan

    cam, lidar = CameraConfig(), LidarConfig()
    rng = np.random.default_rng(0)
    scan = rng.uniform(0.5, 4.5, lidar.num_beams).astype(np.float32)
    ang = lidar.angles

    def hits(ranges):
        x, y = lidar.mount_xy
        return np.c_[x + ranges * np.cos(ang), y + ranges * np.sin(ang), np.full_like(ranges, lidar.height)]

    rgb = rng.integers(0, 255, (cam.height, cam.width, 3), dtype=np.uint8)
    mask = rng.integers(0, 2, (cam.height, cam.width), dtype=np.uint8)
    f_rgb, f_scan, f_mask = flip_frame(rgb, scan, mask)
    assert np.array_equal(f_rgb, rgb[:, ::-1]) and np.array_equal(f_mask, mask[:, ::-1])
    assert np.array_equal(mirror_scan(f_scan), scan)  # an involution
    p, pf = hits(scan.astype(float)), hits(f_scan.astype(float))
    seen = cam.sees(p)
    assert seen.sum() > 50
    (u, _), (uf, _) = cam.project(p)[0].T, cam.project(pf)[0].T
    # mirrored beam j = -i hits the mirror image of beam i's point
    idx = (-np.arange(lidar.num_beams)) % lidar.num_beams
    assert np.allclose(uf[idx][seen], cam.width - 1 - u[seen], atol=1e-6)
    # torch tensors flip the same way
    t_rgb, t_scan, t_mask = flip_frame(
        torch.from_numpy(rgb).permute(2, 0, 1), torch.from_numpy(scan), torch.from_numpy(mask)
    )
    assert torch.equal(t_scan, torch.from_numpy(f_scan)) and torch.equal(t_mask, torch.from_numpy(f_mask))


def test_frame_arrays_group_frames_by_building(tiny_dataset):
    from ncl.data import FrameArrays

    root, manifest = tiny_dataset
    fa = FrameArrays(root, domains="lab")
    assert len(fa) == 30 and fa.resolution == (64, 48) and set(fa.domain) == {"lab"}
    assert sum(len(v) for v in fa.buildings.values()) == 30 and len(fa.buildings) == 2
    assert fa.labels.shape == (30, 48, 64) and fa.mask.max() == 1
