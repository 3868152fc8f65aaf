"""Inference: running a model (generation whole or streaming, style codes, precision, the audio/video
offset). The enroll / animate product flow is :mod:`psfa.pipeline`."""
