"""Deployment: ONNX export with parity and latency records, the onnxruntime actor, profiling."""
