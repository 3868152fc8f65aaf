"""How far a synthetic corpus's voices are from real voices, in the base model's own audio features.

A logistic regression is trained to tell real frames from synthetic ones, on two thirds of each
corpus's clips, and scored on the other third (split by clip, never by frame, so a clip's own sound
cannot leak): balanced accuracy, 0.5 = indistinguishable, 1 = always told apart. Median over
``repeats`` random splits, for each feature block (log-mel, speech embedding, both).

    python -m psfa.bench.voice_gap REAL_CORPUS SYNTH_CORPUS... [--out results.json]
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import numpy as np
import torch

from psfa.audio.features import get_featurizer
from psfa.data.corpus import Corpus
from psfa.data.features import corpus_features

log = logging.getLogger(__name__)

#: Feature blocks of ``logmel+speechemb`` (40 log-mel bands, then the 96-d embedding).
BLOCKS = {"logmel": slice(0, 40), "speechemb": slice(40, None), "both": slice(None)}


def clip_features(corpus: Corpus, featurizer: str = "logmel+speechemb") -> list[np.ndarray]:
    """Per clip ``(T, D)`` features, from the corpus's feature cache (the one training fills)."""
    feat = get_featurizer(featurizer)
    return [corpus_features(corpus, info.id, feat) for info in corpus.infos]


def separability(real: list[np.ndarray], synthetic: list[np.ndarray], rng: np.random.Generator,
                 ridge: float = 1e-3) -> float:
    """Held-out balanced accuracy of a linear real-vs-synthetic classifier, clips split 2:1."""
    def split(clips: list[np.ndarray]) -> tuple[list[np.ndarray], list[np.ndarray]]:
        order = rng.permutation(len(clips))
        n_test = max(1, len(clips) // 3)
        return [clips[i] for i in order[n_test:]], [clips[i] for i in order[:n_test]]

    (r_train, r_test), (s_train, s_test) = split(real), split(synthetic)
    x = np.concatenate(r_train + s_train)
    y = torch.tensor(np.r_[np.ones(sum(map(len, r_train))), np.zeros(sum(map(len, s_train)))], dtype=torch.float32)
    mu, sd = x.mean(0), x.std(0) + 1e-6
    xt = torch.tensor((x - mu) / sd)
    w = torch.zeros(xt.shape[1], requires_grad=True)
    b = torch.zeros(1, requires_grad=True)
    weight = torch.where(y > 0, 0.5 / y.mean(), 0.5 / (1 - y.mean()))  # both classes count alike
    opt = torch.optim.LBFGS([w, b], max_iter=200)

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss = torch.nn.functional.binary_cross_entropy_with_logits(xt @ w + b, y, weight=weight)
        loss = loss + ridge * (w**2).sum()
        loss.backward()
        return loss

    opt.step(closure)
    with torch.no_grad():
        def said_real(clips: list[np.ndarray]) -> np.ndarray:
            return ((torch.tensor((np.concatenate(clips) - mu) / sd) @ w + b) > 0).numpy()
        return float(0.5 * (said_real(r_test).mean() + 1.0 - said_real(s_test).mean()))


def voice_gap(real: list[np.ndarray], synthetic: dict[str, list[np.ndarray]], repeats: int = 5,
              seed: int = 0) -> dict[str, dict[str, float]]:
    """``{corpus: {block: median balanced accuracy}}`` for each synthetic corpus against ``real``."""
    out = {}
    for name, clips in synthetic.items():
        rng = np.random.default_rng(seed)
        out[name] = {block: round(float(np.median([separability([c[:, sl] for c in real], [c[:, sl] for c in clips], rng)
                                                    for _ in range(repeats)])), 3)
                     for block, sl in BLOCKS.items()}
        log.info("%s: %s", name, out[name])
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("real", type=Path)
    p.add_argument("synthetic", type=Path, nargs="+")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    torch.set_num_threads(1)
    result = voice_gap(clip_features(Corpus(args.real)), {s.name: clip_features(Corpus(s)) for s in args.synthetic})
    text = json.dumps({"real": args.real.name, "featurizer": "logmel+speechemb", "balanced_accuracy": result}, indent=1)
    if args.out:
        args.out.write_text(text + "\n")
    sys.stdout.write(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
