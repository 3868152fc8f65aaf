"""The animate job: speech (uploaded audio or espeak-ng text) -> animation in a style -> the requested
exports (npz / obj / ply / glb / arkit) and MP4, registered as artifacts together with the job's success.

``arkit`` gives three artifacts: the JSON weights (format ``arkit``), the Live Link Face CSV
(``arkit-csv``) and the GLB with ARKit-named morph targets (``arkit-glb``). A text job also stores the
synthesized speech (format ``speech``, a 16 kHz WAV): the audio its frames go with, for players (the
dashboard's viewer) and for clients that mux it themselves."""

from __future__ import annotations

import logging

from service.domain.keys import job_output_key, job_outputs_prefix
from service.domain.records import stored_artifact
from service.registry.ids import new_id
from service.registry.models import Artifact, StyleVersion
from service.uploads import content_type_for
from worker.runtime import JobCanceled, JobRun

log = logging.getLogger(__name__)

PREPARE = (0.0, 10.0)
INFER = (10.0, 40.0)
EXPORT = (40.0, 100.0)


def run_animate(run: JobRun) -> None:
    from psfa.audio.decode import load_audio
    from worker import inference as cached

    ctx, job = run.ctx, run.job
    assert job is not None
    inp = job.input
    work = run.work_dir()
    with run.stage("prepare", *PREPARE):
        with ctx.registry.session() as s:
            style = s.get(StyleVersion, inp["style_version_id"])
            audio_art = s.get(Artifact, inp["audio_artifact_id"]) if inp.get("source") == "audio" else None
        if style is None:
            raise JobCanceled(job.id)  # its subject was deleted
        checkpoint = ctx.checkpoint_dir(style.id, style.checkpoint_key)
        if inp.get("source") == "text":
            from worker.tts import synthesize

            audio = synthesize(inp["text"], voice=inp.get("voice", "en-us"))
        else:
            assert audio_art is not None
            local = work / ("input" + audio_art.filename[audio_art.filename.rfind("."):])
            ctx.storage.download_to(audio_art.storage_key, local)
            audio = load_audio(local)
    # what is said, when known: the lips close on its /p b m/ (psfa.pipeline.close_bilabials)
    closures = inp.get("closures") or "auto"
    transcript = inp.get("text") if inp.get("source") == "text" else inp.get("transcript")
    if closures == "off":
        transcript = None
    with run.stage("animate", *INFER):
        anim = cached.animate(ctx, audio, checkpoint, style.code, progress=run.progress, transcript=transcript,
                              recognise=closures == "recognise", models=inp.get("models") or "all")
    artifacts: list[Artifact] = []
    outputs = list(inp.get("outputs") or ["npz"])
    with run.stage("export", *EXPORT):
        # leftovers of a crashed attempt are never registered
        ctx.storage.delete_prefix(job_outputs_prefix(job.tenant_id, job.id))
        for i, fmt in enumerate(outputs):
            run.progress(fmt, i / len(outputs))
            artifacts.extend(_export(run, anim, fmt, work, i, len(outputs)))
        if inp.get("source") == "text":
            from psfa.export.wav import write_wav

            speech = write_wav(work / "speech.wav", audio, 16000)
            artifacts.append(_register(run, anim, "speech", speech, "-speech.wav"))
    output = {"frames": int(anim.num_frames), "fps": float(anim.fps), "duration_s": round(anim.duration, 3),
              "audio_seconds": round(len(audio) / 16000.0, 3), "style_version_id": style.id,
              "subject_id": style.subject_id, **anim.info,
              "artifacts": [{"id": a.id, "format": a.meta["format"], "url": f"/v1/artifacts/{a.id}",
                             "size": a.size, "content_type": a.content_type} for a in artifacts]}
    run.succeed(output, artifacts)


#: Artifact format of each file of the ``arkit`` output, by suffix.
ARKIT_ARTIFACTS = {".json": "arkit", ".csv": "arkit-csv", ".glb": "arkit-glb"}


def _export(run: JobRun, anim, fmt: str, work, index: int, total: int) -> list[Artifact]:
    from psfa.export import FORMATS, write

    if fmt == "arkit":
        from psfa.export.arkit import ArkitConfig

        paths = write(anim, "arkit", work / "animation-arkit.json", config=ArkitConfig(audio=False))
        return [_register(run, anim, ARKIT_ARTIFACTS[p.suffix], p, f"-arkit{p.suffix}") for p in paths]
    if fmt == "mp4":
        from psfa.render import render_mp4

        path = work / "animation.mp4"
        render_mp4(anim, path, mode="shaded", size=512,
                   progress=lambda _s, f: run.progress("mp4", (index + f) / total))
    else:
        path = work / f"animation{FORMATS[fmt]}"
        path = write(anim, fmt, path)[0]
    return [_register(run, anim, fmt, path, f"{'-' + fmt if fmt in ('obj', 'ply') else ''}{path.suffix}")]


def _register(run: JobRun, anim, fmt: str, path, name_suffix: str) -> Artifact:
    """Store one output file under the job's outputs and describe it as an artifact of the job (format
    ``fmt``)."""
    ctx, job = run.ctx, run.job
    assert job is not None
    art_id = new_id("art")
    ext = path.suffix
    key = job_output_key(job.tenant_id, job.id, art_id, ext)
    stored = ctx.storage.put_file(key, path)
    return stored_artifact(art_id, job.tenant_id, stored, kind=fmt, filename=f"animation-{job.id}{name_suffix}",
                           content_type="video/mp4" if fmt == "mp4" else content_type_for(ext), job_id=job.id,
                           meta={"format": fmt, "frames": int(anim.num_frames)})
