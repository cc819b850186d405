"""Starts training from an exported graph instead of a checkpoint (fine-tuning a bundled graph
when its PyTorch checkpoint is gone).

The export runs in eval mode, so ONNX Runtime's graph has every BatchNorm folded into the
convolution before it: weight W' = W·γ/√(σ² + ε), bias b' = β − μ·γ/√(σ² + ε). The folded
weights go back into the same network with each BatchNorm set to the identity affine map that
carries the bias: γ = 1, β = b', μ = 0, σ² = 1 − ε. Those BatchNorms must then stay in eval mode
(statistics frozen, γ and β trained): in train mode they would normalise by batch statistics
that the folded weights were never made for. `freeze_batchnorm` does that after every
`net.train()`.

Frozen, they do not normalise at all, and the network trains as one without BatchNorm.
`recalibrate_batchnorm` gives them back: it measures each BatchNorm's input statistics μ, σ² on
training frames and sets them as its running statistics with γ = √(σ² + ε) and β = b' + μ,
which is the same map (y = x + b') in eval mode, and in train mode normalises by the batch as a
BatchNorm does (models/README.md, the street card, has the first runs' validation losses).

A graph of another representation (a box graph for a polygon network) loads all but its output
convolutions whole; of those, each anchor's detection channels (xy, wh, objectness, classes)
are copied and the network's own shape channels keep their initialisation; the check against
ONNX Runtime then compares the detection channels only.

Convolutions are matched by name: the exporter names each Conv node after its module path
(`/encoder/layer2/layer2.0/downsample/downsample.0/Conv` is `encoder.layer2.0.downsample.0`),
and every shape is checked.
"""

import json

import numpy as np
import torch
from torch import nn


def _conv_bn_pairs(module: nn.Module):
    """(conv name, conv, following BatchNorm or None), in registration order: each BatchNorm
    normalises the convolution registered just before it (cbl, BasicBlock, the stem)."""
    pairs, last = [], None
    for name, m in module.named_modules():
        if isinstance(m, nn.Conv2d):
            last = [name, m, None]
            pairs.append(last)
        elif isinstance(m, nn.BatchNorm2d):
            if last is None or last[2] is not None:
                raise ValueError(f"BatchNorm {name} follows no convolution")
            last[2] = m
    return pairs


def _module_name(node_name: str) -> str:
    """The module path of an exported node: each scope is a child's name, spelled either alone
    (`conv1`) or extending its parent's (`layer1` then `layer1.0`, i.e. child `0`)."""
    parts = node_name.strip("/").split("/")[:-1]
    full, prev = parts[0], parts[0]
    for p in parts[1:]:
        child = p[len(prev) + 1:] if p.startswith(prev + ".") else p
        full, prev = f"{full}.{child}", p
    return full


def load_onnx(single: nn.Module, path: str):
    """Loads the folded weights of the graph at `path` into `single` (a SingleRepresentation:
    module names encoder.*, decoder.*, block.*). Returns the graph's fisheyedet metadata."""
    convs, meta = _graph_convs(path)
    shared = _shared_channels(single, meta)
    pairs = _conv_bn_pairs(single)
    if len(pairs) != len(convs):
        raise ValueError(f"{path}: {len(convs)} convolutions, the network has {len(pairs)}")
    with torch.no_grad():
        for name, conv, bn in pairs:
            if name not in convs:
                raise ValueError(f"{path}: no convolution named {name}")
            w, b = convs[name]
            if shared and tuple(w.shape) != tuple(conv.weight.shape) and bn is None:
                # An output conv of another representation: per anchor, its detection
                # channels; the network's own shape channels keep their initialisation.
                na, (cpa_net, cpa_graph, k) = len(meta["anchors"][0]), shared
                if w.shape[0] != na * cpa_graph or conv.weight.shape[0] != na * cpa_net:
                    raise ValueError(f"{name}: graph {w.shape}, network {tuple(conv.weight.shape)}")
                for a in range(na):
                    conv.weight[a * cpa_net:a * cpa_net + k] = torch.from_numpy(np.array(w[a * cpa_graph:a * cpa_graph + k]))
                    conv.bias[a * cpa_net:a * cpa_net + k] = torch.from_numpy(np.array(b[a * cpa_graph:a * cpa_graph + k]))
                continue
            if tuple(w.shape) != tuple(conv.weight.shape):
                raise ValueError(f"{name}: graph {w.shape}, network {tuple(conv.weight.shape)}")
            conv.weight.copy_(torch.from_numpy(np.array(w)))
            if bn is None:
                conv.bias.copy_(torch.from_numpy(np.array(b)))
            else:
                bn.weight.fill_(1.0)
                bn.bias.copy_(torch.from_numpy(np.array(b)))
                bn.running_mean.zero_()
                bn.running_var.fill_(1.0 - bn.eps)
    if shared:
        print(f"{path}: a {meta['representation']} graph; its encoder, decoder and detection "
              f"channels loaded, the shape channels new", flush=True)
    _check_against_runtime(single, path, meta)
    return meta


def _graph_convs(path: str):
    """({module path: [folded weight, bias]} of every Conv, fisheyedet metadata) of a graph."""
    import onnx
    from onnx import numpy_helper

    model = onnx.load(path)
    inits = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}
    # Graphs stored compactly (scripts/compact-graph.py) keep fp16 initialisers, each followed
    # by a Cast to fp32: the Cast's output is the weight.
    for node in model.graph.node:
        if node.op_type == "Cast" and node.input[0] in inits:
            inits[node.output[0]] = inits[node.input[0]].astype(np.float32)
    convs = {}
    for node in model.graph.node:
        if node.op_type == "Conv":
            convs[_module_name(node.name)] = [inits[i] for i in node.input[1:] if i in inits]
    return convs, json.loads({p.key: p.value for p in model.metadata_props}["fisheyedet"])


def output_convs(single: nn.Module):
    """(name, conv) of the output convolutions: those with no BatchNorm after them."""
    return [(name, conv) for name, conv, bn in _conv_bn_pairs(single) if bn is None]


def load_shape_channels(single: nn.Module, path: str, anchors):
    """Copies the shape channels (each anchor's channels after xy, wh, objectness and the
    classes: rays, angle, axes) of the output convolutions of the graph at `path`, which has the
    network's own representation, into `single`; all else stays. For a polygon network made of a
    box graph (`load_onnx`) and the polygon graph that box graph was trained from: their
    encoders are near each other, so the old rays are a start far better than fresh ones.
    `anchors` (per scale, [w, h] in input pixels) must be the graph's. Returns the number of
    channels copied."""
    convs, meta = _graph_convs(path)
    if _shared_channels(single, meta) is not None:
        raise ValueError(f"{path}: a {meta['representation']} graph; the shape channels need the network's own representation")
    if [[list(map(float, a)) for a in s] for s in meta["anchors"]] != [[list(map(float, a)) for a in s] for s in anchors]:
        raise ValueError(f"{path}: anchors {meta['anchors']} differ from the network's {anchors}")
    cpa, k, na = single.block.cpa, 5 + len(meta["classes"]), len(meta["anchors"][0])
    n = 0
    with torch.no_grad():
        for name, conv in output_convs(single):
            w, b = convs[name]
            if tuple(w.shape) != tuple(conv.weight.shape):
                raise ValueError(f"{name}: graph {w.shape}, network {tuple(conv.weight.shape)}")
            for a in range(na):
                rows = slice(a * cpa + k, (a + 1) * cpa)
                conv.weight[rows] = torch.from_numpy(np.array(w[rows]))
                conv.bias[rows] = torch.from_numpy(np.array(b[rows]))
                n += rows.stop - rows.start
    print(f"{path}: its shape channels loaded ({n} output channels)", flush=True)
    return n


def train_shape_only(single: nn.Module, classes: int):
    """Freezes all of `single` but the shape channels of its output convolutions (gradient
    masks on the detection rows), so that a polygon network keeps the objectness and classes of
    the box graph it was made from, and with them its people (docs/training.md). The caller
    must keep BatchNorms in eval mode and use no weight decay. Returns the trainable tensors."""
    for p in single.parameters():
        p.requires_grad_(False)
    cpa, k = single.block.cpa, 5 + classes
    trainable = []
    for _, conv in output_convs(single):
        mask = torch.ones(conv.weight.shape[0])
        for a in range(conv.weight.shape[0] // cpa):
            mask[a * cpa:a * cpa + k] = 0
        for p in (conv.weight, conv.bias):
            p.requires_grad_(True)
            m = mask.view(-1, *([1] * (p.dim() - 1))).to(p.device)
            p.register_hook(lambda g, m=m: g * m)
            trainable.append(p)
    return trainable


def _shared_channels(single: nn.Module, meta):
    """None when the graph at hand has the network's representation; otherwise (channels per
    anchor of the network, of the graph, the leading ones both have: xy, wh, objectness and the
    classes), so that a polygon network can start from a box graph's detection channels."""
    from reps import extra_channels

    rep = meta["representation"]
    graph_rep = f"polygon{meta['rays']}" if rep == "polygon" else rep
    cpa_graph = 5 + len(meta["classes"]) + extra_channels(graph_rep)
    cpa_net = single.block.cpa
    return None if cpa_graph == cpa_net else (cpa_net, cpa_graph, 5 + len(meta["classes"]))


def runtime_diff(single: nn.Module, path: str, x: np.ndarray, shared=None) -> float:
    """Max |difference| of the raw heads between `single` (in eval mode, its mode restored
    after) and ONNX Runtime running the graph at `path`, on the batch `x` [N, 3, H, W]. The
    one check of a network against its graph: `export.py` after exporting, `load_onnx` after
    loading (`shared`, from `_shared_channels`: only the channels both have)."""
    import onnxruntime as ort

    sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    want = sess.run(None, {sess.get_inputs()[0].name: x})
    was = single.training
    single.eval()
    with torch.no_grad():
        got = [t.numpy() for t in single(torch.from_numpy(x))]
    single.train(was)
    if shared:
        cpa_net, cpa_graph, k = shared
        pick = lambda t, cpa: t.reshape(t.shape[0], -1, cpa, *t.shape[2:])[:, :, :k]
        got, want = [pick(t, cpa_net) for t in got], [pick(t, cpa_graph) for t in want]
    return max(float(np.abs(a - b).max()) for a, b in zip(got, want))


def _check_against_runtime(single: nn.Module, path: str, meta, tolerance=1e-4):
    """The loaded network must give ONNX Runtime's outputs (seeded noise, batch 2; eval mode,
    which for these BatchNorms is also frozen train mode)."""
    w, h = meta["input"]["width"], meta["input"]["height"]
    x = np.random.default_rng(0).standard_normal((2, 3, h, w)).astype(np.float32)
    diff = runtime_diff(single, path, x, _shared_channels(single, meta))
    if diff > tolerance:
        raise ValueError(f"{path}: the loaded network differs from ONNX Runtime by {diff:.2e} > {tolerance}")
    print(f"{path}: loaded; PyTorch vs ONNX Runtime max |diff| {diff:.2e}", flush=True)


def recalibrate_batchnorm(single: nn.Module, path: str, meta, batches):
    """After `load_onnx` (`meta` is what it returned): each BatchNorm's running statistics from
    `batches` (a list of [N, 3, H, W] float32 arrays, at the training input, which may be larger
    than the graph's), with γ and β chosen so that eval mode keeps each BatchNorm's affine map
    y = a·x + c, so the network still gives ONNX Runtime's outputs (checked as `load_onnx`
    checks, at the graph's own input size). Returns the number of BatchNorms."""
    bns = [m for m in single.modules() if isinstance(m, nn.BatchNorm2d)]
    acc = {id(m): [0.0, 0.0, 0] for m in bns}

    def hook(m, inputs):
        x = inputs[0].detach().double()
        a = acc[id(m)]
        a[0] = a[0] + x.sum((0, 2, 3))
        a[1] = a[1] + (x * x).sum((0, 2, 3))
        a[2] += x.shape[0] * x.shape[2] * x.shape[3]

    handles = [m.register_forward_pre_hook(hook) for m in bns]
    was = single.training
    single.eval()
    try:
        with torch.no_grad():
            for x in batches:
                single(torch.from_numpy(np.ascontiguousarray(x)))
    finally:
        for h in handles:
            h.remove()
        single.train(was)
    with torch.no_grad():
        for m in bns:
            s1, s2, n = acc[id(m)]
            if n == 0:
                raise ValueError("recalibrate_batchnorm: no frames went through the network")
            mu = s1 / n
            var = (s2 / n - mu * mu).clamp(min=0)
            a = m.weight.double() / torch.sqrt(m.running_var.double() + m.eps)
            c = m.bias.double() - m.running_mean.double() * a
            m.running_mean.copy_(mu.float())
            m.running_var.copy_(var.float())
            m.weight.copy_((a * torch.sqrt(var + m.eps)).float())
            m.bias.copy_((c + a * mu).float())
    _check_against_runtime(single, path, meta)
    return len(bns)


def freeze_batchnorm(net: nn.Module):
    """Every BatchNorm to eval mode (frozen statistics; γ and β still train)."""
    for m in net.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.eval()
