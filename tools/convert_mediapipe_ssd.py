#!/usr/bin/env python3
r"""Convert MediaPipe's SSD-MobileNetV2 (Open Images V4) to torch state dicts: its trunk and its SSD head.

The results are ``lightproto/models/mobilenet_v2_oidv4_trunk.pt``, the default trunk of the
``mobilenet`` feature backend (:mod:`lightproto.features.mobilenet`), and
``lightproto/models/mobilenet_v2_oidv4_ssd_head.pt``, the extra layers and box / class
predictors that make it the whole 2D detector again (:mod:`lightproto.features.ssd`). This
script is how both files were made; CI does not run it (it needs npm's tarball and two extra
packages).

Source: the npm package ``@mediapipe/objectron@0.4.1675468480`` (Apache-2.0). Its
``objectron_solution_packed_assets.data`` packs the 2D detector
``object_detection_ssd_mobilenetv2_oidv4_fp16.tflite``; the byte range is read from
``objectron_solution_packed_assets_loader.js``. Both the tarball's and the model's sha256
are checked.

Steps:

1. read the tarball (or an unpacked package folder, or the ``.tflite`` itself);
2. read the 52 trunk convolutions (``FeatureExtractor/MobilenetV2/Conv`` .. ``Conv_1``) with the
   ``tflite`` flatbuffer parser: fp16 weights behind DEQUANTIZE ops, BatchNorm folded into a
   bias, ReLU6 fused (checked per op: SAME padding, the expected stride, RELU6 on expand and
   depthwise convs, no activation on the linear projections);
3. map them to torchvision's ``mobilenet_v2`` ``features.*`` keys and layout
   (:func:`lightproto.features.mobilenet.folded_to_state_dict`: OHWI -> OIHW, depthwise
   1HWC -> C1HW, each folded bias into an identity BatchNorm);
4. write the state dict atomically, conv weights as float16 (the model's own precision, so no
   loss), BatchNorm vectors as float32;
5. the same for the head's 20 convs (``BoxPredictor_0..5`` and ``layer_19_*``): OHWI -> OIHW under
   :class:`~lightproto.features.ssd.SSDHead`'s names, checked per op (SAME padding, stride 2 on the
   extra 3x3 convs, ReLU6 on the extra layers, none on the predictors);
6. verify: run the LiteRT interpreter with ``experimental_preserve_all_tensors=True`` and the
   torch trunk (TF SAME padding) read back from the written file on real photos, and print the
   largest relative error ``max |torch - tflite| / max |tflite|`` of every stage's convs; and, if
   torchvision is installed, that its ``mobilenet_v2`` loads the file strictly and computes the same
   ``features`` as lightproto's trunk with symmetric padding; and run the whole torch SSD against
   LiteRT's ``raw_outputs/box_encodings`` and ``raw_outputs/class_predictions``.

Setup (a separate environment; the library does not need these packages)::

    python3 -m venv /work/venv-convert
    /work/venv-convert/bin/pip install numpy torch tflite ai-edge-litert scikit-image  # (+ torchvision: optional)
    npm pack @mediapipe/objectron@0.4.1675468480          # -> mediapipe-objectron-0.4.1675468480.tgz
    PYTHONPATH=. /work/venv-convert/bin/python tools/convert_mediapipe_ssd.py \
        mediapipe-objectron-0.4.1675468480.tgz --out lightproto/models/mobilenet_v2_oidv4_trunk.pt

The verification photos are scikit-image's sample photos (evaluation images; nothing is fitted
to them).
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import logging
import re
import sys
import tarfile
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lightproto._io import atomic_write_bytes
from lightproto.features.ssd import SSD_HEAD_FILE, Oidv4Detector, SSDHead
from lightproto.features.mobilenet import (
    TF_LAYER_NAMES,
    FoldedConv,
    MobileNetV2Trunk,
    folded_to_state_dict,
    load_trunk_state_dict,
)

log = logging.getLogger("convert_mediapipe_ssd")

PACKAGE = "@mediapipe/objectron@0.4.1675468480"
TARBALL_SHA256 = "fc3e37b326b05e8f596099c90b3e0931b05a56cd3160b9ac450b621794bac94c"
MODEL_NAME = "object_detection_ssd_mobilenetv2_oidv4_fp16.tflite"
MODEL_SHA256 = "d0a5255bf8c4f5a0bc4240741a76c41d5e939f7655078f945f50ab53a9375da6"
LABEL_MAP = "object_detection_oidv4_labelmap.txt"
PACKED_DATA = "objectron_solution_packed_assets.data"
PACKED_LOADER = "objectron_solution_packed_assets_loader.js"
_PREFIX = "FeatureExtractor/MobilenetV2/"
#: TF layers whose stride is 2 (all others: 1).
_STRIDE_2 = {"Conv", "expanded_conv_1/depthwise", "expanded_conv_3/depthwise", "expanded_conv_6/depthwise",
             "expanded_conv_13/depthwise"}  # fmt: skip


def sha256(data: bytes) -> str:
    """Hex sha256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


# --------------------------------------------------------------------------------------------
# 1. the .tflite out of the npm package


def packed_byte_range(loader_js: str, name: str) -> tuple[int, int]:
    """(start, end) of the packed file whose name ends with ``name``, read from the emscripten loader.

    The loader embeds ``loadPackage({"files": [{"filename": ..., "start": ..., "end": ...}, ...],
    "remote_package_size": ...})``.

    Raises:
        ValueError: if the loader lists no such file.
    """
    match = re.search(r'"files"\s*:\s*(\[.*?\])', loader_js, flags=re.S)
    if match is None:
        raise ValueError(f"{PACKED_LOADER} has no 'files' list")
    for entry in json.loads(match.group(1)):
        if str(entry["filename"]).endswith("/" + name):
            return int(entry["start"]), int(entry["end"])
    raise ValueError(f"{PACKED_LOADER} lists no {name}")


def _package_files(source: Path, names: Iterable[str]) -> dict[str, bytes]:
    """Read ``package/<name>`` for each name from an npm tarball or an unpacked package folder."""
    out: dict[str, bytes] = {}
    if source.is_dir():
        root = source / "package" if (source / "package").is_dir() else source
        for n in names:
            out[n] = (root / n).read_bytes()
        return out
    data = source.read_bytes()
    digest = sha256(data)
    if digest != TARBALL_SHA256:
        raise SystemExit(f"{source}: sha256 {digest}, expected {TARBALL_SHA256} ({PACKAGE})")
    log.info("tarball %s: sha256 %s (as expected)", source.name, digest)
    with tarfile.open(fileobj=io.BytesIO(data), mode="r:gz") as tar:
        for n in names:
            member = tar.extractfile(f"package/{n}")
            if member is None:
                raise SystemExit(f"{source} has no package/{n}")
            out[n] = member.read()
    return out


def extract_tflite(source: Path) -> tuple[bytes, list[str]]:
    """The SSD model's bytes (sha256 checked) and its labels from a tarball, a package folder or a ``.tflite``.

    The labels (index 0 is the background) come from the packed label map; a bare ``.tflite``
    has none (empty list).
    """
    labels: list[str] = []
    if source.suffix == ".tflite":
        model = source.read_bytes()
    else:
        files = _package_files(source, (PACKED_DATA, PACKED_LOADER))
        loader = files[PACKED_LOADER].decode("utf-8")
        start, end = packed_byte_range(loader, MODEL_NAME)
        log.info("%s: %s at bytes %d-%d", PACKED_DATA, MODEL_NAME, start, end)
        model = files[PACKED_DATA][start:end]
        lo, hi = packed_byte_range(loader, LABEL_MAP)
        labels = files[PACKED_DATA][lo:hi].decode("utf-8").splitlines()
    digest = sha256(model)
    if digest != MODEL_SHA256:
        raise SystemExit(f"{MODEL_NAME}: sha256 {digest}, expected {MODEL_SHA256}")
    log.info("%s: %d bytes, sha256 %s (as expected)", MODEL_NAME, len(model), digest)
    return model, labels


# --------------------------------------------------------------------------------------------
# 2. the trunk's weights with the tflite parser


def _layer_of(output_name: str) -> str | None:
    """The trunk layer an op's output tensor belongs to (TFLite joins fused names with ';'; the first is the op's)."""
    first = output_name.split(";")[0]
    m = re.match(re.escape(_PREFIX) + r"(Conv|Conv_1|expanded_conv(?:_\d+)?/(?:expand|depthwise|project))/", first)
    return m.group(1) if m else None


def _head_key(output_name: str) -> str | None:
    """The :class:`~lightproto.features.ssd.SSDHead` module of a head conv's output tensor (None: not one).

    ``BoxPredictor_<l>/BoxEncodingPredictor`` -> ``box.<l>``, ``BoxPredictor_<l>/ClassPredictor`` ->
    ``cls.<l>``, ``layer_19_<j>_Conv2d_<k>_...`` (j = 1: the 1x1, 2: the 3x3 stride 2; k = 2..5) ->
    ``extras.<k - 2>.<j - 1>``.

    Example:
        >>> _head_key("FeatureExtractor/MobilenetV2/layer_19_2_Conv2d_4_3x3_s2_256/Relu6")
        'extras.2.1'
        >>> _head_key("BoxPredictor_5/ClassPredictor/BiasAdd;other")
        'cls.5'
    """
    first = output_name.split(";")[0]
    m = re.match(r"BoxPredictor_(\d)/(BoxEncodingPredictor|ClassPredictor)/", first)
    if m:
        return f"{'box' if m.group(2) == 'BoxEncodingPredictor' else 'cls'}.{m.group(1)}"
    m = re.match(re.escape(_PREFIX) + r"layer_19_([12])_Conv2d_([2-5])_", first)
    if m:
        return f"extras.{int(m.group(2)) - 2}.{int(m.group(1)) - 1}"
    return None


def head_state_dict(convs: dict[str, FoldedConv]) -> dict[str, torch.Tensor]:
    """:class:`~lightproto.features.ssd.SSDHead`'s state dict from the head's folded convs (OHWI -> OIHW).

    Raises:
        SystemExit: if a conv is missing or has the wrong shape.
    """
    reference = SSDHead().state_dict()
    out: dict[str, torch.Tensor] = {}
    for key, conv in convs.items():
        out[f"{key}.weight"] = torch.from_numpy(np.ascontiguousarray(conv.weight.transpose(0, 3, 1, 2)))
        out[f"{key}.bias"] = torch.from_numpy(np.ascontiguousarray(conv.bias))
    if set(out) != set(reference):
        raise SystemExit(f"head convs {sorted(set(reference) ^ set(out))[:4]} missing or unexpected")
    for k, ref in reference.items():
        if tuple(out[k].shape) != tuple(ref.shape):
            raise SystemExit(f"{k}: shape {tuple(out[k].shape)}, expected {tuple(ref.shape)}")
    return out


def read_convs(
    model: bytes,
) -> tuple[dict[str, FoldedConv], dict[str, int], dict[str, FoldedConv], dict[str, str]]:
    """The folded convs of the SSD model: the trunk's 52 and the head's 20.

    Returns:
        The trunk's convs by TF layer name, each trunk layer's output tensor index, the head's
        convs by :class:`~lightproto.features.ssd.SSDHead` module name (``extras.i.j``, ``box.l``,
        ``cls.l``), and the name of each head conv's input tensor.

    Raises:
        SystemExit: if an op's options are not what the MobileNetV2 trunk needs.
    """
    import tflite
    from tflite.ActivationFunctionType import ActivationFunctionType
    from tflite.BuiltinOperator import BuiltinOperator
    from tflite.Padding import Padding
    from tflite.TensorType import TensorType

    m = tflite.Model.GetRootAsModel(model, 0)
    g = m.Subgraphs(0)
    op_names = {v: k for k, v in vars(BuiltinOperator).items() if not k.startswith("_")}
    producer: dict[int, Any] = {}
    for i in range(g.OperatorsLength()):
        op = g.Operators(i)
        for j in range(op.OutputsLength()):
            producer[op.Outputs(j)] = op

    def opcode(op: Any) -> str:
        code = m.OperatorCodes(op.OpcodeIndex())
        return op_names[max(code.BuiltinCode(), code.DeprecatedBuiltinCode())]

    def constant(index: int) -> np.ndarray:
        """A weight tensor's values, following a DEQUANTIZE op to its fp16 buffer."""
        op = producer.get(index)
        if op is not None:
            if opcode(op) != "DEQUANTIZE":
                raise SystemExit(f"weight tensor {g.Tensors(index).Name()} comes from {opcode(op)}, not DEQUANTIZE")
            index = op.Inputs(0)
        t = g.Tensors(index)
        dtype = {TensorType.FLOAT16: np.float16, TensorType.FLOAT32: np.float32}[t.Type()]
        raw = m.Buffers(t.Buffer()).DataAsNumpy()
        return np.frombuffer(raw.tobytes(), dtype=dtype).reshape(t.ShapeAsNumpy()).astype(np.float32)

    layers: dict[str, FoldedConv] = {}
    outputs: dict[str, int] = {}
    head: dict[str, FoldedConv] = {}
    head_inputs: dict[str, str] = {}
    for i in range(g.OperatorsLength()):
        op = g.Operators(i)
        kind = opcode(op)
        if kind not in ("CONV_2D", "DEPTHWISE_CONV_2D"):
            continue
        out_name = g.Tensors(op.Outputs(0)).Name().decode()
        layer = _layer_of(out_name)
        if layer is None:  # SSD extra layers and box predictors
            key = _head_key(out_name)
            if key is None:
                raise SystemExit(f"unexpected conv {out_name}")
            table = op.BuiltinOptions()
            opts = tflite.Conv2DOptions()
            opts.Init(table.Bytes, table.Pos)
            predictor = key.startswith(("box", "cls"))
            want = (2 if key.startswith("extras") and key.endswith(".1") else 1,
                    ActivationFunctionType.NONE if predictor else ActivationFunctionType.RELU6)
            got = (opts.StrideH(), opts.FusedActivationFunction())
            if kind != "CONV_2D" or got != want or opts.StrideW() != want[0] or opts.Padding() != Padding.SAME:
                raise SystemExit(f"{out_name}: {kind} stride/activation {got}, expected {want}, SAME padding")
            head[key] = FoldedConv(constant(op.Inputs(1)), constant(op.Inputs(2)))
            head_inputs[key] = g.Tensors(op.Inputs(0)).Name().decode().split(";")[0]
            continue
        table = op.BuiltinOptions()
        opts = tflite.Conv2DOptions() if kind == "CONV_2D" else tflite.DepthwiseConv2DOptions()
        opts.Init(table.Bytes, table.Pos)
        want_stride = 2 if layer in _STRIDE_2 else 1
        want_act = ActivationFunctionType.NONE if layer.endswith("project") else ActivationFunctionType.RELU6
        if (opts.StrideH(), opts.StrideW()) != (want_stride, want_stride) or opts.Padding() != Padding.SAME:
            raise SystemExit(f"{layer}: stride {opts.StrideH(), opts.StrideW()} padding {opts.Padding()} unexpected")
        if opts.FusedActivationFunction() != want_act:
            raise SystemExit(f"{layer}: fused activation {opts.FusedActivationFunction()}, expected {want_act}")
        if kind == "DEPTHWISE_CONV_2D" and opts.DepthMultiplier() not in (0, 1):
            raise SystemExit(f"{layer}: depth multiplier {opts.DepthMultiplier()}")
        if (kind == "DEPTHWISE_CONV_2D") != layer.endswith("depthwise"):
            raise SystemExit(f"{layer} is a {kind}")
        layers[layer] = FoldedConv(constant(op.Inputs(1)), constant(op.Inputs(2)))
        outputs[layer] = op.Outputs(0)
    missing = [n for n in TF_LAYER_NAMES if n not in layers]
    if missing:
        raise SystemExit(f"the model lacks trunk layers {missing}")
    return layers, outputs, head, head_inputs


# --------------------------------------------------------------------------------------------
# 3./4. the state dict


def storable(state_dict: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Conv weights as float16 (exact: the model's weights are fp16), BatchNorm vectors float32."""
    return {k: (v.half() if v.ndim == 4 else v).contiguous() for k, v in state_dict.items()}


# --------------------------------------------------------------------------------------------
# 5. verification against the LiteRT interpreter


def _photos(size: int = 300) -> dict[str, np.ndarray]:
    """scikit-image sample photos as (size, size, 3) uint8 RGB (bilinear resize, as MediaPipe's resize)."""
    from skimage import data
    from skimage.transform import resize

    out = {}
    for name in ("coffee", "camera", "astronaut", "chelsea"):
        img = getattr(data, name)()
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        img = resize(img[..., :3], (size, size), order=1, anti_aliasing=True, preserve_range=True)
        out[name] = np.clip(np.round(img), 0, 255).astype(np.uint8)
    return out


def _hook_modules(trunk: MobileNetV2Trunk) -> dict[str, torch.nn.Module]:
    """TF layer name -> the torch module whose output is that TFLite op's output (after ReLU6 / before the add)."""
    from lightproto.features.mobilenet import _bn_prefix, _tf_names

    modules = dict(trunk.named_modules())
    out = {}
    for tf_name, prefix in _tf_names():
        if tf_name.endswith("project"):
            out[tf_name] = modules[_bn_prefix(prefix)]  # linear: the folded BN's output
        else:
            out[tf_name] = modules[prefix.rsplit(".", 1)[0]]  # the ConvBNAct, ReLU6 included
    return out


def _stage_of(tf_name: str) -> str:
    return tf_name.split("/")[0]


def verify(model: bytes, trunk_file: Path, outputs: dict[str, int], labels: list[str]) -> float:
    """Print the largest relative error per stage of the torch trunk vs LiteRT; return the overall largest."""
    from ai_edge_litert.interpreter import Interpreter

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / MODEL_NAME
        path.write_bytes(model)
        interp = Interpreter(model_path=str(path), experimental_preserve_all_tensors=True)
    interp.allocate_tensors()
    inp = interp.get_input_details()[0]
    if tuple(inp["shape"]) != (1, 300, 300, 3):
        raise SystemExit(f"unexpected input {inp['shape']}")
    results: dict[str, dict[str, float]] = {"tf-same": {}, "symmetric": {}}
    for padding in results:
        trunk = MobileNetV2Trunk(tf_same=padding == "tf-same").eval()
        trunk.load_state_dict(load_trunk_state_dict(trunk_file))
        captured: dict[str, torch.Tensor] = {}
        for name, module in _hook_modules(trunk).items():
            module.register_forward_hook(lambda _m, _i, o, name=name, into=captured: into.__setitem__(name, o.detach()))
        for photo, img in _photos().items():
            x = img.astype(np.float32)[None] / 127.5 - 1.0  # MediaPipe's normalisation
            interp.set_tensor(inp["index"], x)
            interp.invoke()
            with torch.no_grad():
                trunk(torch.from_numpy(x).permute(0, 3, 1, 2).contiguous())
            for name in TF_LAYER_NAMES:
                ref = interp.get_tensor(outputs[name])[0].transpose(2, 0, 1)
                got = captured[name][0].numpy()
                if got.shape != ref.shape:
                    raise SystemExit(f"{name}: torch {got.shape} vs tflite {ref.shape}")
                err = float(np.abs(got - ref).max() / max(float(np.abs(ref).max()), 1e-12))
                stage = _stage_of(name)
                results[padding][stage] = max(results[padding].get(stage, 0.0), err)
            if padding == "tf-same" and photo == "coffee":
                _print_top_classes(interp, labels)
    print(f"{'stage':<20} {'TF SAME (shipped)':>18} {'symmetric (wrong)':>18}")
    for stage in results["tf-same"]:
        print(f"{stage:<20} {results['tf-same'][stage]:>18.2e} {results['symmetric'][stage]:>18.2e}")
    worst = max(results["tf-same"].values())
    print(f"largest relative error, TF SAME padding: {worst:.2e} (4 photos x 52 convs)")
    return worst


def verify_ssd(model: bytes, trunk_file: Path, head_file: Path) -> float:
    """Compare the whole torch SSD with LiteRT's raw outputs on the photos; return the largest relative error.

    Prints, per photo, the error of the box encodings and of the class logits, and the best
    class of each network, which must agree.
    """
    from ai_edge_litert.interpreter import Interpreter

    from lightproto.features.mobilenet import load_trunk_state_dict as load_trunk
    from lightproto.features.ssd import _load_head_state_dict

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / MODEL_NAME
        path.write_bytes(model)
        interp = Interpreter(model_path=str(path))
    interp.allocate_tensors()
    inp = interp.get_input_details()[0]
    names = {d["name"]: d["index"] for d in interp.get_output_details()}
    det = Oidv4Detector(load_trunk(trunk_file), _load_head_state_dict(head_file))
    worst = 0.0
    print(f"{'photo':<12} {'encodings':>10} {'logits':>10}  best class (torch / tflite)")
    for photo, img in _photos().items():
        x = img.astype(np.float32)[None] / 127.5 - 1.0
        interp.set_tensor(inp["index"], x)
        interp.invoke()
        ref_enc = interp.get_tensor(names["raw_outputs/box_encodings"])[0]
        ref_cls = interp.get_tensor(names["raw_outputs/class_predictions"])[0]
        enc, cls = det.raw(torch.from_numpy(x).permute(0, 3, 1, 2).contiguous())
        errs = [float(np.abs(a[0].numpy() - b).max() / np.abs(b).max()) for a, b in ((enc, ref_enc), (cls, ref_cls))]
        best = [divmod(int(np.argmax(c[:, 1:])), c.shape[1] - 1)[1] + 1 for c in (cls[0].numpy(), ref_cls)]
        print(f"{photo:<12} {errs[0]:>10.2e} {errs[1]:>10.2e}  {best[0]} / {best[1]}")
        if best[0] != best[1]:
            raise SystemExit(f"{photo}: the best class differs ({best[0]} vs {best[1]})")
        worst = max(worst, *errs)
    return worst


def check_torchvision(trunk_file: Path) -> None:
    """Check the layout claim against torchvision, if it is installed.

    torchvision's ``mobilenet_v2`` must load the file strictly, and its ``features`` must compute
    what lightproto's trunk with symmetric padding computes.
    """
    try:
        import torchvision
    except ImportError:
        print("torchvision not installed: the torchvision cross-check is skipped")
        return
    tv = torchvision.models.mobilenet_v2(weights=None).eval()
    sd = load_trunk_state_dict(trunk_file)
    head = {k: v for k, v in tv.state_dict().items() if k.startswith("classifier.")}
    tv.load_state_dict({**sd, **head}, strict=True)
    ours = MobileNetV2Trunk(tf_same=False).eval()
    ours.load_state_dict(sd)
    x = torch.rand(1, 3, 96, 128, generator=torch.Generator().manual_seed(0)) * 2 - 1
    with torch.no_grad():
        a, b = tv.features(x), ours(x)
    err = float((a - b).abs().max() / a.abs().max())
    print(f"torchvision {torchvision.__version__} mobilenet_v2 loads the file (strict); features vs ours: {err:.1e}")


def _print_top_classes(interp: Any, labels: list[str]) -> None:
    """The SSD's best classes on the photo (sanity check that the interpreter runs the real model)."""
    names = {d["name"]: d["index"] for d in interp.get_output_details()}
    key = next((k for k in names if "class_predictions" in k), None)
    if key is None:
        return
    scores = 1.0 / (1.0 + np.exp(-interp.get_tensor(names[key])[0]))  # (anchors, 24) logits
    best = scores[:, 1:].max(axis=0)
    top = [int(i) + 1 for i in np.argsort(best)[::-1][:2]]
    named = [(labels[i] if i < len(labels) else str(i), round(float(best[i - 1]), 3)) for i in top]
    print("coffee photo, the SSD's best classes:", named)


# --------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("source", type=Path, help="the npm tarball, an unpacked package folder or the .tflite")
    p.add_argument("--out", type=Path, default=Path("lightproto/models/mobilenet_v2_oidv4_trunk.pt"))
    p.add_argument("--head-out", type=Path, default=Path("lightproto/models") / SSD_HEAD_FILE.name,
                   help="where the SSD head (extra levels and predictors) goes")
    p.add_argument("--no-verify", action="store_true", help="skip the LiteRT comparison")
    p.add_argument("--tolerance", type=float, default=1e-3, help="largest accepted relative error (fp32 vs XNNPACK)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")

    model, labels = extract_tflite(args.source)
    layers, outputs, head, head_inputs = read_convs(model)
    first_input = head_inputs["box.0"]
    if "expanded_conv_13/expand" not in first_input:
        raise SystemExit(f"BoxPredictor_0 reads {first_input}, expected expanded_conv_13's expansion")
    files = ((args.out, storable(folded_to_state_dict(layers))), (args.head_out, storable(head_state_dict(head))))
    for path, sd in files:
        buf = io.BytesIO()  # saved to memory first: torch.save names the archive after the file (a random temp name)
        torch.save(sd, buf)
        atomic_write_bytes(path, buf.getvalue())
        n_params = sum(v.numel() for k, v in sd.items() if k.endswith(("weight", "bias")))
        log.info("wrote %s (%d tensors, %d parameters)", path, len(sd), n_params)
        log.info("%s: sha256 %s", path.name, sha256(path.read_bytes()))
    if args.no_verify:
        return 0
    check_torchvision(args.out)
    worst = verify(model, args.out, outputs, labels)
    worst = max(worst, verify_ssd(model, args.out, args.head_out))
    if worst > args.tolerance:
        print(f"FAILED: {worst:.2e} > {args.tolerance:.0e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
