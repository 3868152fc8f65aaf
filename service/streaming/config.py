"""Settings of ``WS /v1/stream`` (one typed dataclass; see :mod:`service.streaming`)."""

from __future__ import annotations

from dataclasses import dataclass

#: Audio past the end of a feature frame that each featurizer part needs before the frame is final, in
#: ms (service/streaming/parts.py: ``logmel`` frame k reads samples up to 320 k + 360; ``speechemb``
#: frame k interpolates between the embedding windows either side of its centre, and an odd frame's
#: later window ends 402 ms past the frame; ``speechmid`` the same with 400 ms windows: an even frame's later
#: window ends 222 ms past it). Parts not listed cannot stream (``phones`` needs a transcript
#: of the whole utterance, ``logmelcmn`` an utterance-wide mean, ``phonectc`` 6 s of audio past a chunk's
#: first frame).
LOOKAHEAD_MS: dict[str, float] = {"logmel": 20.0, "speechemb": 402.0, "speechmid": 222.0}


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
    step_frames: int = 4
    """Video frames a step waits for (one featurize + decode per ``step_frames`` * 40 ms of audio; the
    end and a backlog make any number). Each step has a fixed cost (the network's and the embedding
    CNN's call overheads): 4 costs about a third of the CPU of 1, for 60 ms more latency on average and
    120 ms at most (docs/benchmarks/streaming.md); 8 streams fit the loaded 2-core machine with 4."""
    precision: str = "fp32"
    """The audio encoder's arithmetic for streams when the service's ``inference_precision`` is ``auto``:
    a step decodes a few frames, where bf16 autocast costs more than it saves (measured 3x slower per
    frame at 1-2 frames a call on the AMX machine); an explicit ``fp32`` / ``bf16`` setting wins."""
    default_dtype: str = "float16"
    """Vertex displacements as ``float16`` (half the bytes; ~0.01 mm steps) or ``float32``."""
    arkit_context: int = 8
    """ARKit streams: earlier frames solved again with each step's, so the solver's temporal prior
    reaches across steps (service/streaming/arkit.py)."""
