"""One ONNX graph assembled from exported parts: each part's nodes copied in with its inner tensors
renamed, its weights added once, so that a chain of many calls to one traced step (a diffusion
sampler's) unrolls without tracing the step again. ``onnx.compose.merge_models`` joins two
models end to end but renames or duplicates shared weights, which is why this exists."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import onnx
from onnx import helper, numpy_helper

__all__ = ["GraphAssembly"]


class GraphAssembly:
    """A graph under construction: inputs, weights, nodes and the parts inlined into it."""

    def __init__(self) -> None:
        self.inputs: list[onnx.ValueInfoProto] = []
        self.nodes: list[onnx.NodeProto] = []
        self.initializers: dict[str, onnx.TensorProto] = {}
        self.opsets: dict[str, int] = {}

    def add_input(self, value: onnx.ValueInfoProto) -> str:
        self.inputs.append(value)
        return value.name

    def constant(self, name: str, value: np.ndarray) -> str:
        """A weight of the graph named ``name`` holding ``value``."""
        if name in self.initializers:
            raise ValueError(f"the graph already has a weight named {name!r}")
        self.initializers[name] = numpy_helper.from_array(np.asarray(value), name)
        return name

    def node(self, op: str, inputs: Sequence[str], output: str, **attributes) -> str:
        """Append one node of the default domain; its single output's name."""
        self.nodes.append(helper.make_node(op, list(inputs), [output], name=output, **attributes))
        return output

    def inline(
        self, part: onnx.ModelProto, bindings: Sequence[str], prefix: str, weights: str
    ) -> list[str]:
        """Copy ``part``'s nodes in, its graph inputs bound in order to the tensors ``bindings``,
        its weights added once under ``weights`` + their names (shared by every copy inlined
        with the same ``weights``), every other tensor renamed ``prefix`` + its name; the names
        of ``part``'s outputs in this graph."""
        graph = part.graph
        if part.functions or any(a.g.node or a.graphs for n in graph.node for a in n.attribute):
            raise ValueError("GraphAssembly inlines flat graphs only (no functions or subgraphs)")
        if len(bindings) != len(graph.input):
            raise ValueError(
                f"the part has {len(graph.input)} inputs {[i.name for i in graph.input]}, "
                f"got {len(bindings)} bindings"
            )
        names = {value.name: bound for value, bound in zip(graph.input, bindings, strict=True)}
        for tensor in graph.initializer:
            names[tensor.name] = weights + tensor.name
            if names[tensor.name] not in self.initializers:
                shared = onnx.TensorProto()
                shared.CopyFrom(tensor)
                shared.name = names[tensor.name]
                self.initializers[shared.name] = shared
        for opset in part.opset_import:
            known = self.opsets.setdefault(opset.domain, opset.version)
            if known != opset.version:
                raise ValueError(
                    f"opset {opset.domain or 'ai.onnx'}: parts at versions {known} and "
                    f"{opset.version}"
                )

        def renamed(name: str) -> str:
            return names.get(name, prefix + name) if name else name

        for node in graph.node:
            copy = onnx.NodeProto()
            copy.CopyFrom(node)
            copy.name = prefix + node.name
            copy.input[:] = [renamed(name) for name in node.input]
            copy.output[:] = [renamed(name) for name in node.output]
            del copy.metadata_props[:]  # the exporter's trace of each node: per copy, it adds up
            copy.doc_string = ""
            self.nodes.append(copy)
        return [renamed(value.name) for value in graph.output]

    def model(self, outputs: Sequence[onnx.ValueInfoProto]) -> onnx.ModelProto:
        """The assembled model, with ``outputs`` (their names as this graph has them)."""
        graph = helper.make_graph(
            self.nodes, "assembled", self.inputs, list(outputs), list(self.initializers.values())
        )
        opsets = [helper.make_opsetid(domain, version) for domain, version in self.opsets.items()]
        return helper.make_model(graph, opset_imports=opsets)
