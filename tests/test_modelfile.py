from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

from lightproto.errors import ModelError
from lightproto.modelfile import FORMAT_VERSION, ModelFile, load_model_file, save_model_file


def _model() -> ModelFile:
    return ModelFile(
        backend_name="conv",
        backend_config={"width": 16, "strides": [4, 8]},
        state_dict={"w": torch.arange(6.0).reshape(2, 3)},
        categories=["bottle", "mug"],
        prototypes={"vertices": np.ones((2, 3, 3)), "names": ["bottle", "mug"], "scale": np.float64(0.2)},
        inference={"t1": 0.5, "t2": 0.7},
        meta={"iterations": 10},
    )


def test_model_file_round_trip(tmp_path):
    path = tmp_path / "m.pt"
    save_model_file(path, _model())
    m = load_model_file(path)
    assert m.backend_name == "conv" and m.backend_config == {"width": 16, "strides": [4, 8]}
    torch.testing.assert_close(m.state_dict["w"], torch.arange(6.0).reshape(2, 3))
    np.testing.assert_array_equal(m.prototypes["vertices"], np.ones((2, 3, 3)))
    assert m.prototypes["scale"] == 0.2 and m.categories == ["bottle", "mug"] and m.version == FORMAT_VERSION
    # It is loadable with the safe loader alone.
    assert torch.load(path, weights_only=True)["format"] == "lightproto-model"


def test_model_file_errors(tmp_path):
    with pytest.raises(ModelError, match="does not exist"):
        load_model_file(tmp_path / "missing.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a model")
    with pytest.raises(ModelError, match="not a readable"):
        load_model_file(junk)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(1)}, other)
    with pytest.raises(ModelError, match="not a lightproto model"):
        load_model_file(other)
    newer = tmp_path / "newer.pt"
    torch.save({"format": "lightproto-model", "version": FORMAT_VERSION + 1}, newer)
    with pytest.raises(ModelError, match="newer lightproto"):
        load_model_file(newer)
    evil = tmp_path / "evil.pt"

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    with open(evil, "wb") as f:
        pickle.dump(Evil(), f)
    with pytest.raises(ModelError):
        load_model_file(evil)
