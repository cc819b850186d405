"""fp32 graphs from the int8 ones (quantize.py's QDQ form), so that `train.py --init-onnx` can
start from a graph that was committed only as int8 (the street polygon graph of 2026-12-21,
models/int8/polygon24-int8.onnx since it became the bundled polygon24).

    .venv-train/bin/python models/training/dequantize.py models/int8/polygon24-int8.onnx out/p24s.onnx

Every DequantizeLinear of a stored tensor (the int8 weights, the int32 biases) becomes the fp32
tensor it computes, (q - zero_point) * scale, per channel along its axis; every
QuantizeLinear → DequantizeLinear pair on an activation is removed, its consumers reading the
unquantised activation (through a Relu where the pair clipped at zero: the quantiser drops
the ReLUs that a uint8 quantisation from 0 performs). The result is the int8 graph's own
weights without the activations' rounding: load_onnx's check (PyTorch against ONNX Runtime,
1e-4) holds for it exactly as for an exported graph. Inputs, outputs and the `fisheyedet`
metadata are kept ("-int8" dropped from the name). Written by hand: onnxruntime.quantization has no inverse of quantize_static.
"""

import argparse
import json

import numpy as np
import onnx
from onnx import helper, numpy_helper

METADATA_KEY = "fisheyedet"


def _dequantized(q, scale, zero, axis):
    q, scale = q.astype(np.float32), scale.astype(np.float32)
    zero = np.zeros_like(scale) if zero is None else zero.astype(np.float32)
    if scale.ndim == 1 and q.ndim > 1:
        shape = [1] * q.ndim
        shape[axis] = -1
        scale, zero = scale.reshape(shape), zero.reshape(shape)
    return ((q - zero) * scale).astype(np.float32)


def dequantize(model: onnx.ModelProto) -> onnx.ModelProto:
    graph = model.graph
    inits = {i.name: numpy_helper.to_array(i) for i in graph.initializer}
    producer = {o: n for n in graph.node for o in n.output}
    rename, keep, new_inits = {}, [], {}
    for node in graph.node:
        if node.op_type == "DequantizeLinear":
            axis = next((a.i for a in node.attribute if a.name == "axis"), 1)
            src = node.input[0]
            zero = inits.get(node.input[2]) if len(node.input) > 2 and node.input[2] else None
            if src in inits:
                new_inits[node.output[0]] = _dequantized(inits[src], inits[node.input[1]], zero, axis)
                continue
            q = producer.get(src)
            if q is not None and q.op_type == "QuantizeLinear":
                qzero = inits.get(q.input[2]) if len(q.input) > 2 and q.input[2] else None
                if qzero is not None and qzero.dtype == np.uint8 and not qzero.any():
                    # The quantiser drops a ReLU whose output it quantises as uint8 from 0: the
                    # clipping at 0 is the ReLU. Without the pair it must be put back.
                    keep.append(helper.make_node("Relu", [q.input[0]], [node.output[0]], name=node.name + "_Relu"))
                else:
                    rename[node.output[0]] = q.input[0]
                continue
            raise ValueError(f"{node.name}: a DequantizeLinear of neither a stored tensor nor a QuantizeLinear")
        if node.op_type == "QuantizeLinear":
            continue
        keep.append(node)

    def source(name):
        while name in rename:
            name = rename[name]
        return name

    for node in keep:
        for i, name in enumerate(node.input):
            node.input[i] = source(name)
    for out in graph.output:
        if out.name in rename:
            raise ValueError(f"output {out.name} is quantised: not a quantize.py graph")
    used = {name for node in keep for name in node.input}
    stored = [i for i in graph.initializer if i.name in used and i.name not in new_inits]
    stored += [numpy_helper.from_array(a, name) for name, a in new_inits.items() if name in used]
    new_graph = helper.make_graph(keep, graph.name, graph.input, graph.output, stored)
    out = helper.make_model(new_graph, opset_imports=model.opset_import, producer_name="fisheyedet dequantize.py")
    out.ir_version = model.ir_version
    for p in model.metadata_props:
        value = p.value
        if p.key == METADATA_KEY:
            meta = json.loads(value)
            if meta.get("name", "").endswith("-int8"):
                meta["name"] = meta["name"][: -len("-int8")]
            value = json.dumps(meta)
        out.metadata_props.add(key=p.key, value=value)
    onnx.checker.check_model(out)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("int8", help="an int8 graph from quantize.py")
    ap.add_argument("out", help="the fp32 graph to write")
    args = ap.parse_args()
    onnx.save(dequantize(onnx.load(args.int8)), args.out)
    print(f"{args.out}: fp32 graph of {args.int8}")


if __name__ == "__main__":
    main()
