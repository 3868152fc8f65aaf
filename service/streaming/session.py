"""One stream's state: incremental windows -> :class:`psfa.inference.generate.StreamingDecoder` -> frames,
with the arrival time of every audio message so each frame's latency is known.

Not thread-safe by itself: the route runs at most one :meth:`StreamSession.step` at a time per stream
(in the engine's pool) while the event loop only :meth:`push` es between steps under the session's lock.
"""

from __future__ import annotations

import bisect
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from psfa.audio.decode import SAMPLE_RATE
from psfa.audio.frames import FPS
from psfa.inference.generate import StreamingDecoder
from service.streaming.features import IncrementalWindows


def pcm16_to_float(data: bytes) -> np.ndarray:
    """PCM16 little-endian mono bytes -> ``(S,)`` float32 in [-1, 1)."""
    return np.frombuffer(data, dtype="<i2").astype(np.float32) / 32768.0


@dataclass
class Frames:
    """Frames ``first .. first + len(displacements) - 1`` and the latency of each (s, from the arrival of
    the audio that completed it to the end of the step)."""

    first: int
    displacements: np.ndarray  # (t, N, 3) float32 mm
    latencies: list[float] = field(default_factory=list)
    weights: np.ndarray | None = None  # (t, 52) ARKit weights, for an ARKit stream


def stream_precision(service_precision: str, auto_choice: str = "fp32") -> str:
    """The audio encoder's arithmetic for a stream: the service's ``inference_precision`` when explicit,
    else ``auto_choice`` (:attr:`service.streaming.config.StreamConfig.precision`)."""
    return auto_choice if service_precision == "auto" else service_precision


class StreamSession:
    """Audio in, displacement frames out (see the module docstring). ``loaded``: the engine's
    :class:`~service.streaming.engine.Loaded`; ``style``: the style code or None; ``precision``: the
    audio encoder's (:func:`stream_precision`); ``step_frames``: the frames a step waits for (fewer at
    the end); ``arkit``: an :class:`~service.streaming.arkit.ArkitStream` to solve each step's frames
    to ARKit weights (inside the step, so latencies include it)."""

    def __init__(self, loaded, style, gain_db: float | None, precision: str = "fp32", step_frames: int = 2,
                 arkit=None) -> None:
        self.loaded = loaded
        self.arkit = arkit
        self.windows = IncrementalWindows(loaded.featurizer, loaded.parts, gain_db,
                                          width=loaded.checkpoint.model.config.audio.window)
        self.decoder = StreamingDecoder(loaded.checkpoint.model, style, loaded.featurizer.silence, precision)
        self.step_frames = max(1, int(step_frames))
        self.lock = threading.Lock()
        self._arrival_end: list[int] = []   # sample count after each audio message
        self._arrival_at: list[float] = []  # its monotonic arrival time
        self.ended_at: float | None = None
        self.latencies: list[float] = []
        self.frames_out = 0
        self.steps = 0
        self.compute_s = 0.0

    def push(self, pcm: np.ndarray, arrived: float | None = None) -> None:
        with self.lock:
            self.windows.push(pcm)
            self._arrival_end.append(self.windows.received)
            self._arrival_at.append(time.monotonic() if arrived is None else arrived)

    def end(self, arrived: float | None = None) -> None:
        with self.lock:
            self.windows.end()
            self.ended_at = time.monotonic() if arrived is None else arrived

    @property
    def pending(self) -> bool:
        """Whether a step is due: ``step_frames`` frames are ready (after the end: any)."""
        with self.lock:
            ready = self.windows.ready_frames() - self.windows.next_frame
            return ready >= (1 if self.windows.ended else self.step_frames)

    @property
    def done(self) -> bool:
        with self.lock:
            total = self.windows.total_frames
            return total is not None and self.windows.next_frame >= total

    def buffered_seconds(self) -> float:
        with self.lock:
            return self.windows.buffered_samples / SAMPLE_RATE

    def step(self) -> Frames:
        """Featurize and decode what arrived (blocking: run it off the event loop)."""
        t0 = time.perf_counter()
        with self.lock:
            got = self.windows.step()
            ended = self.windows.ended
        disp = self.decoder.push(got.windows)
        weights = self.arkit.push(disp) if self.arkit is not None else None
        now = time.monotonic()
        lat = [now - self._completed_at(got.first + i, ended) for i in range(len(disp))]
        self.latencies.extend(lat)
        self.frames_out += len(disp)
        self.steps += 1
        self.compute_s += time.perf_counter() - t0
        return Frames(got.first, disp, lat, weights)

    def _completed_at(self, frame: int, ended: bool) -> float:
        """When the audio that completed ``frame`` arrived (the end message for the last frames)."""
        need = self.windows.samples_needed(frame)
        k = bisect.bisect_left(self._arrival_end, need)
        if k < len(self._arrival_at):
            return self._arrival_at[k]
        return self.ended_at if (ended and self.ended_at is not None) else time.monotonic()

    def summary(self) -> dict:
        """The end message's numbers."""
        lat = np.asarray(self.latencies) * 1000.0 if self.latencies else np.zeros(1)
        audio_s = self.windows.received / SAMPLE_RATE
        return {"frames": self.frames_out, "audio_seconds": round(audio_s, 3),
                "duration_s": round(self.frames_out / FPS, 3),
                "latency_ms": {"p50": round(float(np.percentile(lat, 50)), 1),
                               "p99": round(float(np.percentile(lat, 99)), 1),
                               "max": round(float(lat.max()), 1)},
                "compute_s": round(self.compute_s, 3), "steps": self.steps,
                "realtime_factor": round(audio_s / self.compute_s, 1) if self.compute_s > 0 else None}
