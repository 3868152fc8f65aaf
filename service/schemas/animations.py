"""Animation requests (JSON text variant; the audio variant is multipart)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, HttpUrl, model_validator

#: ``arkit``: ARKit-52 blendshape weights as JSON (format ``arkit``), a Live Link Face CSV (``arkit-csv``) and
#: a GLB with ARKit-named morph targets (``arkit-glb``).
OutputFormat = Literal["npz", "obj", "ply", "glb", "mp4", "arkit"]


class AnimationTextRequest(BaseModel):
    """Speak ``text`` with espeak-ng and animate it in a subject's style."""

    model_config = ConfigDict(extra="forbid")
    text: str = Field(min_length=1, max_length=5000)
    voice: str = Field(default="en-us", pattern=r"^[A-Za-z0-9_+-]{1,32}$")
    subject_id: str | None = Field(default=None, max_length=40)
    style_version_id: str | None = Field(default=None, max_length=40)
    outputs: list[OutputFormat] = Field(default_factory=lambda: list[OutputFormat](["npz"]), min_length=1, max_length=6)
    webhook: HttpUrl | None = None

    @model_validator(mode="after")
    def _one_style(self) -> AnimationTextRequest:
        if not self.subject_id and not self.style_version_id:
            raise ValueError("give subject_id or style_version_id")
        return self
