"""Shared pytest configuration: tests are seeded, fast and need no network."""

from __future__ import annotations

import os

import pytest

# One thread keeps timings stable and avoids oversubscription on the 2-core CI machine.
os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture(scope="session")
def model_path(tmp_path_factory):
    """A small untrained ``conv`` tiny model file (96 x 128 input, 300 vertices), seeded."""
    from lightproto.testing.models import write_tiny_model

    return write_tiny_model(
        tmp_path_factory.mktemp("tiny_model") / "m.pt", input_size=(96, 128), n_vertices=300, seed=0
    )



@pytest.fixture(scope="session")
def train_scenes(tmp_path_factory):
    """Four 320 x 240 images of two posed cuboids each (a NOCS-format folder without camera.json)."""
    from lightproto.data.nocs import REAL275_CAMERA
    from lightproto.prototypes import PrototypeBank
    from lightproto.testing.datasets import write_cuboid_dataset

    root = tmp_path_factory.mktemp("train_scenes")
    bank = PrototypeBank.default(feature_dim=8, n_vertices=200)
    write_cuboid_dataset(root, bank, 4, seed=0, n_objects=2, camera=REAL275_CAMERA.resized(320, 240),
                         write_camera=False)
    return root

