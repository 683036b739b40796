"""Split an exported model into its two per-view branches, for one view per thread.

    python -m democap_model.split_views model/democap-int8.onnx [model/democap-fp32.onnx ...]

The exported graph (net.Exported) runs the body once per view as batch 1 and then fuses the
two views' CoM3D estimates:

    x = (x_front + 1 - x_back) / 2,  y = (y_front + y_back) / 2,
    z = (z_front + 1 - z_back) / 2,  confidence = min(c_front, c_back)

This cuts the graph at the two `Slice`s of the input and at those eight per-view tensors and
writes `NAME.view0.onnx` (front) and `NAME.view1.onnx` (back): input `view` f32 [1, 1, 160,
160], outputs `x`, `y`, `z`, `confidence`, each f32 [1, K]. The weights and, for the int8
model, each branch's own quantization scales are the original's, so the pair computes what
the whole graph computes; the firmware does the fusion above in the same operation order
(democap-model's `ViewPair`, checked against the whole graph in `tests/tract_check.rs`).
"""

from __future__ import annotations

import pathlib
import sys

import onnx
from onnx import numpy_helper
from onnx.utils import Extractor


def _producers(graph):
    return {out: node for node in graph.node for out in node.output}


def _constant(graph, prods, name):
    for init in graph.initializer:
        if init.name == name:
            return numpy_helper.to_array(init)
    node = prods.get(name)
    if node is not None and node.op_type == "Constant":
        return numpy_helper.to_array(node.attribute[0].t)
    raise ValueError(f"{name} is not a constant")


def branches(model: onnx.ModelProto):
    """([input of view 0, input of view 1], [[x, y, z, conf] of view 0, ... of view 1])."""
    g = model.graph
    prods = _producers(g)
    if [i.name for i in g.input] != ["views"] or [o.name for o in g.output] != [
            "keypoints", "confidence"]:
        raise ValueError("not a democap export (input views, outputs keypoints, confidence)")

    def node(name, op):
        n = prods.get(name)
        if n is None or n.op_type != op:
            raise ValueError(f"{name}: expected a {op}, found {n.op_type if n else 'nothing'}")
        return n

    concat = node(node("keypoints", "Gather").input[0], "Concat")
    axes = []
    for u in concat.input:
        mul = node(node(u, "Unsqueeze").input[0], "Mul")
        inner = prods[mul.input[0]]
        if inner.op_type == "Sub":  # (a + 1) - b: x and z
            add = node(inner.input[0], "Add")
            axes.append((add.input[0], inner.input[1]))
        elif inner.op_type == "Add":  # a + b: y
            axes.append((inner.input[0], inner.input[1]))
        else:
            raise ValueError(f"{mul.input[0]}: unexpected {inner.op_type} in the view fusion")
    mn = node(node("confidence", "Gather").input[0], "Min")
    slices = [n for n in g.node if n.op_type == "Slice" and n.input[0] == "views"]
    if len(slices) != 2:
        raise ValueError(f"{len(slices)} slices of the input, expected 2")
    slices.sort(key=lambda n: int(_constant(g, prods, n.input[1]).ravel()[0]))
    inputs = [s.output[0] for s in slices]
    outputs = [[axes[0][v], axes[1][v], axes[2][v], mn.input[v]] for v in (0, 1)]
    return inputs, outputs


def split(path: pathlib.Path) -> list[pathlib.Path]:
    # The extractor needs the cut tensors' shapes.
    model = onnx.shape_inference.infer_shapes(onnx.load(str(path)))
    inputs, outputs = branches(model)
    written = []
    for view in (0, 1):
        sub = Extractor(model).extract_model([inputs[view]], outputs[view])
        renames = {inputs[view]: "view", **dict(zip(outputs[view], ["x", "y", "z", "confidence"]))}
        for n in sub.graph.node:
            n.input[:] = [renames.get(i, i) for i in n.input]
            n.output[:] = [renames.get(o, o) for o in n.output]
        for vi in list(sub.graph.input) + list(sub.graph.output):
            vi.name = renames.get(vi.name, vi.name)
        sub.graph.name = f"{model.graph.name}_view{view}"
        onnx.checker.check_model(sub)
        out = path.with_name(f"{path.stem}.view{view}.onnx")
        onnx.save(sub, str(out))
        written.append(out)
    return written


def main(argv=None):
    paths = [pathlib.Path(p) for p in (argv if argv is not None else sys.argv[1:])]
    if not paths:
        print(__doc__.splitlines()[2].strip(), file=sys.stderr)
        return 64
    for p in paths:
        try:
            for out in split(p):
                print(f"{out}: {out.stat().st_size} bytes")
        except (OSError, ValueError, onnx.checker.ValidationError) as e:
            print(f"split_views: {p}: {e}", file=sys.stderr)
            return 65
    return 0


if __name__ == "__main__":
    sys.exit(main())
