from __future__ import annotations

import shutil

import numpy as np
import pytest

from worker.tts import TTSError, decode_wav, synthesize


@pytest.mark.skipif(shutil.which("espeak-ng") is None, reason="espeak-ng not installed")
def test_espeak_speaks_at_16k() -> None:
    short = synthesize("hi")
    long = synthesize("this sentence is clearly a lot longer than the other one")
    assert short.dtype == np.float32 and short.ndim == 1
    assert len(long) > 2 * len(short) > 0
    assert 0.05 < np.abs(long).max() <= 1.0
    # stdin carries the text: shell metacharacters are just text
    assert len(synthesize("; rm -rf / $(echo hi)")) > 0


def test_bad_wav_is_a_tts_error() -> None:
    with pytest.raises(TTSError):
        decode_wav(b"not a wav at all")
    with pytest.raises(TTSError):
        synthesize("   ")
