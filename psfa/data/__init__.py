"""Training data: clips, corpora, pairing and batches."""

from psfa.data.clip import FPS, SAMPLE_RATE, Clip
from psfa.data.corpus import Corpus, CorpusError

__all__ = ["FPS", "SAMPLE_RATE", "Clip", "Corpus", "CorpusError"]
