"""Pydantic request and response models of the /v1 API."""
