"""Training on a tiny synthetic corpus: the loss goes down, checkpoints resume."""

from __future__ import annotations

import json

import torch

from psfa.audio.features import get_featurizer
from psfa.training.checkpoint import load_checkpoint
from psfa.training.device import torch_threads
from psfa.training.loop import initial_model, make_sampler, seed_everything, train
from psfa.training.presets import get_preset
from psfa.training.step import joint_loss, train_step, two_pass_forward


def test_two_tiny_steps_lower_the_loss(synth_corpus, topology):
    cfg = get_preset("tiny")
    seed_everything(0)
    sampler = make_sampler([synth_corpus], get_featurizer(cfg.featurizer), cfg, None)
    model, cfg = initial_model(cfg, [synth_corpus], topology, len(sampler.subjects), None, None)
    batches = [b for _, b in zip(range(2), sampler)]
    lips = torch.as_tensor(topology.lip_pairs)

    def loss() -> float:
        model.eval()
        with torch.no_grad():
            return sum(joint_loss(two_pass_forward(model, b, cfg), b, cfg, lips, model.history)[1]["total"]
                       for b in batches)

    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    before = loss()
    with torch_threads(1):
        for b in batches:
            train_step(model, b, cfg, opt, lips)
    after = loss()
    assert after < before


def test_train_writes_checkpoint_and_resumes(synth_corpus, tmp_path):
    out = tmp_path / "ck"
    seen = []
    cfg = get_preset("tiny", max_steps=2, epochs=3)
    r1 = train(cfg, [synth_corpus], out, progress=lambda s, f: seen.append((s, f)), threads=1)
    assert r1.steps == 2
    assert {"config.json", "model.safetensors", "meta.json", "train_state.json"} <= {p.name for p in out.iterdir()}
    meta = json.loads((out / "meta.json").read_text())
    assert set(meta["styles"]) == set(synth_corpus.subjects) and meta["corpus"]["subjects"] == synth_corpus.subjects
    assert meta["preset"] == "tiny" and meta["metrics"]["steps"] == 2
    stages = [s for s, _ in seen]
    assert stages[0] == "prepare" and "train" in stages and stages[-1] == "save"
    assert all(0.0 <= f <= 1.0 for _, f in seen)
    trained = [f for s, f in seen if s == "train"]
    assert trained == sorted(trained) and trained[-1] == 1.0
    # resume: the saved optimiser state and step count carry on
    r2 = train(get_preset("tiny", max_steps=4, epochs=3), [synth_corpus], out, resume=True, threads=1)
    assert r2.steps == 4
    ck = load_checkpoint(out)
    assert ck.meta["train_state"]["step"] == 4
