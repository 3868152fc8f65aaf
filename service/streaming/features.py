"""Incremental featurization: PCM arriving in pieces -> the audio windows of the video frames it completes.

The whole-file path (:func:`psfa.inference.generate.audio_to_windows`) featurizes the complete,
loudness-normalised audio at once. Here the audio is scaled by one gain (:class:`RunningGain`, or a
fixed ``gain_db``) as it is featurized, and each featurizer part (``logmel``, ``speechemb``) runs
incrementally (:mod:`service.streaming.parts`): every feature frame is computed once, when the audio
it reads has arrived, so a step costs in proportion to the new audio. A feature frame is final once
``LOOKAHEAD_MS`` of audio past its end has arrived (:mod:`service.streaming.config`); the final frames
then equal the whole-file features, because both parts are local in time and the parts run with their
own loudness normalisation off, which is what the whole-file call does with its gain.

What remains different: the ``speechemb`` mel front end clips at 80 dB below the loudest mel value of
its call; a stream clips at 80 dB below the loudest value so far, so until the loudest part of the
audio has arrived a near-silent band may keep a value the whole file clips (measured in
docs/benchmarks/streaming.md); with ``RunningGain`` the gain of the early audio is estimated from less
audio than the whole-file gain (each sample is scaled by the gain when its step featurizes it).

Shapes: PCM ``(S,)`` float32 16 kHz; features ``(F, D)`` at 50 fps; windows ``(T, W, D)`` for 25 fps
video frames (:mod:`psfa.audio.windows`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from psfa.audio.decode import SAMPLE_RATE
from psfa.audio.features import get_featurizer
from psfa.audio.frames import FPS, HOP
from psfa.audio.windows import audio_windows
from psfa.errors import UserError
from service.streaming.config import LOOKAHEAD_MS
from service.streaming.parts import part_stream

#: samples per 25 fps video frame (two feature hops)
ALIGN = 2 * HOP
#: feature frames per video frame
_FEATURES_PER_FRAME = 2


def streamable(name: str) -> bool:
    """Whether every ``+``-joined part of featurizer ``name`` can run incrementally."""
    return all(p.strip() in LOOKAHEAD_MS for p in name.split("+") if p.strip())


def lookahead_ms(name: str, width: int = 16) -> float:
    """Audio needed past a video frame's time before that frame can be made: half the model's window of
    ``width`` feature frames (160 ms at 16) plus the featurizer's own look-ahead (the algorithmic latency
    of streaming)."""
    parts = [p.strip() for p in name.split("+") if p.strip()]
    return 1000.0 * (width // 2) / (_FEATURES_PER_FRAME * FPS) + max(LOOKAHEAD_MS[p] for p in parts)


def stream_parts(name: str) -> list:
    """The parts of featurizer ``name`` with their loudness normalisation off (the gain is applied by
    :class:`IncrementalWindows`). Raises UserError for a featurizer that cannot stream."""
    if not streamable(name):
        raise UserError(f"featurizer {name!r} cannot stream (streamable parts: {', '.join(sorted(LOOKAHEAD_MS))})",
                        code="not-streamable")
    return [get_featurizer(p.strip(), normalize_loudness=False) for p in name.split("+") if p.strip()]


class RunningGain:
    """The loudness normalisation of :func:`psfa.audio.decode.normalise_loudness`, estimated from the
    audio so far: the speech RMS over 20 ms frames within 30 dB of the 95th-percentile frame, brought to
    ``target_dbfs`` (gain capped at ``max_gain_db``; 0 dB until any sound has arrived)."""

    def __init__(self, target_dbfs: float = -23.0, max_gain_db: float = 40.0, frame: int = HOP) -> None:
        self.target_dbfs = target_dbfs
        self.max_gain_db = max_gain_db
        self.frame = frame
        self._buf = np.zeros(1024, np.float64)  # frame energies in [:_n] (grown by doubling)
        self._n = 0
        self._rest = np.zeros(0, np.float32)

    @property
    def _energy(self) -> np.ndarray:
        return self._buf[:self._n]

    def feed(self, pcm: np.ndarray) -> None:
        x = np.concatenate([self._rest, pcm]) if self._rest.size else pcm
        n = x.size // self.frame
        if n:
            if self._n + n > self._buf.size:
                grown = np.zeros(max(self._n + n, 2 * self._buf.size), np.float64)
                grown[:self._n] = self._buf[:self._n]
                self._buf = grown
            self._buf[self._n:self._n + n] = np.mean(np.square(x[:n * self.frame].reshape(n, self.frame),
                                                               dtype=np.float64), axis=1)
            self._n += n
        self._rest = x[n * self.frame:]

    def gain(self) -> float:
        """The linear gain to apply now."""
        if self._energy.size == 0:
            return 1.0
        ref = float(np.percentile(self._energy, 95))
        if ref <= 0:
            return 1.0
        rms = math.sqrt(float(self._energy[self._energy >= ref * 1e-3].mean()))
        if rms <= 1e-9:
            return 1.0
        return 10.0 ** (min(self.max_gain_db, self.target_dbfs - 20.0 * math.log10(rms)) / 20.0)


@dataclass
class Step:
    """What one :meth:`IncrementalWindows.step` made: the windows of video frames ``first ..``."""

    first: int
    windows: np.ndarray
    """``(t, W, D)`` float32."""


class IncrementalWindows:
    """Audio ``(S,)`` pushed in pieces -> windows ``(t, W, D)`` of the frames it completes, equal to
    :func:`~psfa.inference.generate.audio_to_windows` of the whole audio (see the module docstring).

    ``featurizer``: the model's featurizer (for its silence features); ``parts``: :func:`stream_parts`
    of its name; ``gain_db``: a fixed gain, or None for :class:`RunningGain`; ``width``: the model's
    window (``config.audio.window`` feature frames).
    """

    def __init__(self, featurizer, parts: list, gain_db: float | None = None, width: int = 16) -> None:
        self.silence = np.asarray(featurizer.silence, np.float32)
        self.width = width
        self.reach = width // 2
        """feature frames a video frame's window reaches past its centre frame (8 at W = 16: 160 ms)"""
        self.parts = parts
        self.streams = [part_stream(p) for p in parts]
        self.fixed_gain = None if gain_db is None else 10.0 ** (float(gain_db) / 20.0)
        self.running = RunningGain()
        self.lookahead = [int(round(LOOKAHEAD_MS[p.name] * SAMPLE_RATE / 1000.0)) for p in parts]
        self.received = 0            # samples pushed
        self.ended = False
        self._flushed = False        # the parts were told of the end
        self._pending: list[np.ndarray] = []  # pushed audio not yet given to the parts
        self._feats = np.zeros((0, self.silence.size), np.float32)
        self._feat_start = 0         # absolute feature frame of self._feats[0] (even)
        self.next_frame = 0          # the first video frame not returned yet

    # -- input ---------------------------------------------------------------------------------------
    def push(self, pcm: np.ndarray) -> None:
        """Append audio ``(s,)`` float32 in [-1, 1]."""
        if self.ended:
            raise ValueError("the stream has ended")
        pcm = np.asarray(pcm, np.float32).reshape(-1)
        self._pending.append(pcm)
        self.received += pcm.size
        if self.fixed_gain is None:
            self.running.feed(pcm)

    def end(self) -> None:
        """No more audio: the next :meth:`step` makes every remaining frame."""
        self.ended = True

    @property
    def total_frames(self) -> int | None:
        """The stream's video frame count once it ended (the whole-file convention), else None."""
        if not self.ended:
            return None
        return max(1, int(np.floor(self.received / SAMPLE_RATE * FPS + 1e-6)))

    def final_features(self) -> int:
        """Feature frames that are final now."""
        if self.ended:
            return max(1, -(-self.received // HOP))
        return max(0, min((self.received - la) // HOP for la in self.lookahead))

    def ready_frames(self) -> int:
        """Video frames whose windows can be made now (counted from frame 0)."""
        if self.ended:
            return self.total_frames or 0
        # frame t's window reads feature frames up to 2t + reach - 1
        return max(0, (self.final_features() - self.reach) // _FEATURES_PER_FRAME + 1)

    def samples_needed(self, frame: int) -> int:
        """Samples that must have arrived before video frame ``frame`` can be made (before the end)."""
        feats = _FEATURES_PER_FRAME * frame + self.reach
        return feats * HOP + max(self.lookahead)

    # -- work ----------------------------------------------------------------------------------------
    def step(self) -> Step:
        """Featurize what arrived and return the windows of the frames completed since the last step."""
        first = self.next_frame
        ready = self.ready_frames()
        if ready <= first:
            return Step(first, np.zeros((0, self.width, self.silence.size), np.float32))
        self._featurize(self.final_features())
        windows = audio_windows(self._feats, ready - first, self.silence, width=self.width,
                                first_frame=first - self._feat_start // _FEATURES_PER_FRAME)
        self.next_frame = ready
        self._trim()
        return Step(first, windows)

    def gain(self) -> float:
        return self.fixed_gain if self.fixed_gain is not None else self.running.gain()

    def _featurize(self, upto: int) -> None:
        """Give the parts the audio that arrived (scaled by the gain now) and make feature frames up to
        ``upto`` (absolute, exclusive) final."""
        if self._pending:
            audio = self._pending[0] if len(self._pending) == 1 else np.concatenate(self._pending)
            self._pending = []
            audio = audio * np.float32(self.gain())
            for s in self.streams:
                s.feed(audio)
        if self.ended and not self._flushed:
            for s in self.streams:
                s.end()
            self._flushed = True
        have = self._feat_start + len(self._feats)
        if upto <= have:
            return
        new = [s.take(upto) for s in self.streams]
        self._feats = np.concatenate([self._feats, new[0] if len(new) == 1 else np.concatenate(new, axis=1)])

    def _trim(self) -> None:
        """Drop features no later window reads."""
        keep_feat = max(0, _FEATURES_PER_FRAME * self.next_frame - self.reach - 2)
        keep_feat -= keep_feat % _FEATURES_PER_FRAME
        if keep_feat > self._feat_start:
            self._feats = self._feats[keep_feat - self._feat_start:]
            self._feat_start = keep_feat

    @property
    def buffered_samples(self) -> int:
        """Audio received beyond what the frames made so far and the look-ahead of the next one needed:
        what waits for the next step."""
        return max(0, self.received - self.samples_needed(self.next_frame) + ALIGN)
