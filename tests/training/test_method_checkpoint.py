"""Checkpoint folders: bit-exact round trip, clear errors for every kind of damage."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from psfa.errors import UserError
from psfa.models import build_model
from psfa.training.checkpoint import (
    CheckpointError,
    TopologyMismatchError,
    load_checkpoint,
    load_optimizer_state,
    save_checkpoint,
)
from psfa.training.presets import get_preset


@pytest.fixture(scope="module")
def saved(topology, tmp_path_factory):
    torch.manual_seed(0)
    cfg = get_preset("tiny")
    model = build_model(cfg.model, topology.template, topology.triangles)
    opt = torch.optim.Adam(model.parameters(), 1e-3)
    model(torch.randn(1, 9, 16, 40), torch.randn(1, 8)).square().mean().backward()
    opt.step()
    path = tmp_path_factory.mktemp("ck") / "model"
    save_checkpoint(path, model, cfg, topology, meta={"metrics": {"x": 1.0}}, identity=topology.template,
                    optimizer=opt, train_state={"epoch": 3, "step": 7})
    return path, model, opt


def test_round_trip_is_bit_exact(saved):
    path, model, opt = saved
    assert {"config.json", "model.safetensors", "meta.json"} <= {p.name for p in path.iterdir()}
    ck = load_checkpoint(path)
    for (k, a), (k2, b) in zip(model.state_dict().items(), ck.model.state_dict().items()):
        assert k == k2 and torch.equal(a, b), k
    model.eval()
    x, s = torch.randn(1, 12, 16, 40), torch.randn(1, 8)
    with torch.no_grad():
        assert torch.equal(model(x, s), ck.model(x, s))
    np.testing.assert_array_equal(ck.identity, ck.topology.template)
    assert ck.meta["metrics"] == {"x": 1.0} and ck.meta["topology"]["name"] == "mediapipe468"
    assert "code_version" in ck.meta and ck.train_config == get_preset("tiny")
    opt2 = torch.optim.Adam(ck.model.parameters(), 1e-3)
    state = load_optimizer_state(path, opt2)
    assert state["step"] == 7
    a, b = opt.state_dict(), opt2.state_dict()
    for pid in a["state"]:
        assert torch.equal(a["state"][pid]["exp_avg"], b["state"][pid]["exp_avg"])


def _copy(saved, tmp_path):
    dst = tmp_path / "ck"
    shutil.copytree(saved[0], dst)
    return dst


@pytest.mark.parametrize("damage, words", [
    (lambda p: (p / "model.safetensors").unlink(), "lacks model.safetensors"),
    (lambda p: (p / "config.json").write_text("{not json"), "not valid JSON"),
    (lambda p: (p / "model.safetensors").write_bytes(b"\x00" * 5), "not a readable safetensors"),
    (lambda p: (p / "model.safetensors").write_bytes((p / "model.safetensors").read_bytes()[:4000]), "safetensors"),
    (lambda p: (p / "config.json").write_text(json.dumps({"format": 1, "model": {}, "train": {}})), "does not describe"),
    (lambda p: (p / "config.json").write_text(json.dumps({"format": 99})), "format 99"),
])
def test_damaged_checkpoints_give_clear_errors(saved, tmp_path, damage, words):
    path = _copy(saved, tmp_path)
    damage(path)
    with pytest.raises(CheckpointError, match=words) as info:
        load_checkpoint(path)
    assert isinstance(info.value, UserError)


def test_weights_not_matching_config(saved, tmp_path):
    path = _copy(saved, tmp_path)
    state = load_file(str(path / "model.safetensors"))
    key = next(k for k in state if k.endswith("basis.weight"))
    state[key] = torch.zeros(3, 3)
    save_file(state, str(path / "model.safetensors"))
    with pytest.raises(CheckpointError, match="does not match its config"):
        load_checkpoint(path)


def test_not_a_folder(tmp_path):
    with pytest.raises(CheckpointError, match="not a folder"):
        load_checkpoint(tmp_path / "nope")


def test_mismatched_topology(saved, tmp_path):
    path = _copy(saved, tmp_path)
    ck = load_checkpoint(path)
    with pytest.raises(TopologyMismatchError, match="flame5023"):
        ck.check_topology("flame5023", 5023)
    meta = json.loads((path / "meta.json").read_text())
    meta["topology"]["num_vertices"] = 5023
    (path / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(TopologyMismatchError, match="5023"):
        load_checkpoint(path)


def test_the_pose_offset_travels_with_the_checkpoint_and_old_ones_load(saved, tmp_path):
    """The decoder's constant offset (an enrolled subject's pose anchor) shifts every output frame by
    exactly itself, is saved and loaded with the model, and a checkpoint written before it existed
    loads with a zero offset (the shipped base is such a checkpoint)."""
    from psfa.training.checkpoint import write_model_state

    path = tmp_path / "model"
    shutil.copytree(saved[0], path)
    ck = load_checkpoint(path)
    x, s = torch.randn(1, 12, 16, 40), torch.randn(1, 8)
    with torch.no_grad():
        before = ck.model(x, s)
    shift = np.random.default_rng(0).normal(0, 1, (ck.topology.num_vertices, 3)).astype(np.float32)
    ck.model.decomposition.decoder.set_offset(shift)
    write_model_state(path, ck.model)
    again = load_checkpoint(path)
    with torch.no_grad():
        after = again.model(x, s)
    torch.testing.assert_close(after - before, torch.from_numpy(shift).expand_as(after), atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="offset must be"):
        again.model.decomposition.decoder.set_offset(np.zeros((3, 3)))
    state = load_file(str(path / "model.safetensors"))
    del state["decomposition.decoder.offset"]  # as written before the offset existed
    save_file(state, str(path / "model.safetensors"))
    old = load_checkpoint(path)
    assert torch.count_nonzero(old.model.decomposition.decoder.get_buffer("offset")) == 0
    with torch.no_grad():
        assert torch.equal(old.model(x, s), before)
