"""The synthetic multi-subject corpus: synthetic speech + procedural facial motion per style.

Every subject has a :class:`Subject` profile: a voice and a motion
:class:`~psfa.data.articulation.Style`. The voice is an espeak-ng :class:`~psfa.audio.espeak.Voice`
(variant, pitch, range, rate) or, with ``SynthConfig.engine`` ``"mixed"`` or ``"flite"``, a
:class:`~psfa.audio.flite.FliteVoice` (a voice built from one real speaker's recordings). A clip is
one sentence spoken by one subject: the audio and its exact phoneme timings come from the speech
engine, the motion from :func:`psfa.data.articulation.articulate`. Content (which visemes, when) follows the phonemes and is
the same in every style; the style changes how.

Because motion is a function of (phoneme timings, style, seed), the exact ground truth of a style swap
exists: :func:`restyle` renders a clip's own timeline in another subject's style, which equals
:func:`render_sentence` with the clip's voice and the other style.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from psfa.audio import espeak, flite
from psfa.audio.decode import resample_audio
from psfa.audio.espeak import Utterance, Voice
from psfa.data.articulation import FaceRig, Style, articulate, rig_for
from psfa.data.clip import FPS, SAMPLE_RATE, Clip
from psfa.data.corpus import Corpus, CorpusError
from psfa.data.sentences import NUM_COMMON, SENTENCES
from psfa.files import atomic_write_json
from psfa.topology import DEFAULT_TOPOLOGY

log = logging.getLogger(__name__)

GENERATOR_VERSION = 1
SAMPLES_PER_FRAME = int(SAMPLE_RATE / FPS)  # 640

_VOICE_VARIANTS = ("m1", "m2", "m3", "m4", "m5", "m6", "m7", "f1", "f2", "f3", "f4", "f5")
_VOICE_BASES = ("en-us", "en-us", "en-us", "en")
#: Speech engines of :class:`SynthConfig`: espeak-ng for every subject, every other subject, or none.
ENGINES = ("espeak", "mixed", "flite")

AnyVoice = Voice | flite.FliteVoice


@dataclass(frozen=True)
class Subject:
    """A synthetic subject: id, voice and speaking style."""

    id: str
    voice: AnyVoice = field(default_factory=Voice)
    style: Style = field(default_factory=Style)

    def to_dict(self) -> dict:
        v = self.voice
        if isinstance(v, flite.FliteVoice):
            voice = {"engine": "flite", "name": v.name, "stretch": v.stretch, "f0_mean": v.f0_mean}
        else:
            voice = {"name": v.name, "rate": v.rate, "pitch": v.pitch, "range": v.range, "word_gap": v.word_gap}
        return {"id": self.id, "voice": voice, "style": self.style.to_dict()}

    @classmethod
    def from_dict(cls, data: dict) -> Subject:
        fields = dict(data["voice"])
        voice: AnyVoice = (flite.FliteVoice(**fields) if fields.pop("engine", "espeak") == "flite"
                           else Voice(**fields))
        return cls(id=data["id"], voice=voice, style=Style.from_dict(data["style"]))


def random_subject(subject_id: str, rng: np.random.Generator, index: int = 0) -> Subject:
    """A subject with a random voice (variant cycling with ``index`` so voices differ) and style."""
    variant = _VOICE_VARIANTS[index % len(_VOICE_VARIANTS)]
    base = _VOICE_BASES[int(rng.integers(len(_VOICE_BASES)))]
    female = variant.startswith("f")
    voice = Voice(name=f"{base}+{variant}", rate=int(rng.integers(145, 196)),
                  pitch=int(rng.integers(45, 80) if female else rng.integers(25, 60)),
                  range=int(rng.integers(30, 80)), word_gap=int(rng.integers(0, 3)))
    return Subject(id=subject_id, voice=voice, style=Style.random(rng))


def random_flite_subject(subject_id: str, rng: np.random.Generator, index: int = 0) -> Subject:
    """A subject with a Flite voice (cycling with ``index``), a random rate and pitch, and a style."""
    name = flite.VOICES[index % len(flite.VOICES)]
    female = name in flite.FEMALE
    voice = flite.FliteVoice(name=name, stretch=round(float(rng.uniform(0.87, 1.17)), 3),
                             f0_mean=int(rng.integers(160, 240) if female else rng.integers(90, 150)))
    return Subject(id=subject_id, voice=voice, style=Style.random(rng))


def speak_many(items: list[tuple[str, AnyVoice]], workers: int | None = None) -> list[Utterance]:
    """Speak ``(text, voice)`` pairs with each voice's engine; results in input order."""
    out: dict[int, Utterance] = {}
    for engine, kind in ((espeak, Voice), (flite, flite.FliteVoice)):
        picked = [k for k, (_, v) in enumerate(items) if isinstance(v, kind)]
        out.update(zip(picked, engine.synth_many([items[k] for k in picked], workers=workers)))
    return [out[k] for k in range(len(items))]


@dataclass
class Rendered:
    """One rendered sentence: audio ``(S,)`` 16 kHz with ``S = T * 640``, motion ``(T, N, 3)`` mm at 25 fps."""

    text: str
    audio: np.ndarray
    displacements: np.ndarray
    phonemes: list[tuple[str, float, float]]
    words: list[tuple[str, float]]


def render_motion(phonemes: list[tuple[str, float, float]], num_frames: int, style: Style, seed: int,
                  rig: FaceRig | None = None) -> np.ndarray:
    """Motion ``(T, N, 3)`` of a phoneme timeline in ``style`` (``seed`` fixes the per-segment variation)."""
    return articulate(phonemes, num_frames, style, rig or rig_for(DEFAULT_TOPOLOGY), fps=FPS, jitter_seed=seed)


def render_sentence(text: str, subject: Subject, seed: int = 0, rig: FaceRig | None = None,
                    utterance: Utterance | None = None) -> Rendered:
    """Speak ``text`` with ``subject.voice`` and animate it in ``subject.style``.

    The audio is resampled to 16 kHz and padded with silence to a whole number of 25 fps frames.
    Deterministic: the same arguments give the same arrays. ``utterance`` (from
    :func:`speak_many` of the same text and voice) skips the synthesis.
    """
    utt = utterance if utterance is not None else speak_many([(text, subject.voice)])[0]
    audio = resample_audio(utt.audio, utt.sample_rate, SAMPLE_RATE)
    frames = max(1, -(-audio.size // SAMPLES_PER_FRAME))
    padded = np.zeros(frames * SAMPLES_PER_FRAME, np.float32)
    padded[: audio.size] = audio
    phonemes = [(p.name, round(p.start, 6), round(p.end, 6)) for p in utt.phonemes]
    motion = render_motion(phonemes, frames, subject.style, seed, rig)
    return Rendered(text=text, audio=padded, displacements=motion, phonemes=phonemes, words=utt.words)


def restyle(clip: Clip, style: Style, rig: FaceRig | None = None) -> np.ndarray:
    """Exact style-swap ground truth: ``clip``'s own timeline (its audio) animated in ``style``.

    ``clip`` must come from this generator (its meta holds the phoneme timings and seed).
    Returns ``(T, N, 3)`` float32.
    """
    if "phonemes" not in clip.meta or "seed" not in clip.meta:
        raise ValueError(f"clip {clip.clip_id} is not synthetic (no phoneme timeline in its meta)")
    phonemes = [(str(n), float(a), float(b)) for n, a, b in clip.meta["phonemes"]]
    return render_motion(phonemes, clip.num_frames, style, int(clip.meta["seed"]), rig)


def assign_sentences(num_subjects: int, per_subject: int, rng: np.random.Generator,
                     pool: int = len(SENTENCES), num_common: int | None = None) -> list[list[int]]:
    """Choose sentence indices per subject, like VOCASET: a few said by everyone, most by 3-5 subjects.

    Returns one sorted list of ``per_subject`` distinct indices into :data:`SENTENCES` per subject.
    """
    if per_subject > pool:
        raise ValueError(f"{per_subject} sentences per subject, but the pool has {pool}")
    common = num_common if num_common is not None else min(NUM_COMMON, max(1, per_subject // 8))
    common = min(common, per_subject)
    chosen: list[set[int]] = [set(range(common)) for _ in range(num_subjects)]
    rest = [int(i) for i in rng.permutation(np.arange(common, pool))]
    lo, hi = min(3, num_subjects), min(5, num_subjects)
    for idx in rest:
        need = [s for s in range(num_subjects) if len(chosen[s]) < per_subject]
        if not need:
            break
        k = min(len(need), int(rng.integers(lo, hi + 1)))
        # prefer the subjects with most sentences still to choose, random among equals
        order = sorted(need, key=lambda s: (len(chosen[s]), rng.random()))
        for s in order[:k]:
            chosen[s].add(idx)
    for s in range(num_subjects):  # pool exhausted: fill with any sentence the subject lacks
        spare = [i for i in rng.permutation(pool) if int(i) not in chosen[s]]
        while len(chosen[s]) < per_subject:
            chosen[s].add(int(spare.pop()))
    return [sorted(c) for c in chosen]


@dataclass(frozen=True)
class SynthConfig:
    """How a synthetic corpus is made (written to the corpus's ``meta.json``)."""

    subjects: int = 12
    sentences: int = 40
    seed: int = 0
    topology: str = DEFAULT_TOPOLOGY
    workers: int | None = None  # speech synthesis processes (default: all CPUs); no effect on results
    engine: str = "espeak"  # one of ENGINES: "mixed" gives every second subject (S02, S04, ...) a Flite voice

    def __post_init__(self) -> None:
        if self.engine not in ENGINES:
            raise ValueError(f"unknown speech engine {self.engine!r}; choose one of {', '.join(ENGINES)}")


def make_subjects(cfg: SynthConfig) -> list[Subject]:
    """The corpus's subjects. With ``engine="espeak"`` exactly those of earlier versions (same seeds)."""
    rng = np.random.default_rng([cfg.seed, 1])
    order = rng.permutation(len(_VOICE_VARIANTS))
    subjects = [random_subject(f"S{k + 1:02d}", rng, int(order[k % len(order)]) + k // len(order))
                for k in range(cfg.subjects)]
    if cfg.engine == "espeak":
        return subjects
    frng = np.random.default_rng([cfg.seed, 4])
    flite_at = range(cfg.subjects) if cfg.engine == "flite" else range(1, cfg.subjects, 2)
    for n, k in enumerate(flite_at):
        subjects[k] = random_flite_subject(subjects[k].id, frng, n)
    return subjects


def clip_seed(corpus_seed: int, subject_index: int, sentence_index: int) -> int:
    return int(np.random.default_rng([corpus_seed, 2, subject_index, sentence_index]).integers(2**31))


def synthesize_corpus(out_dir: Path | str, config: SynthConfig = SynthConfig(),
                      progress: Callable[[str, float], None] | None = None) -> Corpus:
    """Write a synthetic corpus to ``out_dir`` (a new or empty folder) and return it."""
    out_dir = Path(out_dir)
    if (out_dir / "index.json").exists():
        raise CorpusError(f"{out_dir} already holds a corpus; choose a new folder")
    subjects = make_subjects(config)
    assignment = assign_sentences(config.subjects, config.sentences, np.random.default_rng([config.seed, 3]))
    rig = rig_for(config.topology)
    meta = {"generator": "psfa.data.synth", "version": GENERATOR_VERSION,
            "config": {"subjects": config.subjects, "sentences": config.sentences, "seed": config.seed,
                       "topology": config.topology, "engine": config.engine},
            "subjects": [s.to_dict() for s in subjects]}
    corpus = Corpus.create(out_dir, config.topology, meta=meta)
    t0 = time.perf_counter()
    jobs = [(si, idx) for si, ids in enumerate(assignment) for idx in ids]
    if progress:
        progress("speech", 0.0)
    utterances = speak_many([(SENTENCES[idx], subjects[si].voice) for si, idx in jobs], workers=config.workers)
    if progress:
        progress("speech", 1.0)

    def clips():
        for done, ((si, idx), utt) in enumerate(zip(jobs, utterances), start=1):
            subject = subjects[si]
            seed = clip_seed(config.seed, si, idx)
            r = render_sentence(SENTENCES[idx], subject, seed=seed, rig=rig, utterance=utt)
            yield Clip(subject=subject.id, sentence=f"sent{idx:03d}", transcript=r.text, audio=r.audio,
                       displacements=r.displacements, topology=config.topology, source="synthetic",
                       identity=rig.template.astype(np.float32),
                       meta={"phonemes": [list(p) for p in r.phonemes], "words": [list(w) for w in r.words],
                             "seed": seed, "style": subject.style.to_dict(), "voice": subject.to_dict()["voice"]})
            if progress:
                progress("motion", done / len(jobs))

    corpus.add_many(clips())  # written one by one as they are made; the index once at the end
    atomic_write_json(out_dir / "meta.json", {**meta, "seconds": round(time.perf_counter() - t0, 2)})
    log.info("synthesised %d clips (%.1f min) in %.1f s", len(corpus), corpus.minutes, time.perf_counter() - t0)
    return corpus


def corpus_subjects(corpus: Corpus) -> dict[str, Subject]:
    """The subject profiles stored in a synthetic corpus's ``meta.json``."""
    meta = json.loads((corpus.root / "meta.json").read_text())
    return {s["id"]: Subject.from_dict(s) for s in meta.get("subjects", [])}


def make_corpus(out_dir: Path | str, subjects: int = 3, sentences: int = 6, seed: int = 0) -> Corpus:
    """A small synthetic corpus for tests (a few seconds): ``subjects`` x ``sentences`` clips."""
    return synthesize_corpus(out_dir, SynthConfig(subjects=subjects, sentences=sentences, seed=seed))
