from __future__ import annotations

import wave

import numpy as np
import pytest

from psfa.audio.decode import load_audio, normalise_loudness, speech_rms
from psfa.errors import InputMediaError


def _write_wav(path, audio: np.ndarray, rate: int, channels: int = 1) -> None:
    data = (np.clip(audio, -1, 1) * 32767).astype("<i2")
    if channels > 1:
        data = np.repeat(data[:, None], channels, axis=1)
    with wave.open(str(path), "wb") as w:
        w.setnchannels(channels)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(data.tobytes())


def test_decode_resamples_stereo_44k(tmp_path) -> None:
    rate = 44100
    t = np.arange(rate) / rate
    _write_wav(tmp_path / "a.wav", 0.5 * np.sin(2 * np.pi * 440 * t), rate, channels=2)
    audio = load_audio(tmp_path / "a.wav")
    assert audio.dtype == np.float32 and audio.ndim == 1
    assert abs(audio.size - 16000) <= 32
    spec = np.abs(np.fft.rfft(audio[1000:15000]))
    peak_hz = np.argmax(spec) * 16000 / 14000
    assert abs(peak_hz - 440) < 3
    assert abs(np.abs(audio[1000:15000]).max() - 0.5) < 0.02


def test_decode_errors(tmp_path) -> None:
    with pytest.raises(InputMediaError, match="no such file"):
        load_audio(tmp_path / "missing.wav")
    (tmp_path / "empty.wav").write_bytes(b"")
    with pytest.raises(InputMediaError, match="empty"):
        load_audio(tmp_path / "empty.wav")
    (tmp_path / "junk.mp3").write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(InputMediaError, match="not a readable|cannot be decoded|no audio"):
        load_audio(tmp_path / "junk.mp3")
    # a video without an audio stream
    import av

    with av.open(str(tmp_path / "silent.mp4"), "w") as out:
        stream = out.add_stream("mpeg4", rate=25)
        stream.width, stream.height, stream.pix_fmt = 64, 64, "yuv420p"
        for i in range(5):
            frame = av.VideoFrame.from_ndarray(np.full((64, 64, 3), i * 40, np.uint8), format="rgb24")
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    with pytest.raises(InputMediaError, match="no audio stream"):
        load_audio(tmp_path / "silent.mp4")


def test_16k_pcm_wav_reads_directly_with_ffmpegs_numbers(tmp_path) -> None:
    """The direct read of a 16 kHz PCM16 WAV (the API's usual upload) gives exactly what the PyAV
    decoder gives: mono, stereo with different channels, a time limit; other WAVs still decode."""
    from psfa.audio import decode

    rng = np.random.default_rng(0)
    speechlike = (0.3 * rng.standard_normal(48000) * np.sin(np.arange(48000) / 800.0)).astype(np.float32)
    _write_wav(tmp_path / "mono.wav", speechlike, 16000)
    left = (np.clip(speechlike, -1, 1) * 32767).astype("<i2")
    with wave.open(str(tmp_path / "stereo.wav"), "wb") as w:
        w.setnchannels(2)
        w.setsampwidth(2)
        w.setframerate(16000)
        w.writeframes(np.stack([left, (left // 3).astype("<i2")], 1).tobytes())
    for name in ("mono.wav", "stereo.wav"):
        for limit in (None, 1.3):
            direct = decode._pcm16_wav(tmp_path / name, 16000, limit)
            assert direct is not None
            np.testing.assert_array_equal(direct, decode._decode_with_av(tmp_path / name, 16000, limit))
    np.testing.assert_array_equal(load_audio(tmp_path / "mono.wav"), decode._decode_with_av(tmp_path / "mono.wav", 16000, None))
    with wave.open(str(tmp_path / "u8.wav"), "wb") as w:  # 8-bit PCM: not the direct read's case
        w.setnchannels(1)
        w.setsampwidth(1)
        w.setframerate(16000)
        w.writeframes((128 + 60 * np.sin(np.arange(16000) * 0.05)).astype(np.uint8).tobytes())
    assert decode._pcm16_wav(tmp_path / "u8.wav", 16000, None) is None
    assert abs(load_audio(tmp_path / "u8.wav").size - 16000) <= 32
    _write_wav(tmp_path / "22k.wav", speechlike, 22050)
    assert decode._pcm16_wav(tmp_path / "22k.wav", 16000, None) is None


def test_truncated_wav_keeps_what_decodes(tmp_path) -> None:
    rate = 16000
    _write_wav(tmp_path / "a.wav", 0.3 * np.sin(np.arange(rate) * 0.1), rate)
    raw = (tmp_path / "a.wav").read_bytes()
    (tmp_path / "cut.wav").write_bytes(raw[: len(raw) // 2])
    audio = load_audio(tmp_path / "cut.wav")
    assert 7000 < audio.size <= 8100


def test_loudness_normalisation() -> None:
    rng = np.random.default_rng(1)
    speech = np.concatenate([np.zeros(8000), 0.01 * rng.normal(size=16000), np.zeros(8000)]).astype(np.float32)
    out = normalise_loudness(speech, target_dbfs=-20.0)
    assert abs(20 * np.log10(speech_rms(out)) + 20.0) < 0.5
    assert np.array_equal(normalise_loudness(np.zeros(100, np.float32)), np.zeros(100, np.float32))
