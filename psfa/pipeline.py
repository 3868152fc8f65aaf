"""The method as a product: ``enroll`` a subject (video / recording -> fine-tuned checkpoint + style
code) and ``animate`` any speech in that style (audio -> :class:`psfa.export.animation.Animation`).

Progress: ``progress(stage, fraction)`` with stages ``track``, ``prepare``, ``train``, ``style``,
``animate``; ``fraction`` is the overall fraction of the whole call in [0, 1] (monotonic), so a job can
show it directly as its percentage.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from psfa.audio.alignment import align_phones, bilabial_segments
from psfa.audio.features import get_featurizer
from psfa.audio.windows import audio_windows
from psfa.data.corpus import Corpus
from psfa.data.features import corpus_features
from psfa.data.synth import make_corpus
from psfa.errors import InputMediaError, UserError
from psfa.export.animation import Animation
from psfa.files import atomic_write_json
from psfa.inference.closures import ClosureShape, apply_closures, self_shape
from psfa.inference.companion import COMPANION, Companion, average, companion_dir, companion_of, for_style
from psfa.inference.companion import predict as companion_predict
from psfa.inference.generate import audio_to_windows, generate
from psfa.inference.offset import correct_offset
from psfa.inference.style import extract_style
from psfa.progress import Progress
from psfa.settings import get_settings
from psfa.topology import get_topology
from psfa.tracking import track
from psfa.tracking.asr import transcribe
from psfa.tracking.recording import Recording
from psfa.training.blend import average_weights, blend_weights
from psfa.training.checkpoint import TopologyMismatchError, load_checkpoint, read_meta, write_model_state
from psfa.training.loop import TrainResult, train
from psfa.training.presets import TrainConfig, get_preset

log = logging.getLogger(__name__)


@dataclass
class EnrollResult:
    checkpoint_dir: Path
    style_code: list[float]
    metrics: dict = field(default_factory=dict)
    quality: dict = field(default_factory=dict)


def default_base_model() -> Path:
    """The base checkpoint: ``PSFA_BASE_MODEL_DIR`` when set, else the one shipped in ``psfa/assets/base``."""
    configured = get_settings().base_model_dir
    return Path(configured) if configured else Path(__file__).resolve().parent / "assets" / "base"


def _stage(progress: Progress | None, stage: str, lo: float, hi: float) -> Progress:
    """Map a sub-task's ``(inner_stage, fraction)`` onto ``[lo, hi]`` of the whole call, never going back."""
    last = [lo]

    def report(_inner: str, fraction: float) -> None:
        value = max(last[0], lo + (hi - lo) * min(1.0, max(0.0, fraction)))
        last[0] = value
        if progress:
            progress(stage, value)
    return report


def _load_recording(source, work_dir: Path, transcript: str | None, progress: Progress | None):
    if isinstance(source, Recording):
        return source
    path = Path(source)
    if Recording.is_folder(path):
        return Recording.load(path)
    if not path.is_file():
        raise InputMediaError(f"{path} is neither a video file nor a recording folder", code="not-a-video")
    return track(path, out_dir=work_dir / "recording", progress=_stage(progress, "track", 0.0, 0.3))


def default_aux_corpus(work_dir: Path) -> Corpus | None:
    """A small synthetic corpus (replayed during fine-tuning), made once under ``work_dir/aux-synth``."""
    root = work_dir / "aux-synth"
    if (root / "index.json").is_file():
        return Corpus(root)
    shutil.rmtree(root, ignore_errors=True)
    return make_corpus(root, subjects=4, sentences=5, seed=0)


def enroll(video_or_recording, work_dir: Path | str, preset: str = "fast", transcript: str | None = None,
           progress: Progress | None = None, base_model: Path | str | None = None, aux_corpora=(),
           subject_id: str = "subject", device: str = "auto", threads: int | None = None,
           correct_av_offset: bool = True, overrides: dict | None = None) -> EnrollResult:
    """Track (if given a video) -> clips -> fine-tune the base model -> style code -> checkpoint.

    Args:
        video_or_recording: a video path, a saved recording folder or a ``Recording``.
        work_dir: folder for the subject corpus, auxiliary data and the checkpoint (``work_dir/model``).
        preset: ``fast`` (fine-tune the base with replayed auxiliary clips), ``tiny`` (tests), or any
            other preset name (from scratch when the preset says so).
        base_model: base checkpoint for fine-tuning presets (default :func:`default_base_model`).
        aux_corpora: extra corpora (folders or ``Corpus``) replayed with the subject.
        threads: torch threads while training (``None``: unchanged; 1 is fastest on a busy 2-core box).
        correct_av_offset: estimate the clip's audio/video offset with the base model and shift the
            audio when the estimate is trusted (:mod:`psfa.inference.offset`); reported in the metrics.
        overrides: preset fields to change (benchmarks: ``{"max_steps": 500}``); the service passes none.
    """
    t0 = time.perf_counter()
    work_dir = Path(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    rec = _load_recording(video_or_recording, work_dir, transcript, progress)
    if transcript:
        rec.transcript = transcript
    report = _stage(progress, "prepare", 0.3, 0.35)
    report("prepare", 0.0)
    config = get_preset(preset, **(overrides or {}))
    init = _base_for(config, base_model, rec.topology)
    offset = None
    if init is not None and correct_av_offset:
        rec, offset = correct_offset(rec, load_checkpoint(init))
    clips = rec.to_clips(subject_id)
    if not clips:
        raise InputMediaError("the recording holds no usable speech segment", code="too-short")
    subject_corpus = Corpus.rebuild(work_dir / "corpus", rec.topology, clips)
    corpora = [subject_corpus]
    if config.replay_aux and not config.subject_only:
        aux = [c if isinstance(c, Corpus) else Corpus(c) for c in aux_corpora]
        if not aux:
            made = default_aux_corpus(work_dir)
            aux = [made] if made is not None else []
        corpora += [c for c in aux if c.topology == rec.topology]
    report("prepare", 1.0)
    out = work_dir / "model"
    fits = [_Fit(config, init, out, "model")]
    companion = _companion_base(config, init, rec.topology)
    if companion is not None and config.companion_lr is not None:  # its own lr, the rest of the preset
        fits.append(_Fit(replace(config, lr=config.companion_lr, companion_lr=None), companion, out / COMPANION,
                         COMPANION))
    runs: list[TrainResult] = []
    done: list[tuple[list[float], dict]] = []
    for i, fit in enumerate(fits):
        lo, hi = 0.35 + 0.6 * i / len(fits), 0.35 + 0.6 * (i + 1) / len(fits)
        fit_runs, extra = _fine_tune(fit, len(fits), corpora, subject_corpus, subject_id, rec, work_dir,
                                     _stage(progress, "train", lo, hi), device, threads)
        runs += fit_runs
        code, fit_metrics = _subject_style_and_metrics(fit.out, subject_corpus, subject_id)
        fit_metrics.update(extra)
        done.append((code, fit_metrics))
        if i > 0:  # the companion keeps its own style code beside its weights (psfa.inference.companion)
            result_i = _combined(fit_runs)
            fit_metrics.update({"base": fit.init.name if fit.init else None, "featurizer": read_meta(fit.out).get("featurizer"),
                                "lr": fit.config.lr, "steps": result_i.steps, "steps_planned": result_i.planned_steps,
                                "budget_met": result_i.budget_met, "train_seconds": round(result_i.seconds, 2)})
            _update_meta(fit.out, {"style_code": code, "metrics": fit_metrics})
    style_report = _stage(progress, "style", 0.95, 1.0)
    style_report("style", 0.0)
    result = _combined(runs)
    code, metrics = done[0]
    if len(done) > 1:
        metrics["companion"] = done[1][1]
    metrics.update(result.metrics)  # the first model's losses
    if not result.budget_met:
        log.warning("enrollment of %s got %d of %d planned fine-tuning steps (time cap %s s): the style is "
                    "less fitted than planned", subject_id, result.steps, result.planned_steps, config.max_seconds)
    metrics.update({"train_seconds": round(result.seconds, 2), "steps": result.steps,
                    "steps_planned": result.planned_steps, "budget_met": result.budget_met,
                    "training_stopped_by": result.stopped_by,
                    "av_offset": offset.to_dict() if offset is not None else None,
                    "windows_per_second": round(result.windows_per_second, 2),
                    "subject_seconds": round(sum(c.seconds for c in clips), 2),
                    "enroll_seconds": round(time.perf_counter() - t0, 2)})
    extra_meta: dict = {"style_code": code, "metrics": metrics}
    closure = closure_shape(rec)
    if closure is not None:
        extra_meta["closure"] = closure.to_dict()
    _update_meta(out, extra_meta)
    atomic_write_json(out / "style.json", style_document(code, out, subject_id))
    style_report("style", 1.0)
    return EnrollResult(checkpoint_dir=out, style_code=code, metrics=metrics, quality=dict(rec.quality))


@dataclass(frozen=True)
class _Fit:
    """One fine-tune of an enrollment: its preset, the base it starts from, the folder it ends in and the
    name of its soup members' scratch folders under the work folder."""

    config: TrainConfig
    init: Path | None
    out: Path
    scratch: str


def _fine_tune(fit: _Fit, fits: int, corpora: list[Corpus], subject_corpus: Corpus, subject_id: str,
               rec: Recording, work_dir: Path, progress: Progress, device: str,
               threads: int | None) -> tuple[list[TrainResult], dict]:
    """Train ``fit`` (its soup members: seeds ``seed + k``), keep their mean weights, blend towards the
    base and take back the pose anchor, as the preset says; the time cap is shared by every fine-tune of
    the enrollment (``fits`` of them). Returns the runs and the metrics of what was done after them."""
    config, init = fit.config, fit.init
    members = max(1, config.soup) if init is not None else 1
    share = None if config.max_seconds is None else config.max_seconds / (members * fits)
    runs = []
    for k in range(members):  # member k: seed + k; member 0 is the checkpoint
        member = replace(config, seed=config.seed + k, max_seconds=share)
        runs.append(train(member, corpora, fit.out if k == 0 else work_dir / f"{fit.scratch}-{k}", init=init,
                          subjects=[subject_id] if config.subject_only else None,
                          progress=_stage(progress, "train", k / members, (k + 1) / members),
                          device=device, identity=rec.identity, threads=threads,
                          extra_meta={"subject": subject_id, "quality": rec.quality, "source": rec.source}))
    metrics: dict = {}
    if init is not None and (config.pose_anchor > 0 or config.weight_share < 1 or members > 1):
        base, enrolled = load_checkpoint(init), load_checkpoint(fit.out)
        if members > 1:
            average_weights(enrolled.model, [load_checkpoint(r.checkpoint_dir).model for r in runs[1:]])
            for r in runs[1:]:
                shutil.rmtree(r.checkpoint_dir, ignore_errors=True)
            metrics["soup"] = members
        if config.weight_share < 1:
            blend_weights(base.model, enrolled.model, config.weight_share)
            metrics["weight_share"] = config.weight_share
        if config.pose_anchor > 0:
            anchor = pose_anchor(base, enrolled, subject_corpus, subject_id, rec.audio, config.pose_anchor)
            enrolled.model.decomposition.decoder.set_offset(anchor)
            size = np.linalg.norm(anchor, axis=-1)  # what enroll took back, per vertex (mm)
            metrics["pose_anchor"] = {"share": config.pose_anchor, "mean_mm": round(float(size.mean()), 4),
                                      "max_mm": round(float(size.max()), 4)}
        write_model_state(fit.out, enrolled.model)
    return runs, metrics


def _update_meta(folder: Path, changes: dict) -> None:
    meta = json.loads((folder / "meta.json").read_text())
    meta.update(changes)
    atomic_write_json(folder / "meta.json", meta)


def default_companion_model() -> Path:
    """The companion base: ``PSFA_COMPANION_MODEL_DIR`` when set, else psfa/assets/base_phonectc."""
    configured = get_settings().companion_model_dir
    return Path(configured) if configured else Path(__file__).resolve().parent / "assets" / "base_phonectc"


def _companion_base(config, init: Path | None, topology: str) -> Path | None:
    """The companion base a fine-tuning preset with ``companion_lr`` fine-tunes too (checked), else None."""
    if init is None or config.companion_lr is None:
        return None
    return _base_for(replace(config, init="base"), default_companion_model(), topology)


def _combined(runs: list[TrainResult]) -> TrainResult:
    """One result for several fine-tunes (a soup's members, the companion): the first one's loss metrics,
    steps and time summed."""
    if len(runs) == 1:
        return runs[0]
    seconds = sum(r.seconds for r in runs)
    windows = sum(r.windows_per_second * r.seconds for r in runs)
    return TrainResult(checkpoint_dir=runs[0].checkpoint_dir, metrics=runs[0].metrics, seconds=seconds,
                       steps=sum(r.steps for r in runs), windows_per_second=windows / max(seconds, 1e-9),
                       planned_steps=sum(r.planned_steps for r in runs),
                       stopped_by="time" if any(r.stopped_by == "time" for r in runs) else "schedule")


def closure_shape(rec: Recording) -> ClosureShape | None:
    """How the enrolled face closes its mouth (:mod:`psfa.inference.closures`), from its tracked frames;
    None when the lips never move in them."""
    centre = get_topology(rec.topology).centre_lip_pairs
    try:
        return ClosureShape.fit(rec.displacements, centre, keep=np.asarray(rec.confidence) > 0)
    except ValueError as exc:
        log.warning("no closure shape for this enrollment: %s", exc)
        return None


def _base_for(config, base_model: Path | str | None, topology: str) -> Path | None:
    """The base checkpoint a fine-tuning preset starts from (checked), or None for from-scratch presets."""
    if config.init != "base":
        return None
    init = Path(base_model) if base_model is not None else default_base_model()
    if not (init / "meta.json").is_file():
        raise UserError(f"base model {init} not found; build it with `psfa train --preset base` "
                        "(see docs/method.md) or set PSFA_BASE_MODEL_DIR", code="no-base-model")
    topo = read_meta(init).get("topology", {})
    if topo.get("name") != topology:
        raise TopologyMismatchError(f"base model {init} is for topology {topo.get('name')!r}, the recording "
                                    f"uses {topology!r}")
    return init


def style_document(code: list[float], checkpoint: Path | str, subject: str = "") -> dict:
    """The ``style.json`` written by ``enroll`` and ``psfa style``."""
    return {"format": 1, "style_code": [float(x) for x in code], "checkpoint": str(checkpoint), "subject": subject}


def read_style(path: Path | str) -> list[float]:
    """Style code from a ``style.json`` (or a bare JSON list)."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise UserError(f"{path} is not a readable style JSON: {exc}") from exc
    code = data.get("style_code") if isinstance(data, dict) else data
    if not isinstance(code, list) or not all(isinstance(x, (int, float)) for x in code):
        raise UserError(f"{path} holds no style_code list of numbers")
    return [float(x) for x in code]


def _style_of(ck, corpus: Corpus, subject: str) -> np.ndarray:
    """The subject's style code in ``ck``: its style encoder on the subject's longest clip (or the
    learned code of a style-embedding model; empty without style)."""
    infos = sorted(corpus.clips_of(subject), key=lambda c: -c.frames)
    if ck.model.decomposition.style_encoder is not None:
        return extract_style(ck.model, corpus.load(infos[0].id).displacements)
    if ck.model.decomposition.has_style:
        return np.asarray(ck.meta.get("styles", {}).get(subject, []), np.float32)
    return np.zeros(0, np.float32)


def pose_anchor(base, enrolled, corpus: Corpus, subject: str, audio: np.ndarray, share: float) -> np.ndarray:
    """``(N, 3)`` mm: ``share`` of the mean pose the fine-tune moved away from the base model's, as a
    constant to add to the enrolled model's output.

    Both models animate the enrollment audio ``(S,)`` in the subject's style (each with its own code);
    the difference of their mean displacements over it is the shift of the mean pose that fine-tuning
    on one recording session learned. Across sessions that shift carries the session (its lighting,
    its identity fit, the speaker's mood that day) as much as the person: on other sessions of the
    protocol persons, the enrolled model's static ratio improved from 0.879 to 0.80 with half of it
    taken back (docs/benchmarks/quality-enroll-anchor)."""
    means = []
    for ck in (base, enrolled):
        feat = get_featurizer(ck.featurizer)
        code = _style_of(ck, corpus, subject)
        windows, _ = audio_to_windows(np.asarray(audio, np.float32), feat, width=ck.model.config.audio.window)
        pred = generate(ck.model, windows, code if code.size else None, feat.silence, precision="fp32")
        means.append(pred.mean(axis=0))
    return (float(share) * (means[0] - means[1])).astype(np.float32)


def _subject_style_and_metrics(checkpoint: Path, corpus: Corpus, subject: str) -> tuple[list[float], dict]:
    """Style from the subject's longest clip; audio-driven lip / face error (mm) on its clips."""
    ck = load_checkpoint(checkpoint)
    infos = sorted(corpus.clips_of(subject), key=lambda c: -c.frames)
    model = ck.model
    code = _style_of(ck, corpus, subject)
    feat = get_featurizer(ck.featurizer)
    lips, face = ck.topology.regions["lips"], ck.topology.regions["face"]
    errs_l, errs_f = [], []
    for info in infos[:4]:
        clip = corpus.load(info.id)
        win = audio_windows(corpus_features(corpus, info.id, feat), clip.num_frames, feat.silence,
                            width=model.config.audio.window)
        pred = generate(model, win, code if code.size else None, feat.silence)
        d = np.linalg.norm(pred - clip.displacements, axis=-1)
        errs_l.append(d[:, lips].mean())
        errs_f.append(d[:, face].mean())
    return code.astype(float).round(6).tolist(), {"avd_l_mm_train_clips": float(np.mean(errs_l)),
                                                    "avd_f_mm_train_clips": float(np.mean(errs_f))}


def load_companion(checkpoint_dir: Path | str) -> Companion | None:
    """The companion of an enrolled checkpoint folder, loaded (None without one)."""
    folder = companion_dir(checkpoint_dir)
    if folder is None:
        return None
    ck = load_checkpoint(folder)
    return companion_of(ck, get_featurizer(ck.featurizer))


def animate(audio: np.ndarray, checkpoint_dir: Path | str, style_code, progress: Progress | None = None,
            transcript: str | None = None, chunk: int | None = None, precision: str = "auto",
            recognise: bool = False, models: str = "all"):
    """Speech ``(S,)`` 16 kHz -> :class:`~psfa.export.animation.Animation` at 25 fps in ``style_code``.

    Loads the checkpoint (and its companion, when enrolled with one) and calls :func:`animate_loaded`; a
    long-lived process (the worker) keeps the loaded models and featurizers and calls it itself. The
    companion knows the enrolled subject's style only, so another ``style_code`` (a mix, another
    subject's code) animates with the first model alone (``info["models"]`` 1), as does ``models``
    ``first`` (:data:`~psfa.inference.companion.MODEL_CHOICES`).
    """
    ck = load_checkpoint(checkpoint_dir)
    companion = for_style(load_companion(checkpoint_dir) if models != "first" else None, ck, style_code, models)
    return animate_loaded(audio, ck, get_featurizer(ck.featurizer), style_code, progress, transcript, chunk,
                          precision, recognise, companion=companion)


def animate_loaded(audio: np.ndarray, ck, feat, style_code, progress: Progress | None = None,
                   transcript: str | None = None, chunk: int | None = None, precision: str = "auto",
                   recognise: bool = False, aligner=None, companion: Companion | None = None):
    """:func:`animate` with a loaded checkpoint ``ck`` and its featurizer ``feat``.

    ``chunk`` (e.g. 20) decodes in causal chunks (streaming); the result equals the default.
    ``precision`` (``auto`` / ``fp32`` / ``bf16``): the audio encoder's arithmetic
    (:mod:`psfa.inference.precision`). With a ``transcript`` (what is said, in English), the lips are
    closed on every /p b m/ that forced alignment finds (:func:`close_bilabials`); with ``recognise`` and
    no transcript, pocketsphinx recognises the words first (English; 0.2-0.4 s per second of speech on
    the 2-core box). The animation's ``info["closures"]`` says how many and where the words came from.
    ``aligner``: what aligns the transcript, as :func:`~psfa.audio.alignment.align_phones` (the default)
    or an :class:`~psfa.audio.alignment.AlignerProcess`. ``companion``: the enrolled companion model
    (:mod:`psfa.inference.companion`), run in a second thread beside ``ck``; the animation is the mean of
    the two, closed on the /p b m/ after averaging, and ``info["models"]`` says how many animated it.
    """
    report = progress or (lambda stage, fraction: None)
    report("animate", 0.0)
    audio = np.asarray(audio, np.float32).reshape(-1)
    if audio.size < 16000 // 25:
        raise InputMediaError("the audio is shorter than one video frame (40 ms)", code="too-short")
    style = None
    if ck.model.decomposition.has_style:
        style = np.asarray(style_code, np.float32).reshape(-1)
        want = ck.model.config.decomposition.style_dim
        if style.size != want:
            raise UserError(f"style code has {style.size} values; the checkpoint needs {want}",
                            code="style-mismatch")
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="psfa-companion") as pool:
        second = pool.submit(companion_predict, companion, audio, transcript, chunk, precision) if companion else None
        windows, _ = audio_to_windows(audio, feat, transcript, width=ck.model.config.audio.window)
        report("animate", 0.2)
        disp = generate(ck.model, windows, style, feat.silence, chunk=chunk, precision=precision,
                        progress=(lambda s, f: report("animate", 0.2 + 0.7 * f)) if chunk else None)
        if second is not None:
            disp = average(disp, second.result())
    info: dict = {"models": 2 if companion is not None else 1}
    words = "transcript" if transcript and transcript.strip() else None
    if words is None and recognise:
        transcript, words = transcribe(audio).text, "recognised"
    if words and transcript:
        disp, info["closures"] = close_bilabials(disp, audio, transcript, ck, aligner=aligner)
        info["closures"]["words"] = words
    identity = ck.identity if ck.identity is not None else ck.topology.template
    anim = Animation(displacements=disp.astype(np.float32), identity=np.asarray(identity, np.float32),
                     triangles=ck.topology.triangles, fps=25.0, topology=ck.topology.name, audio=audio,
                     sample_rate=16000, info=info)
    report("animate", 1.0)
    return anim


def close_bilabials(disp: np.ndarray, audio: np.ndarray, transcript: str, ck,
                    spans: list[tuple[int, int]] | None = None, aligner=None) -> tuple[np.ndarray, dict]:
    """``disp (T, N, 3)`` with the lips closed on the /p b m/ of ``transcript`` aligned to ``audio (S,)``
    16 kHz (:mod:`psfa.inference.closures`), and a summary: segments found, the closure shape's source
    (``enrollment``: fitted on the enrollment's tracking and kept in the checkpoint; ``animation``: a
    model enrolled before that, so fitted on the predicted motion itself). ``spans``: the 25 fps frame
    spans of those /p b m/ when the caller has aligned this audio and transcript already; else
    ``aligner`` (default :func:`~psfa.audio.alignment.align_phones`) aligns them."""
    centre = ck.topology.centre_lip_pairs
    if spans is None:
        phones = (aligner or align_phones)(audio, transcript)
        spans = [p.frames(25.0, len(disp)) for p in bilabial_segments(phones)]
    summary: dict = {"segments": len(spans), "shape": "enrollment" if "closure" in ck.meta else "animation"}
    if not spans:
        log.info("transcript given, but forced alignment found no /p b m/ to close")
        return disp, summary
    try:
        shape = ClosureShape.from_dict(ck.meta["closure"]) if "closure" in ck.meta else self_shape(disp, centre)
    except ValueError as exc:  # an animation too short or too still to fit a shape on
        log.info("no closure shape (%s): lips left as predicted", exc)
        return disp, dict(summary, segments=0)
    return apply_closures(disp, spans, shape, centre), summary
