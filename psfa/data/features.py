"""The feature cache of a corpus: each clip's audio features (and augmented variants) as ``.npy`` files
under ``CORPUS/features/``, rebuilt when the featurizer's settings change (:func:`config_digest`)."""

from __future__ import annotations

import hashlib
import io
import json
import logging

import numpy as np

from psfa.audio.augment import augment_variants
from psfa.audio.features import Featurizer, config_digest, fit_frames
from psfa.data.corpus import Corpus
from psfa.files import atomic_write_bytes, atomic_write_json

log = logging.getLogger(__name__)


def corpus_features(corpus: Corpus, clip_id: str, featurizer: Featurizer) -> np.ndarray:
    """Features of one corpus clip, cached as ``corpus.feature_dir(name)/<clip_id>.npy``.

    The folder also holds ``config.json``; when the featurizer's settings differ the cache is rebuilt.
    Returns ``(F, D)`` float32.
    """
    folder = corpus.feature_dir(featurizer.name)
    try:
        return _cached_features(corpus, clip_id, featurizer, folder)
    except OSError as exc:  # a read-only corpus: compute without caching
        log.debug("feature cache %s unusable (%s); computing in memory", folder, exc)
        clip = corpus.load(clip_id)
        return np.ascontiguousarray(featurizer(clip.audio, clip.transcript or None), dtype=np.float32)


def augmented_features(corpus: Corpus, clip_id: str, featurizer: Featurizer, config) -> list[np.ndarray]:
    """Features of ``config.variants`` versions of a clip's audio (:mod:`psfa.audio.augment`), clean first.

    The degraded variants are cached together as ``features/<name>@aug-<digest>/<clip_id>.npy``
    (``(K - 1, F, D)``); the clean one is :func:`corpus_features`. Returns K arrays ``(F, D)``.
    """
    clean = corpus_features(corpus, clip_id, featurizer)
    if config.variants <= 1:
        return [clean]
    key = hashlib.sha256(json.dumps([featurizer.config(), config.to_dict()], sort_keys=True, default=str)
                         .encode()).hexdigest()[:12]
    path = corpus.feature_dir(f"{featurizer.name}@aug-{key}") / f"{clip_id}.npy"
    if path.is_file():
        try:
            stacked = np.load(path, allow_pickle=False)
            if stacked.shape[0] == config.variants - 1 and stacked.shape[1:] == clean.shape:
                return [clean, *stacked]
        except (OSError, ValueError):
            pass
    clip = corpus.load(clip_id)
    variants = augment_variants(clip.audio, config, clip_id)[1:]
    stacked = np.stack([fit_frames(featurizer(a, clip.transcript or None), clean.shape[0], featurizer.silence)
                        for a in variants]).astype(np.float32)
    try:
        buf = io.BytesIO()
        np.save(buf, stacked)
        atomic_write_bytes(path, buf.getvalue())
    except OSError as exc:  # a read-only corpus: keep them in memory only
        log.debug("augmented feature cache %s unusable (%s)", path, exc)
    return [clean, *stacked]


def _cached_features(corpus: Corpus, clip_id: str, featurizer: Featurizer, folder) -> np.ndarray:
    digest = config_digest(featurizer)
    stamp = folder / "config.json"
    if stamp.is_file():
        try:
            valid = json.loads(stamp.read_text()).get("digest") == digest
        except (OSError, json.JSONDecodeError):
            valid = False
        if not valid:
            log.info("feature settings changed for %s: rebuilding %s", featurizer.name, folder)
            for old in folder.glob("*.npy"):
                old.unlink(missing_ok=True)
            atomic_write_json(stamp, {"digest": digest, "config": featurizer.config()})
    else:
        atomic_write_json(stamp, {"digest": digest, "config": featurizer.config()})
    path = folder / f"{clip_id}.npy"
    if path.is_file():
        try:
            feats = np.load(path, allow_pickle=False)
            if feats.ndim == 2 and feats.shape[1] == featurizer.dim:
                return feats
        except (OSError, ValueError):
            pass
    clip = corpus.load(clip_id)
    feats = np.ascontiguousarray(featurizer(clip.audio, clip.transcript or None), dtype=np.float32)
    buf = io.BytesIO()
    np.save(buf, feats)
    atomic_write_bytes(path, buf.getvalue())
    return feats
