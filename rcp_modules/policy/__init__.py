"""The model: tree arithmetic, encoders, generator, aggregator, decoder, the cascade, its loss.

It knows TensorDicts and keys only: no simulator, file format, training loop or runtime.
"""
