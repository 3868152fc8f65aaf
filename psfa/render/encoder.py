"""Stream RGB frames into an H.264 (yuv420p) + AAC MP4 through the ffmpeg binary of imageio-ffmpeg.

Frames go to ffmpeg's stdin from a writer thread through a small bounded queue, so rendering the
next frame overlaps with encoding and memory stays bounded whatever the length. The audio track is
written to a temporary WAV first, padded or cut to the video's length, and both streams start at 0
(the AAC encoder delay is recorded in the MP4 edit list, so players align sample 0 with frame 0).
"""

from __future__ import annotations

import logging
import queue
import subprocess
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from psfa.errors import UserError
from psfa.export.wav import write_wav

log = logging.getLogger(__name__)


class EncodeError(UserError):
    """ffmpeg failed or is missing."""

    code = "encode-failed"


@dataclass(frozen=True)
class EncoderConfig:
    """x264 / AAC settings. ``crf`` 18-23 is visually near-lossless for these renders."""

    crf: int = 20
    preset: str = "veryfast"
    audio_bitrate: str = "128k"
    queue_frames: int = 8
    threads: int = 0  # 0: let x264 decide


def ffmpeg_exe() -> str:
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except Exception as exc:
        raise EncodeError(f"no ffmpeg binary ({exc}); pip install imageio-ffmpeg") from exc


def fit_audio(audio: np.ndarray, sample_rate: int, seconds: float) -> np.ndarray:
    """Pad with silence or cut ``audio`` to ``seconds``; warns when that changes it by more than 40 ms."""
    n = int(round(seconds * sample_rate))
    if abs(len(audio) - n) > 0.04 * sample_rate:
        log.warning("audio lasts %.3f s, video %.3f s: %s to the video length", len(audio) / sample_rate,
                    seconds, "padding" if len(audio) < n else "cutting")
    if len(audio) >= n:
        return audio[:n]
    return np.concatenate([audio, np.zeros(n - len(audio), audio.dtype)])


class Mp4Writer:
    """Context manager: ``with Mp4Writer(path, w, h, fps, audio, sr) as w: w.write(rgb)``.

    Frames are ``(h, w, 3)`` uint8, top row first. On exit the file is complete (or removed after an
    error inside the block).
    """

    def __init__(self, path: Path | str, width: int, height: int, fps: float, audio: np.ndarray | None = None,
                 sample_rate: int = 16000, num_frames: int | None = None, config: EncoderConfig | None = None) -> None:
        if width % 2 or height % 2:
            raise EncodeError(f"yuv420p needs even frame sizes, got {width}x{height}")
        self.path = Path(path)
        self.width, self.height, self.fps = width, height, float(fps)
        self.config = config or EncoderConfig()
        self._audio, self._sample_rate, self._num_frames = audio, sample_rate, num_frames
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        self._proc: subprocess.Popen[bytes] | None = None
        self._queue: queue.Queue[bytes | None] = queue.Queue(maxsize=self.config.queue_frames)
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self.frames_written = 0

    # ------------------------------------------------------------------ lifecycle

    def _command(self, wav: Path | None) -> list[str]:
        cfg = self.config
        cmd = [ffmpeg_exe(), "-hide_banner", "-loglevel", "error", "-y",
               "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{self.width}x{self.height}", "-r", f"{self.fps:g}",
               "-i", "pipe:0"]
        if wav is not None:
            cmd += ["-i", str(wav), "-map", "0:v:0", "-map", "1:a:0", "-c:a", "aac", "-b:a", cfg.audio_bitrate]
        cmd += ["-c:v", "libx264", "-preset", cfg.preset, "-crf", str(cfg.crf), "-pix_fmt", "yuv420p",
                "-profile:v", "high", "-movflags", "+faststart"]
        if cfg.threads:
            cmd += ["-threads", str(cfg.threads)]
        return cmd + [str(self.path)]

    def __enter__(self) -> Mp4Writer:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        wav = None
        if self._audio is not None:
            self._tmp = tempfile.TemporaryDirectory(prefix="psfa-mp4-")
            wav = Path(self._tmp.name) / "audio.wav"
            audio = self._audio
            if self._num_frames is not None:
                audio = fit_audio(audio, self._sample_rate, self._num_frames / self.fps)
            write_wav(wav, audio, self._sample_rate)
        cmd = self._command(wav)
        log.debug("ffmpeg: %s", " ".join(cmd))
        self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        self._thread = threading.Thread(target=self._pump, name="psfa-mp4-writer", daemon=True)
        self._thread.start()
        return self

    def _pump(self) -> None:
        assert self._proc is not None and self._proc.stdin is not None
        try:
            while (item := self._queue.get()) is not None:
                self._proc.stdin.write(item)
        except BaseException as exc:  # noqa: BLE001 - reported by write() / close()
            self._error = exc
            while self._queue.get() is not None:  # drain so the producer never blocks
                pass

    def write(self, frame: np.ndarray) -> None:
        """Queue one ``(height, width, 3)`` uint8 frame (blocks when the encoder is behind)."""
        if frame.shape != (self.height, self.width, 3) or frame.dtype != np.uint8:
            raise EncodeError(f"frame must be ({self.height}, {self.width}, 3) uint8, got {frame.shape} {frame.dtype}")
        if self._error is not None:
            self._fail()
        self._queue.put(np.ascontiguousarray(frame).tobytes())
        self.frames_written += 1

    def _fail(self) -> None:
        err = b""
        if self._proc is not None:
            try:
                self._proc.wait(timeout=10)
                err = self._proc.stderr.read() if self._proc.stderr else b""
            except subprocess.TimeoutExpired:
                self._proc.kill()
        raise EncodeError(f"ffmpeg failed: {err.decode(errors='replace').strip()[-400:] or self._error}")

    def __exit__(self, exc_type, exc, tb) -> None:
        assert self._proc is not None and self._thread is not None
        self._queue.put(None)
        self._thread.join()
        try:
            if self._proc.stdin:
                self._proc.stdin.close()
        except OSError:
            pass
        rc = self._proc.wait()
        stderr = self._proc.stderr.read().decode(errors="replace") if self._proc.stderr else ""
        if self._proc.stderr:
            self._proc.stderr.close()
        if self._tmp is not None:
            self._tmp.cleanup()
        if exc_type is not None:
            self.path.unlink(missing_ok=True)
            return
        if rc != 0 or self._error is not None:
            self.path.unlink(missing_ok=True)
            raise EncodeError(f"ffmpeg exited with {rc}: {stderr.strip()[-400:] or self._error}")
        if self.frames_written == 0:
            self.path.unlink(missing_ok=True)
            raise EncodeError("no frames were written")
