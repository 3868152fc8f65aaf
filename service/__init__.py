"""The PSFA web service: REST job API under /v1, registry, storage, dashboard."""
