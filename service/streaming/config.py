"""Settings of ``WS /v1/stream`` (one typed dataclass; see :mod:`service.streaming`)."""

from __future__ import annotations

from dataclasses import dataclass

#: Audio past the end of a feature frame that each featurizer part needs before the frame is final
#: (measured: tests/service/test_stream_features.py), in ms. Parts not listed cannot stream (``phones``
#: needs a transcript of the whole utterance, ``logmelcmn`` an utterance-wide mean).
LOOKAHEAD_MS: dict[str, float] = {"logmel": 20.0, "speechemb": 400.0}

#: Audio before the first unsettled feature frame that each part reads (its left receptive field, with
#: a margin), in ms.
CONTEXT_MS: dict[str, float] = {"logmel": 40.0, "speechemb": 1000.0}


@dataclass(frozen=True)
class StreamConfig:
    """Limits and defaults of the streaming endpoint."""

    max_buffered_s: float = 2.0
    """Audio received but not yet turned into frames; a client that gets further ahead is refused
    (``stream-overflow``). Clients pace themselves by the frames they got back."""
    max_message_bytes: int = 256 * 1024
    """Largest audio message (8 s of PCM16)."""
    max_seconds: float = 600.0
    """Longest stream (audio seconds)."""
    start_timeout_s: float = 10.0
    """Time to send the start message after connecting."""
    idle_timeout_s: float = 30.0
    """A stream with no message for this long is closed (``stream-idle``)."""
    threads: int = 2
    """Threads of the process's streaming pool (featurization and inference run there, off the event loop)."""
    max_sessions: int = 16
    """Open streams per process; one more is refused (``unavailable``)."""
    default_dtype: str = "float16"
    """Vertex displacements as ``float16`` (half the bytes; ~0.01 mm steps) or ``float32``."""
