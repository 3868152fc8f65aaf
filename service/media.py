"""Cheap upload checks in the API: content sniffing and a PyAV probe (stream headers, one decoded video
frame, and the real packets of the last seconds, so a truncated file is refused; no full decode).

Bad input gets its 4xx at upload; the worker raises the same codes (psfa.errors.InputMediaError) when
it finds a problem later, so the problem ``type`` is the same either way.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from psfa.errors import InputMediaError

_VIDEO_MAGIC = (
    (4, b"ftyp"),            # MP4 / MOV / M4V / 3GP
    (0, b"\x1a\x45\xdf\xa3"),  # Matroska / WebM
    (0, b"\x00\x00\x01\xba"),  # MPEG program stream (.mpg)
    (0, b"\x00\x00\x01\xb3"),  # MPEG video elementary stream
    (0, b"FLV"),
    (0, b"OggS"),
)
_AUDIO_MAGIC = (
    (0, b"RIFF"),            # WAV (and AVI, rejected by the probe when it has no audio)
    (0, b"fLaC"),
    (0, b"OggS"),
    (0, b"ID3"),
    (0, b"\xff\xfb"), (0, b"\xff\xf3"), (0, b"\xff\xf2"), (0, b"\xff\xf1"), (0, b"\xff\xf9"),  # MP3 / AAC ADTS
    (4, b"ftyp"),            # M4A
    (0, b"\x1a\x45\xdf\xa3"),  # WebM audio
    (0, b"FORM"),            # AIFF
)


@dataclass
class MediaInfo:
    duration_s: float
    has_video: bool
    has_audio: bool
    width: int | None = None
    height: int | None = None
    fps: float | None = None
    video_codec: str | None = None
    audio_codec: str | None = None
    format: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"duration_s": round(self.duration_s, 3), "has_video": self.has_video, "has_audio": self.has_audio,
                "width": self.width, "height": self.height, "fps": self.fps, "video_codec": self.video_codec,
                "audio_codec": self.audio_codec, "format": self.format}


def _sniff(head: bytes, table) -> bool:
    if head[:4] == b"RIFF" and head[8:12] == b"AVI ":
        return table is _VIDEO_MAGIC
    return any(head[off:off + len(magic)] == magic for off, magic in table)


#: containers whose declared duration comes from an index or header (not estimated from the bit rate):
#: packets that end well before it mean the file was cut short
_INDEXED_FORMATS = frozenset({"mov,mp4,m4a,3gp,3g2,mj2", "matroska,webm", "avi", "wav", "flac", "aiff", "w64"})
#: seconds before the declared end where the probe starts reading real packets
_TAIL_WINDOW_S = 2.0
#: how far (s) the real packets may end before the declared duration (priming, rounding, edit lists)
_TRUNCATION_TOLERANCE_S = 0.5


def _packets_end(c, streams: list, from_s: float | None) -> float | None:
    """Demux ``streams`` of the open container ``c`` from ``from_s`` seconds (None: from where it
    stands) to EOF and return the latest packet end (pts + duration, s), None when no packet came."""
    if from_s is not None:
        c.seek(int(max(from_s, 0.0) * 1e6), backward=True, any_frame=True)
    end = None
    for pkt in c.demux(*streams):
        if pkt.pts is None or not pkt.size:
            continue
        t = float((pkt.pts + (pkt.duration or 0)) * pkt.time_base)
        end = t if end is None else max(end, t)
    return end


def _real_duration(c, streams: list, start_s: float, claimed_s: float) -> float:
    """The duration (s) the file's real packets reach: read from ``_TAIL_WINDOW_S`` before the declared
    end ``claimed_s`` (s from ``start_s``); when nothing is there (cut short) or nothing is declared,
    demux everything from the start."""
    end = _packets_end(c, streams, start_s + claimed_s - _TAIL_WINDOW_S) if claimed_s else None
    if end is None:
        end = _packets_end(c, streams, 0.0)
    return max((end or 0.0) - start_s, 0.0)


def probe(path: Path) -> MediaInfo:
    """Open the container with PyAV, read stream headers, decode one video frame and check that the real
    packets reach the declared duration (read from the last seconds only). ``duration_s`` is the declared
    duration, or the real one when nothing is declared or a bit-rate estimate overshoots. Raises
    InputMediaError(corrupt-media) if the file cannot be parsed or is cut short of its declared length."""
    import av

    try:
        with av.open(str(path), metadata_errors="ignore") as c:
            v = next(iter(c.streams.video), None)
            a = next(iter(c.streams.audio), None)
            duration = float(c.duration) / 1e6 if c.duration else 0.0
            if not duration:
                for st in (v, a):
                    if st is not None and st.duration and st.time_base:
                        duration = max(duration, float(st.duration * st.time_base))
            if v is not None:
                # one decoded frame proves the video stream is real
                try:
                    next(c.decode(v))
                except StopIteration:
                    raise InputMediaError("the video stream has no frames", "corrupt-media") from None
            streams = [st for st in (v, a) if st is not None]
            if streams:
                start = float(c.start_time) / 1e6 if c.start_time is not None else 0.0
                real = _real_duration(c, streams, start, duration)
                if real < duration - _TRUNCATION_TOLERANCE_S:
                    if c.format.name in _INDEXED_FORMATS:
                        raise InputMediaError(f"the file is truncated: its streams end at {real:.1f} s but its "
                                              f"header declares {duration:.1f} s", "corrupt-media")
                    duration = real  # the declared duration was an estimate
                elif not duration:
                    duration = real
            fps = float(v.average_rate) if v is not None and v.average_rate else None
            return MediaInfo(duration, v is not None, a is not None,
                             v.codec_context.width if v is not None else None,
                             v.codec_context.height if v is not None else None, fps,
                             v.codec_context.name if v is not None else None,
                             a.codec_context.name if a is not None else None, c.format.name)
    except InputMediaError:
        raise
    except (av.error.FFmpegError, ValueError, OSError, StopIteration) as e:
        raise InputMediaError(f"the file cannot be decoded ({type(e).__name__})", "corrupt-media") from e


def check_video(path: Path, min_s: float, max_s: float) -> MediaInfo:
    """Validate an enrollment video: a video container, a video and an audio track, duration limits."""
    with open(path, "rb") as f:
        head = f.read(16)
    if not head:
        raise InputMediaError("the uploaded file is empty", "missing-file")
    if not _sniff(head, _VIDEO_MAGIC):
        raise InputMediaError("the file is not a video (expected MP4, MOV, MKV, WebM, MPEG or FLV)", "not-a-video")
    info = probe(path)
    if not info.has_video:
        raise InputMediaError("the file has no video stream", "not-a-video")
    if not info.has_audio:
        raise InputMediaError("the video has no audio track; the speaking style is learned from speech",
                              "no-audio")
    if info.duration_s < min_s:
        raise InputMediaError(f"the video lasts {info.duration_s:.1f} s; at least {min_s:.0f} s are needed",
                              "too-short")
    if info.duration_s > max_s:
        raise InputMediaError(f"the video lasts {info.duration_s:.1f} s; at most {max_s:.0f} s are accepted",
                              "too-long")
    return info


def check_audio(path: Path, max_s: float, min_s: float = 0.2) -> MediaInfo:
    """Validate speech audio for an animation (an audio file, or a video whose audio is used)."""
    with open(path, "rb") as f:
        head = f.read(16)
    if not head:
        raise InputMediaError("the uploaded file is empty", "missing-file")
    if not (_sniff(head, _AUDIO_MAGIC) or _sniff(head, _VIDEO_MAGIC)):
        raise InputMediaError("the file is not audio (expected WAV, FLAC, MP3, OGG, M4A or WebM)", "not-audio")
    info = probe(path)
    if not info.has_audio:
        raise InputMediaError("the file has no audio stream", "no-audio")
    if info.duration_s < min_s:
        raise InputMediaError(f"the audio lasts {info.duration_s:.2f} s; at least {min_s} s are needed", "too-short")
    if info.duration_s > max_s:
        raise InputMediaError(f"the audio lasts {info.duration_s:.1f} s; at most {max_s:.0f} s are accepted",
                              "too-long")
    return info
