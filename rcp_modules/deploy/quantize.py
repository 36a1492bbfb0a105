"""int8 weights for an exported graph: onnxruntime's dynamic quantization of its matrix products.

onnxruntime's dynamic quantizer handles ``MatMul`` (``MatMulInteger`` on uint8 activations
quantized at run time and int8 weights), not ``Gemm``. The exported graphs are mostly ``Gemm``
(every ``Linear`` on token rows), so :func:`quantize_int8` first folds constants (onnxruntime's
basic optimisation: the QKV weight ``Concat``), rewrites each ``Gemm`` with a constant weight
as ``MatMul`` + ``Add``, then quantizes every ``MatMul`` with a constant weight. At load,
onnxruntime fuses each back into one ``DynamicQuantizeMatMul`` with its bias. Attention, layer
norms, convolutions and element-wise nodes stay fp32.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from rcp_modules.deploy.onnx_policy import METADATA_PREFIX
from rcp_modules.files import AtomicTarget

__all__ = [
    "INT8",
    "INT8_PER_CHANNEL",
    "QUANTIZATIONS",
    "QUANTIZATION_ARGS",
    "QUANTIZER",
    "chunk_differences",
    "fold_constants",
    "gemms_to_matmuls",
    "narrow_matmuls",
    "quantize_int8",
]

INT8 = "int8"
INT8_PER_CHANNEL = "int8_channel"
QUANTIZATION_ARGS: dict[str, dict[str, Any]] = {INT8: {}, INT8_PER_CHANNEL: {"per_channel": True}}
"""Each named quantization (``--quantize``, ``eval.quantize``) as :func:`quantize_int8` arguments:
``int8`` has one weight scale per tensor, ``int8_channel`` one per output channel (lower error,
a little slower; ``benchmarks/int8_variants.py``)."""
QUANTIZATIONS = tuple(QUANTIZATION_ARGS)
QUANTIZER = "onnxruntime.quantization.quantize_dynamic"


@contextlib.contextmanager
def _quiet_quantizer() -> Iterator[None]:
    """Silence the quantizer's root-logger advice ("consider pre-processing") for one call."""
    logging.disable(logging.WARNING)
    try:
        yield
    finally:
        logging.disable(logging.NOTSET)


def fold_constants(source: str | os.PathLike, target: str | os.PathLike) -> None:
    """onnxruntime's basic (ONNX-standard) graph optimisations, constant folding included."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_BASIC
    options.optimized_model_filepath = str(target)
    options.log_severity_level = 3
    ort.InferenceSession(str(source), options, providers=["CPUExecutionProvider"])


def gemms_to_matmuls(model) -> int:
    """Rewrite, in place, each ``Gemm`` whose weight is an initializer as ``MatMul`` (+ ``Add``
    of its bias); returns how many were rewritten."""
    from onnx import helper, numpy_helper

    graph = model.graph
    initializers = {i.name: i for i in graph.initializer}
    nodes, rewritten = [], 0
    for node in graph.node:
        attributes = {a.name: helper.get_attribute_value(a) for a in node.attribute}
        plain = (
            node.op_type == "Gemm"
            and node.input[1] in initializers
            and attributes.get("alpha", 1.0) == 1.0
            and attributes.get("beta", 1.0) == 1.0
            and not attributes.get("transA", 0)
        )
        if not plain:
            nodes.append(node)
            continue
        weight = node.input[1]
        if attributes.get("transB", 0):
            array = numpy_helper.to_array(initializers[weight])  # [N, K]
            weight = f"{weight}_transposed"
            if weight not in initializers:
                initializers[weight] = numpy_helper.from_array(
                    np.ascontiguousarray(array.T), weight
                )
                graph.initializer.append(initializers[weight])  # [K, N]
        bias = node.input[2] if len(node.input) > 2 else ""
        product = f"{node.output[0]}_matmul" if bias else node.output[0]
        nodes.append(
            helper.make_node("MatMul", [node.input[0], weight], [product], name=f"{node.name}_mm")
        )
        if bias:
            nodes.append(
                helper.make_node("Add", [product, bias], [node.output[0]], name=f"{node.name}_bias")
            )
        rewritten += 1
    del graph.node[:]
    graph.node.extend(nodes)
    used = {name for node in graph.node for name in node.input}
    kept = [i for i in graph.initializer if i.name in used]
    del graph.initializer[:]
    graph.initializer.extend(kept)
    return rewritten


def narrow_matmuls(model, width: int) -> list[str]:
    """Names of the ``MatMul`` nodes whose constant weight ``[K, N]`` has ``K`` or ``N`` below
    ``width``: the input embeddings and the action decoder, tiny in time, large in error."""
    initializers = {i.name: i for i in model.graph.initializer}
    return [
        node.name
        for node in model.graph.node
        if node.op_type == "MatMul"
        and node.input[1] in initializers
        and min(initializers[node.input[1]].dims) < width
    ]


def _quantized_model(
    source: str | os.PathLike, reduce_range: bool, per_channel: bool, fp32_below: int
) -> tuple[Any, int, list[str]]:
    """The int8 model of ``source`` (constants folded, ``Gemm`` rewritten as ``MatMul``, the
    narrow ``MatMul`` kept fp32), the ``Gemm`` count rewritten and the names of the kept nodes."""
    import onnx
    from onnxruntime.quantization import QuantType, quantize_dynamic

    with tempfile.TemporaryDirectory(prefix="rcp-int8-") as workdir:
        folded = Path(workdir) / "folded.onnx"
        fold_constants(source, folded)
        model = onnx.load(str(folded))
        rewritten = gemms_to_matmuls(model)
        kept = narrow_matmuls(model, fp32_below)
        matmuls = Path(workdir) / "matmul.onnx"
        onnx.save_model(model, str(matmuls))
        quantized = Path(workdir) / "int8.onnx"
        with _quiet_quantizer():
            quantize_dynamic(
                str(matmuls),
                str(quantized),
                op_types_to_quantize=["MatMul"],
                nodes_to_exclude=kept,
                per_channel=per_channel,
                reduce_range=reduce_range,
                weight_type=QuantType.QInt8,
            )
        return onnx.load(str(quantized)), rewritten, kept


def quantize_int8(
    source: str | os.PathLike,
    target: str | os.PathLike,
    reduce_range: bool = True,
    per_channel: bool = False,
    fp32_below: int = 16,
    name: str | None = None,
) -> dict[str, Any]:
    """Write the int8 version of the fp32 graph ``source`` to ``target``; returns how it was made.

    ``MatMul``s with a weight dimension below ``fp32_below`` stay fp32 (:func:`narrow_matmuls`):
    on the trained state policies they carry a third of the mean int8 error for a negligible
    share of the time. ``per_channel`` weight scales lower the error further at some cost in time.

    ``reduce_range`` keeps the weights to 7 bits: without it, CPUs without VNNI (AVX2, plain
    AVX-512) saturate the uint8 x int8 products in int16 (an untrained base model on an AVX2 host:
    0.21 action std of error against 0.025 with it). The graph's ``metadata_props`` are kept,
    plus ``rcp.quantization``: ``name``, by default the :data:`QUANTIZATIONS` entry these
    arguments make.
    """
    import onnx

    if name is None:
        name = INT8_PER_CHANNEL if per_channel else INT8
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    metadata = {
        p.key: p.value for p in onnx.load(str(source), load_external_data=False).metadata_props
    }
    model, rewritten, kept = _quantized_model(source, reduce_range, per_channel, fp32_below)
    del model.metadata_props[:]
    for key, value in {**metadata, METADATA_PREFIX + "quantization": json.dumps(name)}.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(model)
    quantized_nodes = sum(node.op_type == "MatMulInteger" for node in model.graph.node)
    with AtomicTarget(target) as tmp:
        onnx.save_model(model, str(tmp))
    return {
        "type": INT8,
        "name": name,
        "method": "dynamic",
        "quantizer": QUANTIZER,
        "weights": f"int8, per {'channel' if per_channel else 'tensor'}, symmetric"
        + (", 7-bit range (reduce_range)" if reduce_range else ""),
        "activations": "uint8, per tensor, range computed at run time",
        "op_types": ["MatMul"],
        "gemms_rewritten_as_matmul": rewritten,
        "quantized_matmuls": quantized_nodes,
        "fp32_matmuls": len(kept),
        "fp32_below": fp32_below,
        "reduce_range": reduce_range,
        "per_channel": per_channel,
        "source_model": Path(source).name,
    }


def chunk_differences(reference: np.ndarray, other: np.ndarray) -> dict[str, float]:
    """How far the chunks ``other`` are from ``reference`` (both ``[n, H, action_dim]``, raw
    action units, the gripper command last): the joint targets' largest and mean absolute error,
    the gripper command's, and the share of steps whose gripper command changes sign."""
    if reference.shape != other.shape:
        raise ValueError(f"chunks of shapes {reference.shape} and {other.shape} differ")
    joints = np.abs(other[..., :-1] - reference[..., :-1])  # [n, H, J]
    gripper = np.abs(other[..., -1] - reference[..., -1])  # [n, H]
    flips = np.sign(other[..., -1]) != np.sign(reference[..., -1])  # [n, H]
    return {
        "joint_max_abs_err": float(joints.max()),
        "joint_mean_abs_err": float(joints.mean()),
        "gripper_max_abs_err": float(gripper.max()),
        "gripper_mean_abs_err": float(gripper.mean()),
        "gripper_sign_flips": float(flips.mean()),
    }
