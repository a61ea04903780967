"""Where the segmenters run: cpu, cuda, auto — and a clear error where CUDA is asked for but absent."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from ncl_helpers import easy_frames, tiny_model

from envs.config import ConfigError
from ncl.adapt import AdaptConfig, adapt, model_device
from ncl.devices import resolve_device


def test_auto_is_cuda_only_where_torch_sees_one():
    assert resolve_device("auto") == ("cuda" if torch.cuda.is_available() else "cpu")
    assert resolve_device("cpu") == "cpu"


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_cuda_without_a_gpu_is_a_one_line_error_naming_the_choices():
    with pytest.raises(ConfigError, match="sees no CUDA device here; valid: cpu, auto"):
        resolve_device("cuda")


def test_an_unknown_device_names_the_valid_ones():
    with pytest.raises(ConfigError, match="device = 'tpu' is not one of: cpu, cuda, auto"):
        resolve_device("tpu")


def test_adaptation_and_prediction_follow_the_models_device():
    rgb, scan, mask = easy_frames(3)
    torch.manual_seed(0)
    model = tiny_model("ncl").to(resolve_device("auto"))
    adapted = adapt(model, rgb[:1], scan[:1], mask[:1], AdaptConfig(epochs=2))
    assert adapted.device == model_device(model)
    pred = adapted.predict(rgb[1:], scan[1:])
    assert pred.dtype == np.uint8 and pred.shape == mask[1:].shape  # back on the CPU as numpy
    probs = adapted.probabilities(rgb[1:], scan[1:])
    assert np.allclose(probs.sum(1), 1.0, atol=1e-5)
