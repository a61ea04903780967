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
