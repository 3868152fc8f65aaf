"""Real noise and other languages: speech the enroll protocol has no tracking of, scored without it.

Two sets of clips in the shared audio folder (``../shared/data/audio``, test data, never shipped) have no
video, so nothing says how the person's lips moved. What they do allow:

- **Real noise** (:data:`NOISY`, the DreamTalk noise set): one 6.4 s English sentence clean
  (:data:`CLEAN`) and mixed with recorded meeting noise at SNR 20 / 10 / 0 dB, cafeteria and office
  noise at 0 dB. A person's enrolled model animates the clean sentence; each noisy version is scored
  against that animation as if it were the truth: ``drift`` = AVD-L (noisy vs clean animation) / AVD-L
  (clean animation vs a still neutral face), i.e. how far the noise moves the lips measured in the
  animation's own motion (0 = unaffected, 1 = as large as the motion itself); ``gap_corr`` = inner-lip
  gap correlation with the clean animation; ``amp`` = the std of the noisy animation's gap / the clean
  one's (below 1: the noise shrinks the mouth's movement).
- **Other languages** (:data:`LANGUAGES`, DreamTalk's German, Spanish, French, Japanese and Chinese
  clips, beside two English ones): no truth and no clean twin, so only whether the mouth moves as much as
  the person's does: ``amp_vs_tracked`` = the std of the animation's inner-lip gap / the std of the
  person's tracked gap on the protocol's validation clips, and ``closed_share`` = the share of frames
  animated with the lips closed (gap under the person's closure threshold) beside ``tracked_closed_share``,
  the same share in the person's tracking.

The figures are means over the persons in the report; they tell noise that breaks the animation
(drift near 1, amp far below 1) or a language it mumbles (amp_vs_tracked far below the English rows'),
not whether the lips are right.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from psfa.audio.decode import SAMPLE_RATE, load_audio
from psfa.audio.frames import FPS
from psfa.bench import metrics as M
from psfa.topology import Topology

#: the clean reference of the noise set
CLEAN = "a_en_clean_narrative.wav"
#: label -> the clean sentence with recorded noise mixed in
NOISY = {"meeting 20 dB": "a_en_noisy_meeting_snr20.wav", "meeting 10 dB": "a_en_noisy_meeting_snr10.wav",
         "meeting 0 dB": "a_en_noisy_meeting_snr0.wav", "cafeteria 0 dB": "a_en_noisy_cafeteria_snr0.wav",
         "office 0 dB": "a_en_noisy_office_snr0.wav"}
#: label -> a speech clip in that language (the two English ones are the reference rows)
LANGUAGES = {"en (clean narrative)": CLEAN, "en (JFK)": "a_en_jfk.flac", "de": "a_de_dreamtalk_German1.wav",
             "es": "a_es_dreamtalk_spanish3.wav", "fr": "a_fr_dreamtalk_french1.wav",
             "ja": "a_ja_dreamtalk_japan1.wav", "zh": "a_zh_dreamtalk_chinese1.wav"}
#: at most this much of each clip is animated
MAX_SECONDS = 10.0

#: ``(audio (S,) 16 kHz, frames) -> displacements (frames, N, 3)``: a person's enrolled model(s)
Predict = Callable[[np.ndarray, int], np.ndarray]


@dataclass(frozen=True)
class ConditionClips:
    """The decoded clips (16 kHz mono float32), each at most :data:`MAX_SECONDS`."""

    clean: np.ndarray
    noisy: dict[str, np.ndarray]
    languages: dict[str, np.ndarray]


def missing(audio_dir: Path) -> list[str]:
    """The clips this section needs that are not under ``audio_dir``."""
    return [n for n in dict.fromkeys([CLEAN, *NOISY.values(), *LANGUAGES.values()]) if not (Path(audio_dir) / n).is_file()]


def load_clips(audio_dir: Path) -> ConditionClips | None:
    """The clips under ``audio_dir``, or None when any is missing (the section is then left out)."""
    if missing(audio_dir):
        return None

    def clip(name: str) -> np.ndarray:
        return load_audio(Path(audio_dir) / name)[: int(MAX_SECONDS * SAMPLE_RATE)]

    return ConditionClips(clip(CLEAN), {k: clip(v) for k, v in NOISY.items()},
                          {k: clip(v) for k, v in LANGUAGES.items()})


def frames_of(audio: np.ndarray) -> int:
    """Animation frames (25 fps) that ``audio`` covers."""
    return max(1, int(len(audio) / SAMPLE_RATE * FPS))


def score_noise(predict: Predict, clips: ConditionClips, identity: np.ndarray, topology: Topology) -> dict:
    """``{label: {"drift", "gap_corr", "amp"}}`` of each noisy version against the clean animation."""
    n = frames_of(clips.clean)
    clean = predict(clips.clean, n)
    out = {}
    for label, audio in clips.noisy.items():
        s = M.motion_scores(predict(audio, n), clean, identity, topology)
        out[label] = {"drift": s.ratio_l, "gap_corr": s.gap_corr, "amp": s.amp_ratio}
    return out


def score_languages(predict: Predict, clips: ConditionClips, identity: np.ndarray, topology: Topology,
                    tracked_gaps: list[np.ndarray], threshold_mm: float) -> dict:
    """``{label: {"amp_vs_tracked", "closed_share", "tracked_closed_share"}}`` per language clip;
    ``tracked_gaps``: the person's tracked inner-lip gaps (mm) on the validation clips (kept frames)."""
    tracked = np.concatenate([np.asarray(g, np.float64) for g in tracked_gaps])
    tracked_std = max(float(tracked.std()), 1e-9)
    tracked_closed = float((tracked < threshold_mm).mean()) if np.isfinite(threshold_mm) else float("nan")
    out = {}
    for label, audio in clips.languages.items():
        gap = M.lip_gap(predict(audio, frames_of(audio)), identity, topology)
        out[label] = {"amp_vs_tracked": float(gap.std() / tracked_std),
                      "closed_share": float((gap < threshold_mm).mean()) if np.isfinite(threshold_mm) else float("nan"),
                      "tracked_closed_share": tracked_closed}
    return out
