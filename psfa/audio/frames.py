"""The feature-frame convention every featurizer follows: 50 frames per second of 16 kHz audio, two per
motion (video) frame at 25 fps.

Frame ``k`` describes the 20 ms interval ``[k, k + 1) * 20 ms``, its centre lies at ``(k + 0.5) / 50`` s
and ``F = ceil(S / 320)``. :mod:`psfa.audio.windows` relies on it.
"""

from __future__ import annotations

from psfa.audio.decode import SAMPLE_RATE

#: Motion (video) frame rate of every clip, recording and animation (the paper's 25 fps).
FPS = 25.0
FEATURE_FPS = 50.0
HOP = int(SAMPLE_RATE / FEATURE_FPS)  # 320 samples


def num_feature_frames(num_samples: int) -> int:
    """``ceil(S / 320)``: frames covering ``num_samples`` of 16 kHz audio."""
    return max(1, -(-int(num_samples) // HOP))
