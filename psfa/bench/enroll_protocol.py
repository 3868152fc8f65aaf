"""Quality as a user meets it: the enroll job on one video, animation of another, next to a still face.

For every base model given (today's shipped one and a candidate, say) and every person of the
protocol (``psfa/bench/data/enroll_protocol.json``: same-session, cross-session, cross-take and
non-English persons, none of them in a shipped corpus), this runs exactly what the service runs:
``psfa.pipeline.enroll`` with the ``fast`` preset on the training video (fine-tuning the base
with the service's auxiliary corpora, and the companion base beside it when the preset says so), then
the validation clip's audio through the enrolled model in the person's own style (the mean of the two
models with a companion, as the service animates: :mod:`psfa.inference.companion`), and scores it
against the tracking of the validation clip:

- AVD-L / AVD-F and their ratio to a static neutral face (all-zero displacements);
- inner-lip gap correlation (and the best within +-5 frames, for the clip's own audio/video offset),
  amplitude ratio (std of the predicted gap / std of the tracked gap);
- bilabial closure recall and false closures (/p b m/ from forced alignment of the transcript);
- own-style gain: AVD-L with the other persons' enrolled models and styles over the own one, minus 1;
- the same audio with white noise at ``noise_snr_db`` (AVD-L change against clean).
- real noise and other languages (``conditions``, with ``conditions_audio``): the DreamTalk noise set
  against the clean sentence's animation, and the mouth's movement on German, Spanish, French, Japanese
  and Chinese clips against the person's tracking (:mod:`psfa.bench.speech_conditions`: these clips have
  no video, so no truth);
- the in-sample fit (``fit``): the enrolled model on its own training video, scored the same way (its
  offset estimated by the same reference model as the validation clips'), which tells a fine-tune that
  cannot fit its data from one that fits it and does not carry it to another clip.

``transcript_closures`` scores what a caller who sends the transcript gets (``psfa.pipeline.close_bilabials``:
the lips closed on the aligned /p b m/). The clips come without a human transcript, so the transcript is
pocketsphinx's recognition of the clip, the same text that places the scored /p b m/ segments: closure
recall is then close to 1 by construction, and the figures that say whether it helps are the static
ratio, the false closures and the closure gap error.

Every base runs the same persons with the same code in one process, so figures compare as ratios; runs
merged with ``--merge`` compare too, since the protocol is deterministic (the same run reproduces its
figures to the last digit).
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from psfa.audio.alignment import align_phones, bilabial_segments
from psfa.audio.augment import add_noise
from psfa.audio.features import get_featurizer
from psfa.bench import metrics as M
from psfa.bench import plots
from psfa.bench import speech_conditions as SC
from psfa.bench.real import Source, concat_recordings, load_source
from psfa.errors import UserError
from psfa.export.animation import Animation
from psfa.inference.companion import companion_dir
from psfa.inference.generate import audio_to_windows, generate
from psfa.inference.offset import correct_offset
from psfa.pipeline import close_bilabials, closure_shape, default_base_model, enroll
from psfa.progress import Progress
from psfa.render import render_mp4
from psfa.settings import get_settings
from psfa.tracking.recording import Recording
from psfa.training.checkpoint import load_checkpoint

log = logging.getLogger(__name__)

PROTOCOL = Path(__file__).with_name("data") / "enroll_protocol.json"


@dataclass(frozen=True)
class ProtocolPerson:
    name: str
    train: tuple[Source, ...]
    val: tuple[Source, ...]
    kind: str
    note: str = ""
    language: str = "en"

    @property
    def subject_id(self) -> str:
        return "".join(c if c.isalnum() else "_" for c in self.name).strip("_").lower()


@dataclass(frozen=True)
class EnrollProtocolConfig:
    noise_snr_db: float = 10.0
    render_seconds: float = 8.0
    render_size: int = 256
    threads: int | None = None
    reuse_enrolled: bool = False
    """Score the enrolled models an earlier run left in the work folder instead of enrolling again."""
    offset_reference: str | None = "shipped"
    """Model that estimates the validation clips' own A/V offsets: ``shipped`` (the shipped base), a
    checkpoint folder, or None (no correction)."""
    preset: str = "fast"
    """The enroll job's preset (``fast`` in the service; ``tiny`` in tests)."""
    overrides: tuple[tuple[str, object], ...] = ()
    """Preset fields changed for a schedule study (e.g. ``(("max_steps", 500),)``); none = the service."""
    transcript_closures: bool = False
    """Animate with the validation clip's transcript (lips closed on its /p b m/; see the module docstring)."""
    ensembles: tuple[tuple[str, tuple[str, ...]], ...] = ()
    """Output ensembles scored beside the bases, as (name, member bases of this run): the person's
    enrolled models on those bases animate the same audio and their displacements are averaged."""
    conditions_audio: str | None = None
    """The shared audio folder whose noise set and non-English clips are scored (``conditions``); None: not."""


def load_protocol(data_dir: Path, names: list[str] | None = None, path: Path = PROTOCOL
                  ) -> tuple[list[ProtocolPerson], list[str]]:
    """The protocol's persons whose videos exist under ``data_dir``; notes for those skipped."""
    spec = json.loads(Path(path).read_text())
    persons, notes = [], []
    for p in spec["persons"]:
        if names and p["name"] not in names:
            continue
        train = tuple(Source.parse(str(Path(data_dir) / t)) for t in p["train"])
        val = tuple(Source.parse(str(Path(data_dir) / v)) for v in p["val"])
        missing = [s.path.name for s in train + val if not s.path.is_file()]
        if missing:
            notes.append(f"{p['name']}: skipped, {', '.join(missing)} not found under {data_dir}")
            continue
        persons.append(ProtocolPerson(p["name"], train, val, p["kind"], p.get("note", ""), p.get("language", "en")))
    if names:
        unknown = sorted(set(names) - {p["name"] for p in spec["persons"]})
        if unknown:
            raise UserError(f"no such protocol person: {', '.join(unknown)}")
    return persons, notes


@dataclass
class _Validation:
    rec: Recording
    audio: np.ndarray
    """The clip's audio with its own A/V offset corrected (when the estimate is trusted)."""
    offset: dict
    spans: list[tuple[int, int]]
    gt_gap: np.ndarray
    keep: np.ndarray


def _scored_clip(rec: Recording, topology, reference) -> _Validation:
    """One clip to score, with bilabial spans; its own A/V offset is estimated with ``reference`` (one
    model for every base, so all bases hear the same audio) and corrected when trusted, as the enroll
    job does for its training clip; the spans are aligned on the corrected audio (video time)."""
    fixed, est = correct_offset(rec, reference) if reference is not None else (rec, None)
    phones = align_phones(fixed.audio, rec.transcript) if rec.transcript else []
    spans = [p.frames(rec.fps, rec.num_frames) for p in bilabial_segments(phones)]
    return _Validation(rec, np.asarray(fixed.audio, np.float32), est.to_dict() if est else {}, spans,
                       M.lip_gap(rec.displacements, rec.identity, topology), rec.confidence > 0)


def _validation(person: ProtocolPerson, cache: Path, topology, reference) -> list[_Validation]:
    """The person's validation clips (another session or take)."""
    return [_scored_clip(load_source(src, cache), topology, reference) for src in person.val]


def _training_fit(person: ProtocolPerson, cache: Path, topology, reference) -> _Validation:
    """The person's own enrollment video, scored like a validation clip (the in-sample fit)."""
    return _scored_clip(concat_recordings([load_source(s, cache) for s in person.train]), topology, reference)


@dataclass(frozen=True)
class _Member:
    """One enrolled model of a person: checkpoint, its featurizer and the person's style code."""

    ck: Any
    feat: Any
    style: np.ndarray


#: what animates a person: one enrolled model, or several whose displacements are averaged
_Enrolled = tuple[_Member, ...]


def _predict_one(m: _Member, audio: np.ndarray, frames: int) -> np.ndarray:
    windows, t = audio_to_windows(audio, m.feat, width=m.ck.model.config.audio.window)
    t = min(t, frames)
    pred = generate(m.ck.model, windows[:t], m.style, m.feat.silence, precision="fp32")
    if len(pred) < frames:  # audio a frame shorter than the video: hold the last pose
        pred = np.concatenate([pred, np.repeat(pred[-1:], frames - len(pred), 0)])
    return pred


def _predict(members: _Enrolled, audio: np.ndarray, frames: int) -> np.ndarray:
    """Displacements ``(frames, N, 3)``: the mean over the members' predictions."""
    return np.mean([_predict_one(m, audio, frames) for m in members], axis=0)


#: the enroll job's metrics the protocol keeps per person
_ENROLL_INFO = ("steps", "steps_planned", "train_seconds", "windows_per_second", "subject_seconds", "budget_met",
                "av_offset", "pose_anchor", "weight_share", "soup", "companion")


def _enroll(person: ProtocolPerson, base: Path, work: Path, cache: Path, cfg: EnrollProtocolConfig):
    """The person enrolled on ``base`` as the enroll job does (or the model of an earlier run with
    ``reuse_enrolled``): ``[(checkpoint, style code), ...]`` -- the model, and its companion when the
    preset fine-tuned one (:mod:`psfa.inference.companion`) -- and the enroll figures."""
    done = work / "model" / "style.json"
    if cfg.reuse_enrolled and done.is_file():  # rescoring: the enrolled model of an earlier run
        meta = json.loads((work / "model" / "meta.json").read_text())
        info = {k: meta.get("metrics", {}).get(k) for k in _ENROLL_INFO}
        info["reused"] = True
        ck = load_checkpoint(work / "model")
        if "closure" not in ck.meta:  # enrolled before closure shapes were kept: what enroll keeps now
            shape = closure_shape(concat_recordings([load_source(s, cache) for s in person.train]))
            if shape is not None:
                ck.meta["closure"] = shape.to_dict()
        return _with_companion(ck, json.loads(done.read_text())["style_code"]), info
    rec = concat_recordings([load_source(s, cache) for s in person.train])
    t0 = time.perf_counter()
    res = enroll(rec, work, preset=cfg.preset, base_model=base, aux_corpora=tuple(get_settings().aux_corpora),
                 subject_id=person.subject_id, threads=cfg.threads, overrides=dict(cfg.overrides))
    info = {k: res.metrics.get(k) for k in _ENROLL_INFO}
    info["enroll_seconds"] = round(time.perf_counter() - t0, 1)
    return _with_companion(load_checkpoint(res.checkpoint_dir), res.style_code), info


def _with_companion(ck, style) -> list[tuple[Any, np.ndarray]]:
    models = [(ck, np.asarray(style, np.float32))]
    folder = companion_dir(ck.path)
    if folder is not None:
        other = load_checkpoint(folder)
        models.append((other, np.asarray(other.meta["style_code"], np.float32)))
    return models


def _score_all(members: _Enrolled, vals: list[_Validation], topology, noise: float | None, rng,
               raw: bool = False, breakdown: bool = False, closures: bool = False) -> tuple[dict, list]:
    """Pooled scores of one enrolled model (or ensemble) over the validation clips (and the
    predictions); ``raw``: the clips' audio as recorded, without their offset correction; ``breakdown``: with
    :func:`~psfa.bench.metrics.error_breakdown` (pooled) under ``"breakdown"``; ``closures``: animated
    with the clip's transcript (:func:`psfa.pipeline.close_bilabials`)."""
    per, preds = [], []
    for v in vals:
        audio = v.rec.audio if raw else v.audio
        audio = audio if noise is None else add_noise(audio, noise, rng, "white")
        pred = _predict(members, audio, v.rec.num_frames)
        if closures and v.rec.transcript:  # the clean audio's /p b m/ are aligned once, in _validation
            spans = v.spans if noise is None and not raw else None
            pred = close_bilabials(pred, audio, v.rec.transcript, members[0].ck, spans)[0]
        preds.append(pred)
        per.append((M.motion_scores(pred, v.rec.displacements, v.rec.identity, topology, v.keep),
                    M.error_breakdown(pred, v.rec.displacements, topology, v.keep) if breakdown else {}))
    frames = sum(s.frames for s, _ in per)
    pooled: dict[str, Any] = {k: float(sum(getattr(s, k) * s.frames for s, _ in per) / max(frames, 1))
                              for k in ("avd_l", "avd_f", "static_l", "static_f", "gap_corr", "gap_corr_best",
                                        "amp_ratio")}
    if breakdown:
        pooled["breakdown"] = {k: float(sum(b[k] * s.frames for s, b in per) / max(frames, 1))
                               for k in (per[0][1] if per else {})}
    pooled["ratio_l"] = pooled["avd_l"] / max(pooled["static_l"], 1e-9)
    pooled["ratio_f"] = pooled["avd_f"] / max(pooled["static_f"], 1e-9)
    pooled["best_lag"] = per[0][0].best_lag if per else 0
    pooled["frames"] = frames
    return pooled, preds


def _offset_reference(cfg: EnrollProtocolConfig):
    if cfg.offset_reference is None:
        return None
    path = default_base_model() if cfg.offset_reference == "shipped" else Path(cfg.offset_reference)
    return load_checkpoint(path)


def run_enroll_protocol(bases: dict[str, Path], persons: list[ProtocolPerson], work_dir: Path, out_dir: Path,
                        cfg: EnrollProtocolConfig = EnrollProtocolConfig(), progress: Progress | None = None) -> dict:
    """Enroll every person on every base, score (see the module docstring); returns the results dict."""
    report = progress or (lambda stage, fraction: None)
    cache = Path(work_dir) / "recordings"
    out_dir.mkdir(parents=True, exist_ok=True)
    names = {k: str(v) for k, v in bases.items()}  # every base, then every ensemble of them
    for ename, members in cfg.ensembles:  # checked before any enrollment, not after an hour of it
        unknown = [m for m in members if m not in bases]
        if unknown or ename in names:
            raise UserError(f"ensemble {ename!r}: its name is a base's, or a member is not a base of this run: "
                            f"{', '.join(unknown) or ename}")
        names[ename] = "+".join(members)
    results: dict = {"config": asdict(cfg), "bases": names, "persons": [], "by_base": {}}
    topology = None
    reference = _offset_reference(cfg)
    vals: dict[str, list[_Validation]] = {}
    fits: dict[str, _Validation] = {}
    enrolled: dict[str, dict[str, tuple[_Enrolled, dict]]] = {}
    feats: dict[str, Any] = {}  # one featurizer per name, loaded once (the recogniser's is an ONNX session)
    total = len(bases) * len(persons)
    step = 0
    for bname, base in bases.items():
        enrolled[bname] = {}
        for person in persons:
            report(f"{bname}: enroll {person.name}", step / max(total, 1))
            step += 1
            models, info = _enroll(person, base, Path(work_dir) / bname / person.subject_id, cache, cfg)
            topology = topology or models[0][0].topology
            if person.subject_id not in vals:
                vals[person.subject_id] = _validation(person, cache, topology, reference)
                fits[person.subject_id] = _training_fit(person, cache, topology, reference)
            for ck, _ in models:
                if ck.featurizer not in feats:
                    feats[ck.featurizer] = get_featurizer(ck.featurizer)
            enrolled[bname][person.subject_id] = (tuple(_Member(ck, feats[ck.featurizer], style) for ck, style in models),
                                                  info)
    for ename, members in cfg.ensembles:
        enrolled[ename] = {s: (sum((enrolled[m][s][0] for m in members), ()),
                               _ensemble_info([enrolled[m][s][1] for m in members], members))
                           for s in enrolled[members[0]]}
    rng = np.random.default_rng(0)
    assert topology is not None  # set by the first enrolment
    clips = SC.load_clips(Path(cfg.conditions_audio)) if cfg.conditions_audio else None
    if cfg.conditions_audio and clips is None:
        raise UserError(f"the noise set and language clips are not all under {cfg.conditions_audio}")
    for person in persons:
        v = vals[person.subject_id]
        entry: dict[str, Any] = {"name": person.name, "subject": person.subject_id, "kind": person.kind, "note": person.note,
                 "language": person.language, "train": [s.label for s in person.train],
                 "val": [s.label for s in person.val], "val_seconds": round(sum(x.rec.seconds for x in v), 2),
                 "bilabial_segments": sum(len(x.spans) for x in v), "val_offset": [x.offset for x in v],
                 "bases": {}}
        curves = {}
        for bname in names:
            model, info = enrolled[bname][person.subject_id]
            tc = cfg.transcript_closures
            clean, preds = _score_all(model, v, topology, None, rng, breakdown=True, closures=tc)
            raw, _ = _score_all(model, v, topology, None, rng, raw=True, closures=tc)
            noisy, _ = _score_all(model, v, topology, cfg.noise_snr_db, rng, closures=tc)
            fit, _ = _score_all(model, [fits[person.subject_id]], topology, None, rng, closures=tc)
            thr = M.closure_threshold([x.gt_gap for x in v], [x.spans for x in v])
            closure = M.closure_metrics([M.lip_gap(p, x.rec.identity, topology) for p, x in zip(preds, v)],
                                        [x.gt_gap for x in v], [x.spans for x in v], thr.threshold_mm)
            others = {}
            for q, (model_q, _) in enrolled[bname].items():
                if q != person.subject_id:
                    others[q] = _score_all(model_q, v, topology, None, rng, closures=tc)[0]["avd_l"]
            other_mean = float(np.mean(list(others.values()))) if others else float("nan")
            entry["bases"][bname] = {
                "enroll": info, "featurizer": "+".join(m.ck.featurizer for m in model),
                "clean": clean, "raw": raw, "noisy": noisy, "fit": fit,
                "noisy_avd_l_change": noisy["avd_l"] / max(clean["avd_l"], 1e-9) - 1.0,
                "closure": closure.to_dict(), "closure_threshold": thr.to_dict(),
                "other_styles_avd_l": others, "own_style_gain": other_mean / max(clean["avd_l"], 1e-9) - 1.0,
            }
            if clips is not None:
                entry["bases"][bname]["conditions"] = _conditions(model, clips, v, topology, thr.threshold_mm)
            curves[bname] = preds[0]
            log.info("%s on %s: AVD-L %.3f (%.2fx static), gap corr %.2f, amp %.2f, own-style gain %.1f%%",
                     person.name, bname, clean["avd_l"], clean["ratio_l"], clean["gap_corr"], clean["amp_ratio"],
                     100 * entry["bases"][bname]["own_style_gain"])
        entry["files"] = _plots(person, v[0], curves, topology, out_dir, cfg)
        results["persons"].append(entry)
    for bname in names:
        rows = [p["bases"][bname] for p in results["persons"]]
        results["by_base"][bname] = {
            k: float(np.mean([r["clean"][k] for r in rows])) for k in ("ratio_l", "gap_corr", "gap_corr_best", "amp_ratio")}
        results["by_base"][bname]["own_style_gain"] = float(np.mean([r["own_style_gain"] for r in rows]))
        results["by_base"][bname]["closure_recall"] = finite_mean([r["closure"]["recall"] for r in rows])
        results["by_base"][bname]["false_closures"] = finite_mean([r["closure"]["false_closure_rate"] for r in rows])
        results["by_base"][bname]["closure_gap_mm"] = finite_mean([r["closure"]["gap_error_mm"] for r in rows])
        results["by_base"][bname]["noisy_avd_l_change"] = float(np.mean([r["noisy_avd_l_change"] for r in rows]))
        results["by_base"][bname]["fit"] = {k: float(np.mean([r["fit"][k] for r in rows]))
                                             for k in ("ratio_l", "gap_corr", "amp_ratio")}
        if clips is not None:
            results["by_base"][bname]["conditions"] = {
                part: mean_over_persons([r["conditions"][part] for r in rows]) for part in ("noise", "languages")}
        results["by_base"][bname]["breakdown"] = {
            k: float(np.mean([r["clean"]["breakdown"][k] for r in rows])) for k in rows[0]["clean"]["breakdown"]}
    return results


def _conditions(members: _Enrolled, clips: SC.ConditionClips, vals: list[_Validation], topology,
                threshold_mm: float) -> dict:
    """The person's model(s) on the noise set and the language clips (:mod:`psfa.bench.speech_conditions`)."""
    identity = vals[0].rec.identity

    def predict(audio: np.ndarray, frames: int) -> np.ndarray:
        return _predict(members, audio, frames)

    return {"noise": SC.score_noise(predict, clips, identity, topology),
            "languages": SC.score_languages(predict, clips, identity, topology,
                                            [x.gt_gap[x.keep[: len(x.gt_gap)]] for x in vals], threshold_mm)}


def mean_over_persons(per_person: list[dict]) -> dict:
    """``{label: {figure: mean}}`` over the persons' ``{label: {figure: value}}`` dicts (:func:`finite_mean`)."""
    first = per_person[0] if per_person else {}
    return {label: {key: finite_mean([p[label][key] for p in per_person]) for key in first[label]} for label in first}


def _ensemble_info(infos: list[dict], members: tuple[str, ...]) -> dict:
    """The enroll figures of an ensemble: the first member's, with the training time summed."""
    out = dict(infos[0], members=list(members))
    secs = [i.get("train_seconds") for i in infos]
    out["train_seconds"] = sum(secs) if all(x is not None for x in secs) else None
    return out


def finite_mean(values) -> float:
    """Mean of the finite values (None and NaN are persons without the figure); NaN when none is."""
    kept = [float(v) for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(kept)) if kept else float("nan")


def _plots(person: ProtocolPerson, val: _Validation, curves: dict[str, np.ndarray], topology, out_dir: Path,
           cfg: EnrollProtocolConfig) -> dict:
    files = {}
    n = min(len(val.gt_gap), int(15 * 25))
    gaps = {b: M.lip_gap(p, val.rec.identity, topology)[:n].tolist() for b, p in curves.items()}
    files["lip_gap"] = plots.lip_gap_curves(val.gt_gap[:n].tolist(), gaps, [s for s in val.spans if s[0] < n],
                                            out_dir / f"enroll_{person.subject_id}_lip_gap.png",
                                            f"{person.name}: inner-lip gap, validation ({person.kind})").name
    last = list(curves)[-1]
    try:
        k = min(len(curves[last]), int(cfg.render_seconds * 25))
        rec = val.rec
        anim = Animation(displacements=curves[last][:k].astype(np.float32), identity=rec.identity,
                         triangles=topology.triangles, fps=25.0, topology=topology.name,
                         audio=rec.audio[: int(k * rec.sample_rate / rec.fps)], sample_rate=rec.sample_rate)
        path = out_dir / f"enroll_{person.subject_id}_{last}_side_by_side.mp4"
        render_mp4(anim, path, mode="side_by_side", size=cfg.render_size, ground_truth=rec.displacements[:k])
        files["video"] = path.name
    except Exception as exc:  # noqa: BLE001 - rendering needs EGL; the numbers do not
        log.warning("side-by-side video not rendered: %s", exc)
    return files
