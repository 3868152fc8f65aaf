"""Animation requests (JSON text variant; the audio variant is multipart)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, HttpUrl, model_validator

#: ``arkit``: ARKit-52 blendshape weights as JSON (format ``arkit``), a Live Link Face CSV (``arkit-csv``) and
#: a GLB with ARKit-named morph targets (``arkit-glb``).
OutputFormat = Literal["npz", "obj", "ply", "glb", "mp4", "arkit"]

#: Lip closures on /p b m/: ``auto`` when the words are known (a transcript, or a text request's text),
#: ``recognise`` (uploaded audio without a transcript: pocketsphinx recognises the words first; English,
#: slower, so never on the API's fast path), ``off``.
Closures = Literal["auto", "recognise", "off"]

#: Which of the style's models animate (psfa.inference.companion.MODEL_CHOICES): ``all``, the mean of both
#: models of a two-model style (the default, the better animation), or ``first``, the first model alone
#: (about a quarter of the API's time on a 10 s clip on the 2-core box; docs/benchmarks/service.md).
Models = Literal["all", "first"]
MODELS_DESCRIPTION = ("`all`: the mean of the style's models (two for a `fast` enrollment; the better animation); "
                      "`first`: its first model alone, for latency-bound callers (about a quarter of the time; "
                      "the job's output `models` says how many ran)")


class AnimationTextRequest(BaseModel):
    """Speak ``text`` with espeak-ng and animate it in a subject's style."""

    model_config = ConfigDict(extra="forbid")
    text: str = Field(min_length=1, max_length=5000)
    voice: str = Field(default="en-us", pattern=r"^[A-Za-z0-9_+-]{1,32}$")
    subject_id: str | None = Field(default=None, max_length=40)
    style_version_id: str | None = Field(default=None, max_length=40)
    outputs: list[OutputFormat] = Field(default_factory=lambda: list[OutputFormat](["npz"]), min_length=1, max_length=6)
    webhook: HttpUrl | None = None
    closures: Closures = Field(default="auto", description="`auto`: close the lips on every /p b m/ of the text "
                               "(forced alignment of the synthesized speech to it; the job's output says how many); "
                               "`off`: as the audio encoder predicts them")
    models: Models = Field(default="all", description=MODELS_DESCRIPTION)

    @model_validator(mode="after")
    def _one_style(self) -> AnimationTextRequest:
        if not self.subject_id and not self.style_version_id:
            raise ValueError("give subject_id or style_version_id")
        return self
