"""Training on a device: validation of ``device``, CPU files, resumable device changes, and device plumbing.

This machine has no GPU, so the CUDA path is checked through its plumbing: every function
that creates tensors is run

* on CPU inputs inside ``with torch.device("meta")``, which makes every factory call that
  omits ``device=`` create a meta tensor, so that a tensor created on the wrong device shows
  up as an error or a meta output without a GPU; and
* where the function works on meta tensors, on meta inputs (their output must be meta too).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from cuboid_scenes import CAM, write_cuboid_scene

from lightproto import InputError
from lightproto.data import NOCSDataset
from lightproto.prototypes import PrototypeBank
from lightproto.training import RESUMABLE_CHANGES, TrainConfig, annotate, compute_losses, train
from lightproto.training.checkpoint import to_host
from lightproto.training.losses import (
    dice_loss,
    foreground_bce_loss,
    gather_bilinear,
    gather_cells,
    soft_contrastive_loss,
    soft_vertex_targets,
    vertex_contrastive_loss,
)
from lightproto.types import FeatureMaps

SMALL = {"preset": "tiny", "input_size": [128, 160]}
META = torch.device("meta")
no_cuda = pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA is available here: nothing to refuse")


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("device_scenes")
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


@pytest.fixture(scope="module")
def model_and_batch(scenes):
    """A tiny conv backend in training mode, its bank, (C, V, D) vertex features, (C, V) valid and a batch of 2."""
    from lightproto.features import build_backend

    ds = NOCSDataset(scenes, camera=CAM.resized(320, 240))
    backend = build_backend("conv", SMALL).train()
    bank = PrototypeBank.default(feature_dim=backend.feature_dim, n_vertices=200)
    batch = [annotate(ds[i], bank, backend.input_size, backend.stride) for i in range(2)]
    vf = torch.nn.Parameter(torch.from_numpy(np.asarray(bank.features, np.float32).copy()))
    valid = torch.from_numpy(np.asarray(bank.valid).copy())
    verts = torch.from_numpy(np.asarray(bank.vertices_padded, np.float32).copy())
    return backend, bank, vf, valid, verts, batch


def _log(out):
    return [json.loads(x) for x in (out / "train.jsonl").read_text().splitlines()]


def _tensors(obj):
    """Every tensor nested in dicts and lists."""
    if isinstance(obj, torch.Tensor):
        yield obj
    elif isinstance(obj, dict):
        for v in obj.values():
            yield from _tensors(v)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            yield from _tensors(v)


# ---------------------------------------------------------------------------------------------
# The option


@pytest.mark.parametrize("bad", ["gpu", "CUDA", "cuda:", "cuda:x", "cpu:0", "mps", "", 0, None])
def test_device_must_be_cpu_cuda_or_cuda_n(bad):
    with pytest.raises(InputError, match="device must be 'cpu', 'cuda' or 'cuda:N'"):
        TrainConfig(data=("a",), device=bad)


def test_device_defaults_to_cpu_and_amp_and_max_wall_s_are_checked():
    config = TrainConfig(data=("a",))
    assert config.device == "cpu" and config.amp is False and config.max_wall_s is None
    assert TrainConfig(data=("a",), device="cpu").to_dict()["device"] == "cpu"
    with pytest.raises(InputError, match="amp must be True or False"):
        TrainConfig(data=("a",), amp=1)
    for bad in (0.0, -5.0, float("nan"), "60"):
        with pytest.raises(InputError, match="max_wall_s"):
            TrainConfig(data=("a",), max_wall_s=bad)
    assert {"device", "amp", "max_wall_s"} <= RESUMABLE_CHANGES


@no_cuda
@pytest.mark.parametrize("name", ["cuda", "cuda:0", "cuda:3"])
def test_cuda_is_refused_with_a_clear_error_where_it_is_absent(name):
    with pytest.raises(InputError, match=r"torch\.cuda\.is_available\(\) is False, got '" + name):
        TrainConfig(data=("a",), device=name)


@no_cuda
def test_cli_refuses_cuda_where_it_is_absent_in_one_line(scenes, tmp_path, capsys):
    from lightproto.cli import main

    code = main(["train", "--data", str(scenes), "--out", str(tmp_path / "o"), "--device", "cuda", "--workers", "0"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "torch.cuda.is_available() is False" in err[0], err
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------------------------------------
# Runs on the CPU, and the files they write


def test_train_on_an_explicit_cpu_device_equals_the_default(scenes, tmp_path):
    train(_config(scenes), tmp_path / "default", progress=False)
    train(_config(scenes, device="cpu"), tmp_path / "cpu", progress=False)
    a, b = _log(tmp_path / "default"), _log(tmp_path / "cpu")
    assert [x["iteration"] for x in a] == [x["iteration"] for x in b] == [1, 2, 3]
    for x, y in zip(a, b, strict=True):
        assert x.keys() == y.keys()
        for k in x:
            if k != "wall_s":
                assert y[k] == pytest.approx(x[k], rel=1e-5, abs=1e-6), k


def test_written_checkpoint_and_model_hold_cpu_tensors_only(scenes, tmp_path):
    # Precondition: this machine's tensors are all on the CPU; the test pins that the files need no
    # map_location (a GPU run writes them through to_host, checked below on nested optimiser state).
    out = tmp_path / "r"
    train(_config(scenes, iterations=2, checkpoint_every=1), out, progress=False)
    for name in ("model.pt", "checkpoint.pt"):
        blob = torch.load(out / name, weights_only=True)
        tensors = list(_tensors(blob))
        assert len(tensors) > 10 and all(t.device.type == "cpu" for t in tensors), name
        assert not any(t.requires_grad for t in tensors), name
    ck = torch.load(out / "checkpoint.pt", weights_only=True)
    assert ck["optimizer"]["state"] and json.loads(ck["config"])["device"] == "cpu"


def test_to_host_copies_nested_tensors_detached_and_keeps_the_rest():
    w = torch.ones(2, 3, requires_grad=True)
    state = {"state": {0: {"step": torch.tensor(4.0), "exp_avg": w * 2}}, "groups": [{"lr": 1e-3, "params": [0]}],
             "pair": (w, "x")}
    host = to_host(state)
    assert host["groups"] == state["groups"] and host["pair"][1] == "x" and isinstance(host["pair"], tuple)
    assert torch.equal(host["state"][0]["exp_avg"], torch.full((2, 3), 2.0))
    assert all(t.device.type == "cpu" and not t.requires_grad for t in _tensors(host))
    assert host["pair"][0].data_ptr() == w.data_ptr()  # a CPU tensor is detached, not copied


def test_resume_may_change_device_amp_and_max_wall_s(scenes, tmp_path):
    out = tmp_path / "r"
    train(_config(scenes, iterations=4), out, progress=False, stop_at=2)
    train(_config(scenes, iterations=4, device="cpu", amp=True, max_wall_s=3600.0), out, resume=True,
          progress=False)
    assert [x["iteration"] for x in _log(out)] == [1, 2, 3, 4]
    assert torch.load(out / "checkpoint.pt", weights_only=True)["iteration"] == 4


def test_max_wall_s_stops_cleanly_and_the_run_resumes_on_the_same_schedule(scenes, tmp_path):
    out = tmp_path / "r"
    path = train(_config(scenes, iterations=5, max_wall_s=1e-9), out, progress=False)
    log = _log(out)
    assert [x["iteration"] for x in log] == [1, 1] and log[-1]["stopped"] == "max_wall_s"
    assert np.isfinite(log[0]["loss"]) and path.is_file()
    assert torch.load(out / "checkpoint.pt", weights_only=True)["iteration"] == 1
    train(_config(scenes, iterations=5), out, resume=True, progress=False)
    whole = tmp_path / "whole"
    train(_config(scenes, iterations=5), whole, progress=False)
    a = torch.load(out / "model.pt", weights_only=True)["state_dict"]
    b = torch.load(whole / "model.pt", weights_only=True)["state_dict"]
    assert all(torch.allclose(a[k], b[k], atol=1e-6) for k in a)


def test_amp_computes_the_losses_in_float32_close_to_full_precision(scenes, model_and_batch):
    backend, _, vf, valid, _, batch = model_and_batch
    full = compute_losses(backend, vf, valid, batch, _config(scenes), np.random.default_rng(1))
    mixed = compute_losses(backend, vf, valid, batch, _config(scenes, amp=True), np.random.default_rng(1))
    assert mixed.keys() == full.keys()
    for k in full:
        assert mixed[k].dtype == torch.float32 and torch.isfinite(mixed[k]), k
        # bfloat16 keeps 8 bits of mantissa: the forward pass is within a few per cent
        assert float(mixed[k].detach()) == pytest.approx(float(full[k].detach()), rel=0.05, abs=0.02), k
    mixed["loss"].backward()
    assert vf.grad is not None and torch.isfinite(vf.grad).all()
    vf.grad = None


# ---------------------------------------------------------------------------------------------
# Device plumbing: outputs follow the inputs' device and dtype


def _loss_inputs(dtype=torch.float32, device="cpu", n=7, C=3, V=5, D=4):
    g = torch.Generator().manual_seed(0)
    feats = torch.nn.functional.normalize(torch.randn(n, D, generator=g, dtype=dtype), dim=1)
    cats = torch.tensor([0, 1, 2, 0, 1, 2, 0])[:n]
    verts = torch.tensor([0, 1, 2, 3, 4, 0, 1])[:n]
    vf = torch.randn(C, V, D, generator=g, dtype=dtype)
    valid = torch.ones(C, V, dtype=torch.bool)
    valid[2, 4] = False
    points = torch.rand(n, 3, generator=g, dtype=dtype)
    vertices = torch.rand(C, V, 3, generator=g, dtype=dtype)
    out = dict(feats=feats, cats=cats, verts=verts, vf=vf, valid=valid, points=points, vertices=vertices)
    return {k: v.to(device) for k, v in out.items()}


def _maps(device="cpu", dtype=torch.float32):
    return torch.randn(2, 4, 3, 5, generator=torch.Generator().manual_seed(1), dtype=dtype).to(device)


def test_gathers_follow_the_maps_device_and_dtype():
    cells = torch.tensor([[0.5, 0.25], [4.0, 2.0], [-0.5, 1.0]])
    b = torch.tensor([0, 1, 1])
    flat = torch.tensor([0, 7, 29])
    for dtype in (torch.float32, torch.float64):
        maps = _maps(dtype=dtype)
        with torch.device(META):  # a factory call without device= would make a meta tensor
            out = gather_bilinear(maps, b, cells)
            cell_rows = gather_cells(maps, flat)
        assert out.device.type == "cpu" and out.dtype == dtype and out.shape == (3, 4)
        assert cell_rows.device.type == "cpu" and cell_rows.dtype == dtype
    for out in (gather_bilinear(_maps(META), b.to(META), cells.to(META)), gather_cells(_maps(META), flat.to(META)),
                gather_bilinear(_maps(META), b[:0].to(META), cells[:0].to(META))):
        assert out.device == META and out.shape[1] == 4


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_contrastive_losses_and_their_gradients_follow_the_inputs_device_and_dtype(dtype):
    x = _loss_inputs(dtype)
    with torch.device(META):
        f = x["feats"].clone().requires_grad_(True)
        vf = x["vf"].clone().requires_grad_(True)
        hard = vertex_contrastive_loss(f, x["cats"], x["verts"], vf, x["valid"])
        hard.backward()
        q = soft_vertex_targets(x["points"], x["cats"], x["vertices"], x["valid"], 0.2)
        soft = soft_contrastive_loss(f, x["cats"], q, vf, x["valid"])
        soft.backward()
    for t in (hard, soft, f.grad, vf.grad):
        assert t.device.type == "cpu" and t.dtype == dtype and torch.isfinite(t).all()
    assert q.device.type == "cpu" and q.dtype == torch.float32  # the documented target dtype
    torch.testing.assert_close(q.sum(1), torch.ones(len(q)))


def test_hard_contrastive_loss_runs_on_meta_tensors():
    x = _loss_inputs(device=META)
    f = x["feats"].requires_grad_(True)
    vf = x["vf"].requires_grad_(True)
    loss = vertex_contrastive_loss(f, x["cats"], x["verts"], vf, x["valid"])
    loss.backward()
    assert loss.device == META and f.grad.device == META and vf.grad.device == META
    empty = vertex_contrastive_loss(f[:0], x["cats"][:0], x["verts"][:0], vf, x["valid"])
    assert empty.device == META


def test_foreground_losses_follow_the_inputs_device_and_dtype():
    pred = torch.full((2, 3, 4), 0.25, dtype=torch.float64)
    target = torch.zeros(2, 3, 4)
    target[0, 1] = 1.0
    with torch.device(META):
        d, b = dice_loss(pred, target), foreground_bce_loss(pred, target)
    assert d.device.type == b.device.type == "cpu" and d.dtype == b.dtype == torch.float64
    for loss in (dice_loss, foreground_bce_loss):
        assert loss(pred.to(META), target.to(META)).device == META


@pytest.mark.parametrize("targets", ["vertices", "cells-hard", "cells-soft"])
def test_compute_losses_creates_every_tensor_on_the_maps_device(scenes, model_and_batch, targets):
    backend, _, vf, valid, verts, batch = model_and_batch
    config = _config(scenes, targets=targets, max_cells_per_object=40)
    with torch.device(META):
        out = compute_losses(backend, vf, valid, batch, config, np.random.default_rng(0), verts)
        out["loss"].backward()
    assert all(v.device.type == "cpu" and torch.isfinite(v) for v in out.values())
    assert vf.grad is not None and vf.grad.device.type == "cpu"
    vf.grad = None
    backend.zero_grad(set_to_none=True)


class _MetaBackend(torch.nn.Module):
    """A backend stub whose maps are meta tensors: the losses' rows and targets must follow them there."""

    def __init__(self, shape: tuple[int, int, int, int]) -> None:
        super().__init__()
        self.shape = shape
        self.weight = torch.nn.Parameter(torch.ones((), device=META))

    @property
    def device(self) -> torch.device:
        return META

    def forward(self, images: torch.Tensor) -> FeatureMaps:
        B, D, h, w = self.shape
        assert images.shape[0] == B
        maps = torch.randn(B, D, h, w, device=META) * self.weight
        fg = torch.rand(B, h, w, device=META) * self.weight
        return FeatureMaps(maps, maps * 1.0, fg, fg * 1.0, 4)


@pytest.mark.parametrize("targets", ["vertices", "cells-hard"])
def test_compute_losses_moves_rows_and_foreground_targets_to_the_maps_device(scenes, model_and_batch, targets):
    # cells-soft groups rows by category with torch.unique(...).tolist(), which needs data: not on meta.
    backend, _, vf, valid, _, batch = model_and_batch
    h, w = backend.output_size
    meta_backend = _MetaBackend((len(batch), backend.feature_dim, h, w))
    vf_meta = torch.nn.Parameter(vf.detach().to(META))
    config = _config(scenes, targets=targets, max_cells_per_object=40, fg_bce_weight=1.0)
    out = compute_losses(meta_backend, vf_meta, valid.to(META), batch, config, np.random.default_rng(0))
    assert {"contrast_mean", "dice_mean", "bce_mean", "loss"} <= out.keys()
    assert all(v.device == META for v in out.values())
    out["loss"].backward()
    assert vf_meta.grad.device == META and meta_backend.weight.grad.device == META


def test_backend_helpers_follow_the_input_device():
    from lightproto.features.base import resample_cells
    from lightproto.features.mobilenet import _align_level

    x = torch.randn(1, 2, 6, 8, dtype=torch.float64)
    for mode in ("bilinear", "nearest"):
        with torch.device(META):
            out = resample_cells(x, 8, 4, (12, 16), mode=mode)
        assert out.device.type == "cpu" and out.dtype == torch.float64
        assert resample_cells(x.to(META), 8, 4, (12, 16), mode=mode).device == META
    with torch.device(META):
        aligned = _align_level(x, 8, (1.5, 1.5), (6, 8))
    assert aligned.device.type == "cpu" and aligned.dtype == torch.float64
    assert _align_level(x.to(META), 8, (1.5, 1.5), (6, 8)).device == META


def test_validation_wrapper_returns_host_maps_and_exposes_the_backend(model_and_batch):
    from lightproto.training.validate import _HostMaps

    backend = model_and_batch[0]
    host = _HostMaps(backend)
    assert (host.input_size, host.feature_dim, host.stride, host.has_foreground) == (
        backend.input_size, backend.feature_dim, backend.stride, backend.has_foreground)
    with torch.no_grad():
        fm = host(torch.zeros(1, *backend.input_size, 3, dtype=torch.uint8))
    assert all(t.device.type == "cpu" for t in (fm.mean, fm.instance, fm.fg_mean, fm.fg_instance))
    backend.train()
