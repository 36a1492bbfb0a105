"""Deployment: ONNX export with parity and latency records, int8 quantization, the baselines'
exports (ACT, Diffusion's unrolled chain), the onnxruntime actor, profiling."""
