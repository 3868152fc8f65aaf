"""Inference: style codes, audio -> animation (whole or streaming), and the enroll / animate pipeline."""
