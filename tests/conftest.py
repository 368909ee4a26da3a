"""Shared pytest configuration: tests are seeded, fast and need no network."""

from __future__ import annotations

import os

import pytest

# One thread keeps timings stable and avoids oversubscription on the 2-core CI machine.
os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture(scope="session")
def model_path(tmp_path_factory):
    """A small untrained ``conv`` tiny model file (96 x 128 input, 300 vertices), seeded."""
    import torch

    from lightproto.features import build_backend
    from lightproto.modelfile import save_model_file
    from lightproto.prototypes import PrototypeBank
    from lightproto.training import TrainConfig, build_model_file

    torch.manual_seed(0)
    backend = build_backend("conv", {"preset": "tiny", "input_size": [96, 128]})
    bank = PrototypeBank.default(feature_dim=backend.feature_dim, n_vertices=300)
    path = tmp_path_factory.mktemp("tiny_model") / "m.pt"
    save_model_file(path, build_model_file(backend, bank, TrainConfig(data=("unused",)), {}))
    return path
