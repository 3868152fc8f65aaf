"""Self-describing checkpoint folders: ``config.json`` + ``model.safetensors`` + ``meta.json``.

``topology.safetensors`` (template, triangles, lip pairs, regions; the name and landmarks in
``meta.json``) holds the mesh the network was built on, so a checkpoint loads without rebuilding the topology; ``subject.safetensors`` optionally holds the
enrolled subject's identity mesh; ``train_state.safetensors`` + ``train_state.json`` hold the optimiser
for resuming. Nothing is ever unpickled.
"""

from __future__ import annotations

import json
import logging
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

import psfa
from psfa.errors import UserError
from psfa.files import atomic_write_json
from psfa.models.joint import JointModel, ModelConfig, build_model
from psfa.topology import Topology, TopologyError, get_topology
from psfa.training.presets import TrainConfig

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
REQUIRED_FILES = ("config.json", "model.safetensors", "meta.json")
#: model tensors a checkpoint may lack (written before they existed): loaded as the fresh model has them
OPTIONAL_TENSORS = ("decomposition.decoder.offset",)


class CheckpointError(UserError):
    """A checkpoint folder is missing, malformed or does not fit the data it is used with."""

    code = "invalid-checkpoint"


class TopologyMismatchError(CheckpointError):
    code = "topology-mismatch"


@dataclass
class Checkpoint:
    """A loaded checkpoint: the model (eval mode), its configs, meta and topology."""

    path: Path
    model: JointModel
    train_config: TrainConfig
    meta: dict
    topology: Topology
    identity: np.ndarray | None

    @property
    def featurizer(self) -> str:
        return self.train_config.featurizer

    def check_topology(self, name: str, num_vertices: int) -> None:
        """Raise :class:`TopologyMismatchError` unless data on ``name`` / ``num_vertices`` fits."""
        check_topology(self.meta, name, num_vertices, self.path)


def code_version() -> str:
    """``psfa <version>`` plus the git commit when run from a checkout."""
    try:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).parent,
                             capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        sha = ""
    return f"psfa {psfa.__version__}" + (f" ({sha})" if sha else "")


def check_topology(meta: dict, name: str, num_vertices: int, where: Path | str = "checkpoint") -> None:
    topo = meta.get("topology", {})
    if topo.get("name") != name or int(topo.get("num_vertices", -1)) != int(num_vertices):
        raise TopologyMismatchError(
            f"{where} was trained on topology {topo.get('name')!r} ({topo.get('num_vertices')} vertices) "
            f"but the data uses {name!r} ({num_vertices} vertices); enroll again on this topology")


def save_checkpoint(path: Path | str, model: JointModel, train_config: TrainConfig, topology: Topology,
                    meta: dict | None = None, identity: np.ndarray | None = None,
                    optimizer: torch.optim.Optimizer | None = None, train_state: dict | None = None) -> Path:
    """Write a checkpoint folder (files replaced atomically one by one). Returns the folder."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    write_model_state(path, model)
    _save_topology(path / "topology.safetensors", topology)
    if identity is not None:
        save_file({"identity": torch.as_tensor(np.asarray(identity, np.float32))}, str(path / "subject.safetensors"))
    if optimizer is not None:
        tensors, rest = _flatten_optimizer(optimizer)
        save_file(tensors, str(path / "train_state.safetensors"))
        atomic_write_json(path / "train_state.json", {"optimizer": rest, **(train_state or {})})
    atomic_write_json(path / "config.json", {"format": FORMAT_VERSION, "model": model.config.to_dict(),
                                             "train": train_config.to_dict()})
    full_meta = {"format": FORMAT_VERSION, "code_version": code_version(),
                 "topology": {"name": topology.name, "num_vertices": topology.num_vertices,
                              "landmarks": {k: int(v) for k, v in topology.landmarks.items()}},
                 "parameters": sum(p.numel() for p in model.parameters())}
    full_meta.update(meta or {})
    atomic_write_json(path / "meta.json", full_meta)
    for file in path.iterdir():  # temp-file writes create 0600 files; checkpoints are meant to be shared
        if file.is_file() and not file.name.startswith("."):
            file.chmod(0o644)
    return path


def write_model_state(path: Path | str, model: JointModel) -> None:
    """Replace ``path/model.safetensors`` (atomically) with ``model``'s tensors."""
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    tmp = Path(path) / ".model.safetensors.tmp"
    save_file(state, str(tmp), metadata={"format": str(FORMAT_VERSION)})
    tmp.replace(Path(path) / "model.safetensors")


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{path} is not valid JSON ({exc}); the checkpoint is damaged, train it again") from exc
    if not isinstance(data, dict):
        raise CheckpointError(f"{path} must hold a JSON object")
    return data


def read_meta(path: Path | str) -> dict:
    return _read_json(Path(path) / "meta.json")


def load_checkpoint(path: Path | str, device: str | torch.device = "cpu") -> Checkpoint:
    """Load a checkpoint folder; every way it can be broken raises :class:`CheckpointError`."""
    path = Path(path)
    if not path.is_dir():
        raise CheckpointError(f"checkpoint {path} is not a folder (expected {', '.join(REQUIRED_FILES)})")
    missing = [f for f in REQUIRED_FILES if not (path / f).is_file()]
    if missing:
        raise CheckpointError(f"checkpoint {path} lacks {', '.join(missing)}")
    cfg = _read_json(path / "config.json")
    meta = _read_json(path / "meta.json")
    if cfg.get("format") != FORMAT_VERSION:
        raise CheckpointError(f"checkpoint {path} has format {cfg.get('format')!r}; this psfa reads {FORMAT_VERSION}")
    try:
        model_config = ModelConfig.from_dict(cfg["model"])
        train_config = TrainConfig.from_dict(cfg["train"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{path / 'config.json'} does not describe a model: {exc}") from exc
    topology = _load_topology(path, meta)
    try:
        state = load_file(str(path / "model.safetensors"))
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"{path / 'model.safetensors'} is not a readable safetensors file: {exc}") from exc
    try:
        model = build_model(model_config, topology.template, topology.triangles)
    except ValueError as exc:
        raise CheckpointError(f"{path / 'config.json'} describes an invalid model: {exc}") from exc
    expected = model.state_dict()
    for key in OPTIONAL_TENSORS:  # checkpoints written before the tensor existed: its neutral value
        if key not in state and key in expected:
            state[key] = expected[key].clone()
    bad = [k for k in expected if k not in state or state[k].shape != expected[k].shape]
    extra = [k for k in state if k not in expected]
    if bad or extra:
        raise CheckpointError(f"{path / 'model.safetensors'} does not match its config.json "
                              f"({len(bad)} missing or mis-shaped tensors, e.g. {(bad or extra)[:3]})")
    model.load_state_dict(state)
    model.to(device).eval()
    identity = None
    if (path / "subject.safetensors").is_file():
        try:
            identity = load_file(str(path / "subject.safetensors"))["identity"].numpy()
        except (SafetensorError, OSError, KeyError, ValueError) as exc:
            raise CheckpointError(f"{path / 'subject.safetensors'} is unreadable: {exc}") from exc
        topology.check_vertices(identity, "subject identity")
    return Checkpoint(path=path, model=model, train_config=train_config, meta=meta, topology=topology,
                      identity=identity)


def _load_topology(path: Path, meta: dict) -> Topology:
    topo_meta = meta.get("topology")
    if not isinstance(topo_meta, dict) or "name" not in topo_meta:
        raise CheckpointError(f"{path / 'meta.json'} does not name a topology")
    file = path / "topology.safetensors"
    try:
        if file.is_file():
            topology = _read_topology(file, topo_meta)
        else:
            topology = get_topology(topo_meta["name"])
    except (TopologyError, SafetensorError, OSError, ValueError, KeyError, TypeError) as exc:
        raise CheckpointError(f"topology of checkpoint {path} is unreadable: {exc}") from exc
    check_topology(meta, topology.name, topology.num_vertices, path)
    return topology


def _save_topology(file: Path, topology: Topology) -> None:
    tensors = {"template": torch.as_tensor(np.asarray(topology.template, np.float32)),
               "triangles": torch.as_tensor(np.asarray(topology.triangles, np.int64)),
               "lip_pairs": torch.as_tensor(np.asarray(topology.lip_pairs, np.int64))}
    tensors.update({f"region.{k}": torch.as_tensor(np.asarray(v, np.int64)) for k, v in topology.regions.items()})
    save_file(tensors, str(file))


def _read_topology(file: Path, topo_meta: dict) -> Topology:
    t = {k: v.numpy() for k, v in load_file(str(file)).items()}
    regions = {k[len("region."):]: v for k, v in t.items() if k.startswith("region.")}
    return Topology(name=str(topo_meta["name"]), template=t["template"], triangles=t["triangles"], regions=regions,
                    lip_pairs=t["lip_pairs"], landmarks={k: int(v) for k, v in topo_meta.get("landmarks", {}).items()})


def _flatten_optimizer(optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    sd = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    state_rest: dict[str, dict] = {}
    for pid, st in sd["state"].items():
        rest = {}
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"{pid}.{k}"] = v.detach().cpu().contiguous()
            else:
                rest[k] = v
        state_rest[str(pid)] = rest
    return tensors, {"param_groups": sd["param_groups"], "state": state_rest}


def load_optimizer_state(path: Path | str, optimizer: torch.optim.Optimizer) -> dict:
    """Restore the optimiser saved with a checkpoint; returns the rest of ``train_state.json``."""
    path = Path(path)
    info = _read_json(path / "train_state.json")
    try:
        tensors = load_file(str(path / "train_state.safetensors"))
    except (SafetensorError, OSError) as exc:
        raise CheckpointError(f"{path / 'train_state.safetensors'} is unreadable: {exc}") from exc
    opt = info.pop("optimizer")
    state: dict[int, dict] = {}
    for pid, rest in opt["state"].items():
        st = dict(rest)
        for key, val in tensors.items():
            p, _, k = key.partition(".")
            if p == pid:
                st[k] = val
        state[int(pid)] = st
    optimizer.load_state_dict({"state": state, "param_groups": opt["param_groups"]})
    return info
