"""Weights round-trip through safetensors with their config; bad files are clear errors."""

from __future__ import annotations

import json

import pytest
import torch
from ncl_helpers import tiny_model

from ncl.weights import load, provenance, save


def test_round_trip_rebuilds_the_same_model(tmp_path):
    torch.manual_seed(0)
    model = tiny_model("ncl")
    path = save(model, tmp_path / "m.safetensors", {"seed": 0, "command": "test"})
    again = load(path)
    assert again.config == model.config
    for (k, a), (_, b) in zip(model.state_dict().items(), again.state_dict().items()):
        assert torch.equal(a, b), k
    assert provenance(path) == {"seed": 0, "command": "test"}
    assert path.read_bytes()[:8] != b"PK\x03\x04"  # not a (pickled) torch zip


def test_corrupt_and_foreign_files_are_errors(tmp_path):
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x00garbage" * 10)
    with pytest.raises(ValueError, match="not a valid safetensors"):
        load(bad)
    from safetensors.torch import save_file

    foreign = tmp_path / "foreign.safetensors"
    save_file({"x": torch.zeros(2)}, str(foreign))
    with pytest.raises(ValueError, match="no model config"):
        load(foreign)
    with pytest.raises(FileNotFoundError, match="shipped"):
        load("no-such-method")
    with pytest.raises(ValueError, match=".safetensors"):
        save(tiny_model("ncl"), tmp_path / "m.pt")


def test_truncated_file_is_an_error(tmp_path):
    path = save(tiny_model("vision"), tmp_path / "v.safetensors")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="not a valid safetensors"):
        load(path)


def test_config_mismatch_is_an_error(tmp_path):
    path = save(tiny_model("ncl"), tmp_path / "n.safetensors")
    from safetensors import safe_open
    from safetensors.torch import save_file

    with safe_open(str(path), framework="pt") as f:
        tensors = {k: f.get_tensor(k) for k in f.keys()}
        meta = f.metadata()
    cfg = json.loads(meta["config"])
    cfg["channels"] = 16
    save_file(tensors, str(path), metadata={**meta, "config": json.dumps(cfg)})
    with pytest.raises(ValueError, match="does not match its config"):
        load(path)


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_non_finite_weights_are_refused(tmp_path, value):
    from envs.config import ConfigError

    torch.manual_seed(0)
    model = tiny_model("ncl")
    with torch.no_grad():
        for p in model.parameters():
            p.fill_(value)
    path = save(model, tmp_path / "diverged.safetensors")
    with pytest.raises(ConfigError, match=r"tensor '.*' \(and \d+ more tensors\) holds NaN or infinite values") as err:
        load(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_a_config_that_is_not_json_is_an_error(tmp_path):
    from safetensors.torch import save_file

    from envs.config import ConfigError

    path = tmp_path / "m.safetensors"
    save_file({"x": torch.zeros(2)}, str(path), metadata={"config": "{", "format": "ncl-nav/1"})
    with pytest.raises(ConfigError, match="model config is not valid JSON"):
        load(path)
