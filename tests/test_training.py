"""Training loop: annotations, sampling, losses, checkpoints, resume, determinism, model file."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from lightproto import InputError
from lightproto.data import NOCSDataset
from lightproto.data.nocs import REAL275_CAMERA as CAM
from lightproto.detector import Detector
from lightproto.prototypes import PrototypeBank
from lightproto.testing.models import TINY_TRAIN_BACKEND, tiny_train_config
from lightproto.training import MixSampler, TrainConfig, annotate, lr_at, train

SMALL = TINY_TRAIN_BACKEND


@pytest.fixture(scope="module")
def scenes(train_scenes):
    return train_scenes


def _config(root, **kw):
    return tiny_train_config(root, **kw)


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


def test_init_trainable_fine_tunes_the_chosen_trunk_entries_of_a_frozen_trunk_model(scenes, tmp_path):
    mobilenet = {"trunk_weights": None, "input_size": [64, 96], "fpn_dim": 8, "head_dim": 8, "feature_dim": 8}
    first = train(_config(scenes, iterations=1, backend="mobilenet", backend_config=mobilenet),
                  tmp_path / "a", progress=False)
    a = Detector.load(first)
    assert a.backend.config["finetune_blocks"] == 0
    tuned = train(_config(scenes, iterations=2, init_from=str(first), init_trainable={"finetune_blocks": 2}),
                  tmp_path / "b", progress=False)
    b = Detector.load(tuned)
    assert b.backend.config["finetune_blocks"] == 2
    assert {k: v for k, v in b.backend.config.items() if k != "finetune_blocks"} == {
        k: v for k, v in a.backend.config.items() if k != "finetune_blocks"}
    sa, sb = a.backend.state_dict(), b.backend.state_dict()
    n = len(b.backend.trunk.features)
    changed = {k for k in sa if not torch.equal(sa[k], sb[k])}
    tail = (f"trunk.features.{n - 2}.", f"trunk.features.{n - 1}.")
    assert any(k.startswith(tail) for k in changed)  # the two last entries trained
    assert not any(k.startswith("trunk.") and not k.startswith(tail) for k in changed)  # the rest stayed
    # What may change is only what trains, and only when starting from a model file.
    with pytest.raises(InputError, match=r"init_trainable may only set \['finetune_blocks'\]"):
        train(_config(scenes, iterations=1, init_from=str(first), init_trainable={"fpn_dim": 16}),
              tmp_path / "c", progress=False)
    with pytest.raises(InputError, match=r"init_trainable may only set \[\]"):
        train(_config(scenes, iterations=1, init_from="conv", init_trainable={"finetune_blocks": 2}),
              tmp_path / "d", progress=False)
    with pytest.raises(InputError, match="init_trainable needs init_from"):
        _config(scenes, init_trainable={"finetune_blocks": 2})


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


# ---------------------------------------------------------------------------------------------
# The batched gather and the blocked loss against the previous per-object path


def _legacy_losses(backend, vf, valid, batch, config, rng):
    """The previous vertex losses: one grid_sample per object, dense logits (same row draws as compute_losses)."""
    from lightproto.training.losses import dice_loss, sample_at_cells

    fm = backend(torch.from_numpy(np.stack([a.image for a in batch])))
    C, V, D = vf.shape
    mem = torch.nn.functional.normalize(vf, dim=-1).reshape(C * V, D)
    total = 0.0
    for maps, cells_of, vis_of in ((fm.mean, "mean_cells", "mean_visible"),
                                   (fm.instance, "instance_cells", "instance_visible")):
        fs, ts = [], []
        for b, a in enumerate(batch):
            for o in range(len(a.category_ids)):
                vid = np.flatnonzero(getattr(a, vis_of)[o])
                if vid.size > config.max_vertices_per_object:
                    vid = np.sort(rng.choice(vid, size=config.max_vertices_per_object, replace=False))
                if vid.size:
                    fs.append(sample_at_cells(maps[b], torch.from_numpy(getattr(a, cells_of)[o, vid])))
                    ts.append(torch.from_numpy(int(a.category_ids[o]) * V + vid))
        logits = (config.kappa * torch.cat(fs) @ mem.T).masked_fill(~valid.reshape(1, -1), float("-inf"))
        total = total + 0.5 * torch.nn.functional.cross_entropy(logits, torch.cat(ts))
    gm = torch.from_numpy(np.stack([a.mean_fg for a in batch]))
    gi = torch.from_numpy(np.stack([a.instance_fg for a in batch]))
    return total + 0.5 * (dice_loss(fm.fg_mean, gm) + dice_loss(fm.fg_instance, gi))


def _batch_and_model(scenes, n_vertices=200):
    from lightproto.features import build_backend

    ds = NOCSDataset(scenes, camera=CAM.resized(320, 240))
    backend = build_backend("conv", SMALL).train()
    bank = PrototypeBank.default(feature_dim=backend.feature_dim, n_vertices=n_vertices)
    batch = [annotate(ds[i], bank, backend.input_size, backend.stride) for i in range(2)]
    vf = torch.nn.Parameter(torch.from_numpy(np.asarray(bank.features, np.float32).copy()))
    return backend, bank, vf, torch.from_numpy(np.asarray(bank.valid).copy()), batch


def test_compute_losses_equals_the_per_object_grid_sample_path_with_its_gradients(scenes):
    from lightproto.training import compute_losses

    backend, _, vf, valid, batch = _batch_and_model(scenes)
    config = _config(scenes, max_vertices_per_object=40)  # under the cap for some objects, sampled for others
    new = compute_losses(backend, vf, valid, batch, config, np.random.default_rng(5))["loss"]
    params = [vf, *backend.trainable_parameters()]
    g_new = torch.autograd.grad(new, params)
    ref = _legacy_losses(backend, vf, valid, batch, config, np.random.default_rng(5))
    g_ref = torch.autograd.grad(ref, params)
    torch.testing.assert_close(new, ref, rtol=1e-5, atol=1e-5)
    for a, b in zip(g_new, g_ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# Dense cell targets


def test_cell_targets_match_a_brute_force_reference(scenes):
    from lightproto.rasterize import rasterize
    from lightproto.training import canonical_rotations
    from lightproto.types import CATEGORIES

    ds = NOCSDataset(scenes, camera=CAM.resized(320, 240))
    bank = PrototypeBank.default(feature_dim=8, n_vertices=200)
    checked = 0
    for k in range(2):
        sample = ds[k]
        a = annotate(sample, bank, (128, 160), 4)
        cam = sample.camera.resized(160, 128)
        names = [CATEGORIES[int(c)] for c in sample.category_ids]
        R = canonical_rotations(sample.rotations, names)
        deforms = sample.sizes / bank.extents[a.category_ids]
        for targets, deform in ((a.mean_targets, None), (a.instance_targets, deforms)):
            # Brute force: each object rasterized alone; a cell belongs to an object iff only that object covers it.
            alone = [rasterize(bank, a.category_ids[o : o + 1], R[o : o + 1], sample.translations[o : o + 1], cam.K,
                               32, 40, 4, scales=sample.scales[o : o + 1],
                               deformations=None if deform is None else deform[o : o + 1])
                     for o in range(len(a.category_ids))]
            cover = np.stack([r.object_index.reshape(-1) >= 0 for r in alone])
            owner = np.where(cover.sum(0) == 1, cover.argmax(0), -1)
            np.testing.assert_array_equal(targets.flat_index, np.flatnonzero(owner >= 0))
            np.testing.assert_array_equal(targets.object_index, owner[targets.flat_index])
            for n, (cell, o) in enumerate(zip(targets.flat_index, targets.object_index, strict=True)):
                point = alone[o].points_obj.reshape(-1, 3)[cell]
                np.testing.assert_allclose(targets.points[n], point, atol=1e-5)
                c = a.category_ids[o]
                d = np.linalg.norm(bank.vertices_padded[c][bank.valid[c]] - point, axis=1)
                # The target vertex is a nearest vertex of the whole prototype (ties: duplicated edge vertices).
                assert np.linalg.norm(bank.vertices_padded[c, targets.vertex_index[n]] - point) <= d.min() + 1e-6
                checked += 1
    assert checked > 200


@pytest.mark.parametrize("targets", ["cells-hard", "cells-soft"])
def test_cell_target_losses_are_finite_and_reach_vertex_features_and_backend(scenes, targets):
    from lightproto.training import compute_losses

    backend, bank, vf, valid, batch = _batch_and_model(scenes)
    config = _config(scenes, targets=targets, max_cells_per_object=50)
    verts = torch.from_numpy(np.asarray(bank.vertices_padded, np.float32).copy())
    out = compute_losses(backend, vf, valid, batch, config, np.random.default_rng(0), verts)
    assert all(torch.isfinite(v) for v in out.values())
    out["loss"].backward()
    assert vf.grad is not None and float(vf.grad.abs().sum()) > 0
    assert torch.isfinite(vf.grad).all()
    assert sum(float(p.grad.abs().sum()) for p in backend.head_mean.features.parameters()) > 0
    with pytest.raises(InputError, match="prototype_vertices"):
        compute_losses(backend, vf, valid, batch, _config(scenes, targets="cells-soft"), np.random.default_rng(0))


def test_train_with_cell_targets_runs(scenes, tmp_path):
    path = train(_config(scenes, iterations=2, targets="cells-soft", schedule="one-cycle"), tmp_path / "r",
                 progress=False)
    det = Detector.load(path)
    assert det.meta["train_config"]["targets"] == "cells-soft"
    lines = [json.loads(x) for x in (tmp_path / "r" / "train.jsonl").read_text().splitlines()]
    assert all(np.isfinite(x["loss"]) for x in lines)


# ---------------------------------------------------------------------------------------------
# One schedule per run


@pytest.mark.parametrize("schedule", ["cosine", "one-cycle"])
def test_schedules_peak_decrease_and_end_at_eta_min(schedule):
    lr, eta, warm, total = 2e-3, 2e-6, 30, 300
    lrs = [lr_at(i, lr, eta, warm, total, schedule) for i in range(total + 5)]
    assert max(lrs) == pytest.approx(lr) and lrs[warm] == pytest.approx(lr)
    assert all(a <= b for a, b in zip(lrs[:warm], lrs[1 : warm + 1], strict=True))  # rising to the peak
    assert all(a >= b for a, b in zip(lrs[warm:], lrs[warm + 1 :], strict=False))  # never re-heats after it
    assert lrs[total] == pytest.approx(eta) and lrs[-1] == pytest.approx(eta)
    mid = warm + (total - warm) // 2
    assert lrs[mid] == pytest.approx(eta + (lr - eta) / 2)  # the cosine is at half height halfway


def test_one_cycle_known_values():
    # Warm-up: cosine ramp from lr / 25 (PyTorch OneCycleLR's div_factor) to lr.
    assert lr_at(0, 1e-3, 0.0, 10, 100, "one-cycle") == pytest.approx(4e-5)
    assert lr_at(5, 1e-3, 0.0, 10, 100, "one-cycle") == pytest.approx(0.5 * (4e-5 + 1e-3))
    with pytest.raises(InputError, match="schedule"):
        lr_at(0, 1e-3, 0.0, 10, 100, "step")
    with pytest.raises(InputError, match="schedule"):
        TrainConfig(data=("a",), schedule="linear")
    with pytest.raises(InputError, match="targets"):
        TrainConfig(data=("a",), targets="pixels")


def test_resume_continues_the_same_schedule(scenes, tmp_path):
    cfg = _config(scenes, iterations=5, schedule="one-cycle", warmup=2, checkpoint_every=1)
    train(cfg, tmp_path / "split", progress=False, stop_at=2)
    train(cfg, tmp_path / "split", resume=True, progress=False)
    train(cfg, tmp_path / "whole", progress=False)

    def lrs(run):
        lines = (tmp_path / run / "train.jsonl").read_text().splitlines()
        return {x["iteration"]: x["lr"] for x in map(json.loads, lines)}

    assert lrs("split") == lrs("whole")
    assert list(lrs("whole")) == [1, 2, 3, 4, 5]


# ---------------------------------------------------------------------------------------------
# Process-wide state, resume checks


def test_train_scopes_its_threads_and_seed_and_restores_them_also_when_it_fails(scenes, tmp_path, monkeypatch):
    import lightproto.training.loop as loop
    from lightproto.training import compute_losses

    before_threads = torch.get_num_threads()
    wanted = 1 if before_threads != 1 else 2
    seen = []

    def spy(*args, **kwargs):  # the thread count and random state inside the run
        seen.append((torch.get_num_threads(), torch.get_rng_state()))
        return compute_losses(*args, **kwargs)

    monkeypatch.setattr(loop, "compute_losses", spy)
    torch.manual_seed(1234)
    state = torch.get_rng_state()
    train(_config(scenes, iterations=1, threads=wanted), tmp_path / "r", progress=False)
    assert [n for n, _ in seen] == [wanted]
    assert not torch.equal(seen[0][1], state)  # the run draws from its own seeded generator
    assert torch.get_num_threads() == before_threads
    assert torch.equal(torch.get_rng_state(), state)
    # A run that fails inside (nothing to resume) restores them too.
    with pytest.raises(InputError, match="resume"):
        train(_config(scenes, threads=wanted), tmp_path / "nothing", resume=True, progress=False)
    assert torch.get_num_threads() == before_threads
    assert torch.equal(torch.get_rng_state(), state)


def test_torch_threads_of_overlapping_runs_restore_the_host_count(caplog):
    import threading

    from lightproto.training.loop import torch_threads

    host = torch.get_num_threads()
    first, second = (1, 2) if host != 1 else (2, 3)
    inside, errors = [], []

    def other_run():
        try:
            with torch_threads(second):
                inside.append(torch.get_num_threads())
        except Exception as exc:  # noqa: BLE001 - reported by the assertion below
            errors.append(exc)

    with caplog.at_level("WARNING", logger="lightproto.training.loop"), torch_threads(first):
        worker = threading.Thread(target=other_run)
        worker.start()
        worker.join()
        assert torch.get_num_threads() == first  # the second run changed nothing
    assert errors == []
    assert inside == [first]  # it ran at the count in force, and said so
    assert "another run in this process holds torch at" in caplog.text
    assert torch.get_num_threads() == host
    seen_by_a_new_thread = []
    probe = threading.Thread(target=lambda: seen_by_a_new_thread.append(torch.get_num_threads()))
    probe.start()
    probe.join()
    assert seen_by_a_new_thread == [host]


def test_old_import_paths_re_export_the_same_objects():
    import lightproto.losses as old_losses
    import lightproto.training as training
    import lightproto.training.losses as losses

    for name in old_losses.__all__:
        assert getattr(old_losses, name) is getattr(losses, name), name
    for name in ("TrainConfig", "AnnotatedImages", "MixSampler", "annotate", "Annotation", "CellTargets",
                 "compute_losses", "lr_at", "train", "build_model_file", "canonical_rotations", "parse_dataset_spec",
                 "TARGETS", "SCHEDULES", "RESUMABLE_CHANGES", "ONE_CYCLE_START", "VAL_THRESHOLDS", "KAPPA",
                 "dice_loss", "foreground_bce_loss", "gather_bilinear", "gather_cells", "soft_contrastive_loss",
                 "soft_vertex_targets", "vertex_contrastive_loss"):
        assert hasattr(training, name), name
    assert training.dice_loss is losses.dice_loss


@pytest.fixture(scope="module")
def resumable(scenes, tmp_path_factory):
    """A finished 1-iteration run written by the CLI, and the CLI arguments that resume it."""
    from lightproto.cli import main

    out = tmp_path_factory.mktemp("resumable")
    args = ["train", "--data", str(scenes), "--out", str(out), "--backend-config", json.dumps(SMALL),
            "--iterations", "1", "--batch-size", "2", "--n-vertices", "200", "--workers", "0", "--warmup", "1"]
    assert main(args) == 0
    return out, args


def _resume_error(args, capsys, extra=()):
    from lightproto.cli import main

    capsys.readouterr()
    code = main([*args, "--resume", *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


def _with_checkpoint(resumable, tmp_path, data: bytes):
    import shutil

    out, args = resumable
    run = tmp_path / "run"
    shutil.copytree(out, run)
    (run / "checkpoint.pt").write_bytes(data)
    return [*args[: args.index("--out") + 1], str(run), *args[args.index("--out") + 2 :]]


def test_resume_refuses_empty_truncated_and_malicious_checkpoints_in_one_line(resumable, tmp_path, capsys):
    import io
    import os

    good = (resumable[0] / "checkpoint.pt").read_bytes()
    assert "empty, truncated" in _resume_error(_with_checkpoint(resumable, tmp_path / "a", b""), capsys)
    assert "empty, truncated" in _resume_error(_with_checkpoint(resumable, tmp_path / "b", good[: len(good) // 2]),
                                               capsys)
    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    buf = io.BytesIO()
    torch.save({"backend": Payload()}, buf)
    msg = _resume_error(_with_checkpoint(resumable, tmp_path / "c", buf.getvalue()), capsys)
    assert "cannot be read" in msg and not marker.exists()
    buf = io.BytesIO()
    torch.save({"backend": {}}, buf)
    assert "must hold" in _resume_error(_with_checkpoint(resumable, tmp_path / "d", buf.getvalue()), capsys)


def test_resume_refuses_a_foreign_checkpoint_and_another_configuration(resumable, scenes, tmp_path, capsys):
    import io

    out, args = resumable
    # Other settings than the checkpoint's run: named in the message.
    msg = _resume_error(args, capsys, ["--lr", "0.01"])
    assert "lr 0.0001 in the checkpoint, 0.01 now" in msg
    msg = _resume_error(args, capsys, ["--n-vertices", "300"])
    assert "n_vertices 200 in the checkpoint, 300 now" in msg
    # A checkpoint of another architecture or vertex count whose config claims to be this run's.
    ck = torch.load(out / "checkpoint.pt", weights_only=True)
    for key, value in (("vertex_features", torch.zeros(6, 7, 64)),
                       ("backend", {k: v[..., :1] for k, v in ck["backend"].items()})):
        buf = io.BytesIO()
        torch.save({**ck, key: value}, buf)
        msg = _resume_error(_with_checkpoint(resumable, tmp_path / key, buf.getvalue()), capsys)
        assert ("vertex features of shape" if key == "vertex_features" else "does not fit this model") in msg


def test_param_groups_leave_out_frozen_parameters_whatever_the_backend_lists():
    from lightproto.features import build_backend
    from lightproto.training.loop import param_groups

    backend = build_backend("conv", SMALL)
    for p in backend.stem.parameters():
        p.requires_grad_(False)
    backend.trainable_parameters = lambda: list(backend.parameters())  # a backend that lists its frozen trunk too
    vf = torch.nn.Parameter(torch.zeros(2, 3, 4))
    groups = param_groups(backend, vf, 0.05)
    grouped = {id(p) for g in groups for p in g["params"]}
    assert not grouped & {id(p) for p in backend.stem.parameters()}
    assert id(vf) in grouped and all(g["params"] for g in groups)
    n_trainable = sum(1 for p in backend.parameters() if p.requires_grad)
    assert len(grouped) == n_trainable + 1


def test_param_groups_give_the_pretrained_trunk_its_own_learning_rate_scale():
    from lightproto.features import build_backend
    from lightproto.training.loop import param_groups

    backend = build_backend("mobilenet", {"trunk_weights": "oidv4", "input_size": [64, 96], "fpn_dim": 8,
                                          "head_dim": 8, "feature_dim": 8, "finetune_blocks": 2})
    vf = torch.nn.Parameter(torch.zeros(2, 3, 4))
    tail = {id(p) for p in backend.trunk.parameters() if p.requires_grad}
    assert tail and {id(p) for p in backend.pretrained_parameters()} == tail
    groups = param_groups(backend, vf, 0.05, pretrained_lr_scale=0.1)
    scaled = {id(p) for g in groups if g["lr_scale"] == 0.1 for p in g["params"]}
    assert scaled == tail
    assert {g["weight_decay"] for g in groups if g["lr_scale"] == 0.1} == {0.0, 0.05}  # biases keep no decay
    plain = param_groups(backend, vf, 0.05)  # scale 1: the groups of earlier runs, so their checkpoints resume
    assert len(plain) == 2 and all(g["lr_scale"] == 1.0 for g in plain)
    assert {id(p) for g in plain for p in g["params"]} == {id(p) for g in groups for p in g["params"]}
    # A randomly initialised trunk has nothing pretrained to protect.
    random_trunk = build_backend("mobilenet", {"trunk_weights": None, "input_size": [64, 96], "fpn_dim": 8,
                                               "head_dim": 8, "feature_dim": 8, "finetune_blocks": 2})
    assert random_trunk.pretrained_parameters() == []


def test_pretrained_lr_scale_slows_the_trunk_and_not_the_decoder(scenes, tmp_path):
    cfg = {"trunk_weights": "oidv4", "input_size": [64, 96], "fpn_dim": 8, "head_dim": 8, "feature_dim": 8,
           "finetune_blocks": 2}
    from lightproto.features import build_backend

    initial = build_backend("mobilenet", cfg)  # the backend's own seed: the runs' initial weights
    start = initial.state_dict()
    last = f"trunk.features.{len(initial.trunk.features) - 1}."
    changes = {}
    for scale in (1.0, 1e-3):
        path = train(_config(scenes, iterations=2, warmup=0, lr=1e-3, backend="mobilenet", backend_config=cfg,
                             pretrained_lr_scale=scale), tmp_path / str(scale), progress=False)
        trained = Detector.load(path).backend.state_dict()
        moved = {k: float((trained[k].float() - start[k].float()).abs().max()) for k in start
                 if trained[k].is_floating_point()}
        changes[scale] = (max(v for k, v in moved.items() if k.startswith(last)),
                          max(v for k, v in moved.items() if k.startswith("head_mean.")))
        assert all(v == 0.0 for k, v in moved.items() if k.startswith("trunk.features.0."))  # frozen
    (trunk_full, head_full), (trunk_slow, head_slow) = changes[1.0], changes[1e-3]
    assert trunk_full > 1e-4 and trunk_slow < 0.01 * trunk_full  # Adam's step is about lr * scale
    assert head_slow > 0.5 * head_full  # the decoder still trains at the full rate
    with pytest.raises(InputError, match="pretrained_lr_scale"):
        _config(scenes, pretrained_lr_scale=0.0)


def test_resume_accepts_a_checkpoint_written_before_the_recipe_fields_existed(resumable, tmp_path):
    import io

    from lightproto.cli import main

    out, args = resumable
    ck = torch.load(out / "checkpoint.pt", weights_only=True)
    old = {k: v for k, v in json.loads(ck["config"]).items()
           if k not in ("targets", "soft_sigma", "max_cells_per_object", "schedule")}
    buf = io.BytesIO()
    torch.save({**ck, "config": json.dumps(old)}, buf)
    run_args = _with_checkpoint(resumable, tmp_path, buf.getvalue())
    assert main([*run_args, "--resume"]) == 0  # the missing fields count as their defaults


@pytest.mark.parametrize("targets", ["vertices", "cells-hard", "cells-soft"])
def test_losses_of_a_batch_without_objects_are_finite(scenes, targets):
    import dataclasses

    from lightproto.training import CellTargets, compute_losses

    backend, bank, vf, valid, batch = _batch_and_model(scenes)
    V = bank.max_vertices
    none = CellTargets.empty()
    empty = [dataclasses.replace(a, category_ids=np.zeros(0, np.int64), mean_cells=np.zeros((0, V, 2), np.float32),
                                 instance_cells=np.zeros((0, V, 2), np.float32), mean_visible=np.zeros((0, V), bool),
                                 instance_visible=np.zeros((0, V), bool), mean_fg=np.zeros_like(a.mean_fg),
                                 instance_fg=np.zeros_like(a.instance_fg), mean_targets=none, instance_targets=none)
             for a in batch]
    verts = torch.from_numpy(np.asarray(bank.vertices_padded, np.float32).copy())
    out = compute_losses(backend, vf, valid, empty, _config(scenes, targets=targets), np.random.default_rng(0), verts)
    assert float(out["contrast_mean"]) == 0.0 and all(torch.isfinite(v) for v in out.values())
    out["loss"].backward()


def test_fg_bce_weight_adds_the_foreground_bce_to_the_total(scenes):
    from lightproto.training import compute_losses
    from lightproto.training.losses import foreground_bce_loss

    backend, _, vf, valid, batch = _batch_and_model(scenes)
    plain = compute_losses(backend, vf, valid, batch, _config(scenes), np.random.default_rng(5))
    assert "bce_mean" not in plain  # the paper's losses only, by default
    out = compute_losses(backend, vf, valid, batch, _config(scenes, fg_bce_weight=2.0), np.random.default_rng(5))
    fm = backend(torch.from_numpy(np.stack([a.image for a in batch])))
    expected = foreground_bce_loss(fm.fg_mean, torch.from_numpy(np.stack([a.mean_fg for a in batch])))
    torch.testing.assert_close(out["bce_mean"], expected, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(out["loss"], plain["loss"] + (out["bce_mean"] + out["bce_instance"]),
                               rtol=1e-5, atol=1e-5)
    with pytest.raises(InputError, match="fg_bce_weight"):
        _config(scenes, fg_bce_weight=-1.0)


def test_cli_init_trainable_is_json_and_needs_init_from(resumable, tmp_path, capsys):
    from lightproto.cli import main

    out, args = resumable
    base = [*args[: args.index("--out") + 1], str(tmp_path / "run"), *args[args.index("--out") + 2 :]]
    for extra, message in (
        (["--init-trainable", "{finetune_blocks: 2}"], "--init-trainable must be JSON"),
        (["--init-trainable", '{"finetune_blocks": 2}'], "init_trainable needs init_from"),
        (["--init-from", str(out / "model.pt"), "--init-trainable", '{"norm": "batch"}'],
         "init_trainable may only set []"),
    ):
        capsys.readouterr()
        code = main([*base, *extra])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and message in err[0], err
