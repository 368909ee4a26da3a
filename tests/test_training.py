"""Training loop: annotations, sampling, losses, checkpoints, resume, determinism, model file."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from cuboid_scenes import CAM, write_cuboid_scene

from lightproto import InputError
from lightproto.data import NOCSDataset
from lightproto.detector import Detector
from lightproto.prototypes import PrototypeBank
from lightproto.training import MixSampler, TrainConfig, annotate, lr_at, train

SMALL = {"preset": "tiny", "input_size": [128, 160]}


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("train_scenes")
    bank = PrototypeBank.default(feature_dim=8, n_vertices=200)
    rng = np.random.default_rng(0)
    small = CAM.resized(320, 240)
    for i in range(4):
        write_cuboid_scene(root / f"{i:04d}", bank, rng, n_objects=2, image_size=(240, 320), camera=small)
    return root


def _config(root, **kw):
    base = dict(data=(str(root),), backend="conv", backend_config=SMALL, iterations=3, batch_size=2, lr=1e-3,
                warmup=1, n_vertices=200, workers=0, log_every=1, checkpoint_every=2, seed=3)
    base.update(kw)
    return TrainConfig(**base)


def test_annotate_visible_vertices_project_inside_their_silhouette(scenes):
    ds = NOCSDataset(scenes, camera=CAM.resized(320, 240))
    bank = PrototypeBank.default(feature_dim=8, n_vertices=200)
    a = annotate(ds[0], bank, (128, 160), 4)
    assert a.image.shape == (128, 160, 3) and a.mean_fg.shape == (32, 40)
    assert a.mean_visible.sum() > 20 and a.instance_visible.sum() > 20
    for cells, vis, fg in (
        (a.mean_cells, a.mean_visible, a.mean_fg),
        (a.instance_cells, a.instance_visible, a.instance_fg),
    ):
        xy = np.rint(cells[vis]).astype(int)
        assert (xy[:, 0] >= 0).all() and (xy[:, 0] < 40).all() and (xy[:, 1] >= 0).all() and (xy[:, 1] < 32).all()
        # A visible vertex lies on its object's silhouette (within a cell of it).
        near = np.zeros_like(fg, dtype=bool)
        f = fg > 0
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                near |= np.roll(np.roll(f, dy, 0), dx, 1)
        assert near[xy[:, 1], xy[:, 0]].mean() > 0.99


def test_mix_sampler_is_deterministic_resumable_and_mixes():
    a = list(MixSampler([10, 30], [1.0, 3.0], seed=1, start=0, count=4000))
    b = list(MixSampler([10, 30], [1.0, 3.0], seed=1, start=100, count=50))
    assert a[100:150] == b
    frac = np.mean([d == 1 for d, _, _ in a])
    assert abs(frac - 0.75) < 0.03
    assert all(0 <= i < (10, 30)[d] for d, i, _ in a)


def test_lr_schedule_shape():
    lrs = [lr_at(i, 1e-3, 1e-6, 10, 100) for i in range(101)]
    assert lrs[0] == 0.0 and lrs[10] == pytest.approx(1e-3) and lrs[100] == pytest.approx(1e-6)
    assert all(x >= y for x, y in zip(lrs[10:], lrs[11:], strict=False))


def test_train_writes_loadable_model_resumes_and_is_deterministic(scenes, tmp_path):
    out1 = tmp_path / "run1"
    path = train(_config(scenes), out1, progress=False)
    lines = [json.loads(x) for x in (out1 / "train.jsonl").read_text().splitlines()]
    assert [x["iteration"] for x in lines] == [1, 2, 3]
    assert all(np.isfinite(x["loss"]) for x in lines)
    det = Detector.load(path)
    assert det.meta["iterations"] == 3 and det.bank.feature_dim == det.backend.feature_dim
    np.testing.assert_allclose(np.linalg.norm(det.bank.features[det.bank.valid], axis=1), 1.0, atol=1e-5)
    # Same seed, same weights.
    out2 = tmp_path / "run2"
    train(_config(scenes), out2, progress=False)
    s1 = torch.load(out1 / "model.pt", weights_only=True)["state_dict"]
    s2 = torch.load(out2 / "model.pt", weights_only=True)["state_dict"]
    assert all(torch.equal(s1[k], s2[k]) for k in s1)
    # A 5-iteration schedule stopped at 3 and resumed equals an uninterrupted run.
    out4 = tmp_path / "run4"
    train(_config(scenes, iterations=5), out4, progress=False, stop_at=3)
    assert torch.load(out4 / "checkpoint.pt", weights_only=True)["iteration"] == 3
    train(_config(scenes, iterations=5), out4, resume=True, progress=False)
    out3 = tmp_path / "run3"
    train(_config(scenes, iterations=5), out3, progress=False)
    r1 = torch.load(out4 / "model.pt", weights_only=True)["state_dict"]
    r3 = torch.load(out3 / "model.pt", weights_only=True)["state_dict"]
    assert all(torch.allclose(r1[k], r3[k], atol=1e-6) for k in r1)


def test_train_config_validates(scenes):
    with pytest.raises(InputError, match="data"):
        TrainConfig(data=())
    with pytest.raises(InputError, match="weights"):
        TrainConfig(data=("a", "b"), weights=(1.0,))
    with pytest.raises(InputError, match="batch_size"):
        TrainConfig(data=("a",), batch_size=0)
    with pytest.raises(InputError, match="resume"):
        train(_config(scenes), scenes.parent / "fresh_out", resume=True, progress=False)


def test_train_init_from_a_model_file_fine_tunes_it(scenes, tmp_path):
    first = train(_config(scenes, iterations=2), tmp_path / "a", progress=False)
    tuned = train(_config(scenes, iterations=2, init_from=str(first), backend="frozen", n_vertices=999),
                  tmp_path / "b", progress=False)
    a, b = Detector.load(first), Detector.load(tuned)
    assert b.backend.name == "conv" and b.bank.num_vertices.tolist() == a.bank.num_vertices.tolist()
    sa = a.backend.state_dict()
    sb = b.backend.state_dict()
    assert any(not torch.equal(sa[k], sb[k]) for k in sa)  # it trained on
    assert max(float((sa[k].float() - sb[k].float()).abs().max()) for k in sa) < 0.1  # from a's weights


def test_validation_during_training_logs_metrics_at_the_best_threshold(scenes, tmp_path):
    import shutil

    from lightproto.data.nocs import write_camera_file
    from lightproto.training import VAL_THRESHOLDS

    val_root = tmp_path / "val"
    shutil.copytree(scenes, val_root)
    write_camera_file(val_root, CAM.resized(320, 240))
    out = tmp_path / "run"
    train(_config(scenes, iterations=2, val_data=str(val_root), val_every=1, val_images=2,
                  inference={"max_instances": 2}), out, progress=False)
    val = [json.loads(x) for x in (out / "train.jsonl").read_text().splitlines() if '"val"' in x]
    assert [v["iteration"] for v in val] == [1, 2]
    for v in val:
        assert v["val"]["t2"] in VAL_THRESHOLDS
        assert set(v["val"]) == {"t2", "NIoU25", "NIoU50", "10deg0.5d", "by_t2"}
        assert [float(t) for t in v["val"]["by_t2"]] == list(VAL_THRESHOLDS)
        assert v["val"]["10deg0.5d"] == v["val"]["by_t2"][str(v["val"]["t2"])] == max(v["val"]["by_t2"].values())
        assert all(0.0 <= v["val"][k] <= 100.0 for k in ("NIoU25", "NIoU50", "10deg0.5d"))
