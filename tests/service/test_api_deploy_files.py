"""deploy/ is checked statically (no Docker engine here): compose services and volumes, Kubernetes
manifests with their required fields, the Dockerfile and the example env file."""

from __future__ import annotations

from pathlib import Path

import yaml

from psfa.settings import Settings

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"


def test_compose_names_services_and_volumes() -> None:
    doc = yaml.safe_load((DEPLOY / "docker-compose.yml").read_text())
    services = doc["services"]
    assert {"api", "worker-cpu", "worker-train", "redis", "postgres", "minio"} <= services.keys()
    assert {"psfa-work", "redis-data", "postgres-data", "minio-data"} <= doc["volumes"].keys()
    for name in ("api", "worker-cpu", "worker-train"):
        svc = services[name]
        assert svc["image"] == "psfa:latest" and svc["build"]["dockerfile"] == "deploy/Dockerfile"
        assert svc["environment"]["PSFA_BROKER_URL"].startswith("redis://redis:")
        assert svc["environment"]["PSFA_DATABASE_URL"].startswith("postgresql://")
        for dep in svc["depends_on"]:
            assert dep in services
        for vol in svc["volumes"]:
            assert vol.split(":")[0] in doc["volumes"]
    assert "--queues" in services["worker-cpu"]["command"] and "cpu" in services["worker-cpu"]["command"]
    assert "train" in services["worker-train"]["command"]
    for svc in services.values():
        for vol in svc.get("volumes", []):
            assert vol.split(":")[0] in doc["volumes"]


def _manifests():
    for path in sorted((DEPLOY / "k8s").glob("*.yaml")):
        for doc in yaml.safe_load_all(path.read_text()):
            if doc:
                yield path.name, doc


def test_kubernetes_manifests_have_required_fields() -> None:
    kinds = {}
    for name, doc in _manifests():
        assert {"apiVersion", "kind", "metadata"} <= doc.keys(), name
        assert doc["metadata"].get("name"), name
        kinds.setdefault(doc["kind"], []).append(doc)
        if doc["kind"] in ("Deployment", "Job"):
            spec = doc["spec"]["template"]["spec"]
            for c in spec["containers"]:
                assert c["name"] and c["image"] and c["command"], name
                refs = [r for e in c.get("envFrom", []) for r in e.values()]
                assert {"psfa-config", "psfa-secrets"} <= {r["name"] for r in refs}, name
        if doc["kind"] == "Deployment":
            sel = doc["spec"]["selector"]["matchLabels"]
            assert sel.items() <= doc["spec"]["template"]["metadata"]["labels"].items(), name
    assert len(kinds["Deployment"]) == 3 and kinds["Service"] and kinds["ConfigMap"] and kinds["Secret"]
    api = next(d for d in kinds["Deployment"] if d["metadata"]["name"] == "psfa-api")
    probes = api["spec"]["template"]["spec"]["containers"][0]
    assert probes["readinessProbe"]["httpGet"]["path"] == "/v1/health/ready"
    config = next(iter(kinds["ConfigMap"]))["data"]
    secret = next(iter(kinds["Secret"]))["stringData"]
    assert all(isinstance(v, str) for v in config.values())
    _valid_settings({**config, **secret})


def _valid_settings(env: dict[str, str]) -> None:
    import os
    from unittest import mock

    psfa_env = {k: v for k, v in env.items() if k.startswith("PSFA_")}
    with mock.patch.dict(os.environ, psfa_env, clear=False):
        s = Settings()
    assert s.env.value == "production" and not s.bootstrap_dev_keys


def test_env_example_is_a_valid_production_configuration() -> None:
    env = {}
    for line in (DEPLOY / "env.example").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            k, v = line.split("=", 1)
            env[k] = v
    _valid_settings(env)
    unknown = {k.removeprefix("PSFA_").lower() for k in env if k.startswith("PSFA_")} - set(Settings.model_fields)
    assert not unknown, unknown


def test_dockerfile_runs_the_documented_roles() -> None:
    text = (DEPLOY / "Dockerfile").read_text()
    assert text.startswith("#") and "FROM python:3.11" in text
    assert "service.app:create_app" in text and "espeak-ng" in text and "USER psfa" in text
