"""Audio: decoding to 16 kHz mono, featurizers (log-mel, phones) and the paper's feature windows."""
