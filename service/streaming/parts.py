"""Each featurizer part run incrementally: scaled audio fed in pieces -> its feature frames, each computed
once (the cost of a step grows with the new audio, not with a tail of the old).

* ``logmel`` (:class:`LogMelPart`): frame ``k`` reads samples ``[320 k - 40, 320 k + 360)``; a step runs
  the part on the audio from one hop before its first new frame (the frames before are discarded).
* ``speechemb`` (:class:`SpeechEmbeddingPart`), the whole-file call (:mod:`psfa.audio.embedding`)
  reproduced piece by piece: the audio behind 0.5 s of silence, plus the seeded dither at its absolute
  position, in the int16 range; the front end's dB mel frames (frame ``j`` from padded samples
  ``[160 j, 160 j + 512)``) computed once each, without the front end's per-call clip
  (:func:`~psfa.audio.embedding.mel_db_session`); each 760 ms embedding window (every 4 mel frames)
  embedded once, clipped at :data:`~psfa.audio.embedding.TOP_DB` below the loudest mel value *so far*
  (the whole file: below its loudest, which a stream cannot know yet); ``speechmid``
  (:mod:`psfa.audio.embedding_layer`) the same with its 400 ms windows; the window outputs interpolated
  onto the 50 fps frame centres as ``np.interp`` does. At the end 0.5 s of dithered silence follows, as
  the whole-file call pads it.

Both take the audio already scaled by the stream's gain (:class:`service.streaming.features.IncrementalWindows`).
Shapes: audio ``(s,)`` float32; features ``(f, D)`` float32 at 50 fps.
"""

from __future__ import annotations

import numpy as np

from psfa.audio.decode import SAMPLE_RATE
from psfa.audio.embedding import MEL_HOP_MS, PAD_SAMPLES, TOP_DB, mel_db_session
from psfa.audio.frames import FEATURE_FPS, HOP

#: SpeechEmbedding (and SpeechLayer) pad each call with this much silence on both sides before dithering it
EMBED_PAD = PAD_SAMPLES
_MEL_HOP = 160           # samples per front-end mel frame (10 ms)
_MEL_WIDTH = 512         # samples per mel frame
_INT16 = 32767.0


class DitherStream:
    """The seed-0 standard-normal stream of :mod:`psfa.audio.embedding` (the same numbers whatever the
    lengths drawn), kept from a moving start so a long stream holds only its tail."""

    def __init__(self) -> None:
        self._rng = np.random.default_rng(0)
        self._start = 0
        self._values = np.zeros(0, np.float32)

    def span(self, start: int, stop: int) -> np.ndarray:
        """Values ``start .. stop - 1`` (``start`` never below an earlier call's)."""
        if start < self._start:
            raise ValueError("the dither stream was dropped before this position")
        have = self._start + self._values.size
        if stop > have:
            self._values = np.concatenate([self._values, self._rng.standard_normal(stop - have).astype(np.float32)])
        drop = start - self._start
        if drop:
            self._values = self._values[drop:]
            self._start = start
        return self._values[:stop - start]


class LogMelPart:
    """``logmel`` (loudness normalisation off) fed scaled audio in pieces."""

    def __init__(self, part) -> None:
        self.part = part
        self.silence = np.asarray(part.silence, np.float32)
        self._audio = np.zeros(0, np.float32)
        self._start = 0   # absolute sample of self._audio[0] (a multiple of HOP)
        self.done = 0     # feature frames made

    def feed(self, audio: np.ndarray) -> None:
        self._audio = np.concatenate([self._audio, audio])

    def end(self) -> None:
        """No more audio (the frames past it read zeros, as the whole-file call pads them)."""

    def take(self, upto: int) -> np.ndarray:
        """Frames ``done .. upto - 1`` ``(upto - done, 40)``; their audio must have been fed (or the end)."""
        first = self.done
        if upto <= first:
            return np.zeros((0, self.silence.size), np.float32)
        a = max(0, HOP * (first - 1))
        f = np.asarray(self.part(self._audio[a - self._start:]), np.float32)
        skip = first - a // HOP
        out = f[skip:skip + upto - first]
        if len(out) < upto - first:  # only past the end of a stream shorter than its frames
            out = np.concatenate([out, np.repeat(self.silence[None], upto - first - len(out), 0)])
        self.done = upto
        keep = HOP * max(0, upto - 1)
        if keep > self._start:
            self._audio = self._audio[keep - self._start:]
            self._start = keep
        return out


class SpeechEmbeddingPart:
    """``speechemb`` or ``speechmid`` (loudness normalisation off) fed scaled audio in pieces (see the module
    docstring; ``speechmid``'s windows are 40 mel frames, its window function the CNN cut at an inner layer)."""

    def __init__(self, part) -> None:
        self.part = part
        self.silence = np.asarray(part.silence, np.float32)
        self._session = mel_db_session()
        self._input = self._session.get_inputs()[0].name
        self._width = part.window_frames        # mel frames per window (speechemb 76, speechmid 40)
        self._stride = part.stride_frames       # mel frames between windows (4)
        self._centre_ms = part.window_centre_ms  # centre of window 0, ms of the padded audio
        self._scale = np.float32(10.0 ** (part.cfg.dither_dbfs / 20.0))
        self._dither = DitherStream()
        self._x = np.zeros(0, np.float32)      # padded, dithered int16-range samples from mel frame _mel_next
        self._x_end = 0                        # padded samples made
        self._mel = np.zeros((0, 32), np.float32)  # dB mel frames (unclipped) from _mel_start
        self._mel_start = 0
        self._mel_next = 0                     # mel frames made
        self._peak = np.float32(-np.inf)       # the loudest dB mel value so far
        self._emb = np.zeros((0, part.dim), np.float32)  # window embeddings from window _emb_start
        self._emb_start = 0
        self._ended = False
        self.done = 0                          # feature frames made
        self._append(np.zeros(EMBED_PAD, np.float32))  # the call's leading silence

    # -- geometry of the whole-file call (psfa.audio.embedding.SpeechEmbedding._embed) -----------------
    def _centres_ms(self, windows: np.ndarray) -> np.ndarray:
        """The centres (ms of audio time) of windows ``windows`` (as the whole-file call computes them)."""
        return MEL_HOP_MS * (self._stride * windows) + self._centre_ms - 1000.0 * EMBED_PAD / SAMPLE_RATE

    def _windows_made(self) -> int:
        """Windows whose mel frames are all made."""
        return max(0, (self._mel_next - self._width) // self._stride + 1)

    # -- input --------------------------------------------------------------------------------------
    def feed(self, audio: np.ndarray) -> None:
        if self._ended:
            raise ValueError("the stream has ended")
        self._append(audio)

    def end(self) -> None:
        """No more audio: the trailing 0.5 s of (dithered) silence."""
        if not self._ended:
            self._append(np.zeros(EMBED_PAD, np.float32))
            self._ended = True

    def _append(self, audio: np.ndarray) -> None:
        """Append audio, dither it as the whole-file call does at its position, make the mel frames it completes."""
        start, n = self._x_end, audio.size
        x = (audio + self._dither.span(start, start + n) * self._scale) * _INT16
        self._x = np.concatenate([self._x, x.astype(np.float32)])
        self._x_end += n
        upto = max(0, (self._x_end - _MEL_WIDTH) // _MEL_HOP + 1)
        if upto <= self._mel_next:
            return
        x_start = self._x_end - self._x.size  # = _MEL_HOP * self._mel_next
        lo = _MEL_HOP * self._mel_next - x_start
        seg = self._x[lo:lo + _MEL_HOP * (upto - 1 - self._mel_next) + _MEL_WIDTH]
        mel = np.asarray(self._session.run(None, {self._input: seg[None]})[0], np.float32).reshape(-1, 32)
        self._peak = max(self._peak, mel.max())
        self._mel = np.concatenate([self._mel, mel])
        self._mel_next = upto
        self._x = self._x[_MEL_HOP * upto - x_start:]

    # -- output -------------------------------------------------------------------------------------
    def take(self, upto: int) -> np.ndarray:
        """Frames ``done .. upto - 1`` ``(upto - done, 96)``; their audio must have been fed (or the end)."""
        first = self.done
        if upto <= first:
            return np.zeros((0, self.silence.size), np.float32)
        t = (np.arange(first, upto) + 0.5) * 1000.0 / FEATURE_FPS
        made = self._windows_made()
        # the window after each frame's centre (the whole-file call clamps past the last one at the end)
        first_centre = float(self._centres_ms(np.array([0]))[0])
        need = int(np.floor((t[-1] - first_centre) / (self._stride * 10.0))) + 2
        if need > made and not self._ended:
            raise ValueError(f"frames up to {upto} need {need} embedding windows, {made} are made")
        self._embed(min(need, made))
        windows = self._emb_start + np.arange(len(self._emb))
        out = self._interp(t, self._centres_ms(windows), self._emb)
        self.done = upto
        self._trim(first_centre)
        return out

    def _embed(self, upto: int) -> None:
        """Embed windows up to ``upto`` (exclusive)."""
        have = self._emb_start + len(self._emb)
        if upto <= have:
            return
        lo = self._stride * have - self._mel_start
        mel = self._mel[lo:lo + self._stride * (upto - 1 - have) + self._width]
        mel = np.maximum(mel, self._peak - np.float32(TOP_DB)) / 10.0 + 2.0
        emb = self.part.window_embeddings(mel, self._stride * np.arange(upto - have))
        self._emb = np.concatenate([self._emb, np.asarray(emb, np.float32)])

    @staticmethod
    def _interp(t: np.ndarray, centres: np.ndarray, values: np.ndarray) -> np.ndarray:
        """``np.interp(t, centres, values[:, d])`` for every column ``d``, as float32 (the same arithmetic:
        ``slope * (t - c_j) + v_j``; past the last centre the last value)."""
        v = values.astype(np.float64)
        j = np.clip(np.searchsorted(centres, t, side="right") - 1, 0, len(centres) - 2)
        slope = (v[j + 1] - v[j]) / (centres[j + 1] - centres[j])[:, None]
        out = slope * (t - centres[j])[:, None] + v[j]
        past = t >= centres[-1]
        out[past] = v[-1]
        return out.astype(np.float32)

    def _trim(self, first_centre: float) -> None:
        """Drop embeddings no later frame reads and mel frames no later window reads."""
        t_next = (self.done + 0.5) * 1000.0 / FEATURE_FPS
        keep = max(0, int(np.floor((t_next - first_centre) / (self._stride * 10.0))))
        if keep > self._emb_start:
            drop = min(keep - self._emb_start, max(0, len(self._emb) - 2))
            self._emb = self._emb[drop:]
            self._emb_start += drop
        keep_mel = self._stride * (self._emb_start + len(self._emb)) - self._mel_start
        if keep_mel > 0:
            self._mel = self._mel[keep_mel:]
            self._mel_start += keep_mel


def part_stream(part) -> LogMelPart | SpeechEmbeddingPart:
    """The incremental form of one featurizer part (``logmel``, ``speechemb`` or ``speechmid``)."""
    if part.name == "logmel":
        return LogMelPart(part)
    if part.name in ("speechemb", "speechmid"):
        return SpeechEmbeddingPart(part)
    raise ValueError(f"featurizer part {part.name!r} has no incremental form")
