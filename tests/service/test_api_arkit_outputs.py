"""``arkit`` is an accepted output of ``POST /v1/animations`` (JSON text and multipart audio)."""

from __future__ import annotations

from service.registry.models import StyleVersion, Subject


def _ready_subject(api, tenant: str = "ten_a") -> str:
    with api.app.state.registry.session() as s:
        s.add(Subject(id=f"sub_ark_{tenant}", tenant_id=tenant, name="r", status="ready",
                      current_style_version_id=f"sty_ark_{tenant}"))
        s.flush()
        s.add(StyleVersion(id=f"sty_ark_{tenant}", tenant_id=tenant, subject_id=f"sub_ark_{tenant}", version=1,
                           code=[0.0] * 8, checkpoint_key="nowhere"))
    return f"sub_ark_{tenant}"


def test_arkit_output_is_accepted(api, media) -> None:
    sub = _ready_subject(api)
    r = api.client.post("/v1/animations", headers=api.h(),
                        json={"text": "hi", "subject_id": sub, "outputs": ["npz", "obj", "ply", "glb", "mp4", "arkit"]})
    assert r.status_code == 202, r.text
    assert r.json()["input"]["outputs"][-1] == "arkit"
    with open(media["wav"], "rb") as f:
        r = api.client.post("/v1/animations", headers=api.h(), data={"subject_id": sub, "outputs": "arkit,npz"},
                            files={"audio": ("a.wav", f)})
    assert r.status_code == 202, r.text
    assert r.json()["input"]["outputs"] == ["arkit", "npz"]
    bad = api.client.post("/v1/animations", headers=api.h(), json={"text": "hi", "subject_id": sub,
                                                                  "outputs": ["arkit-csv"]})
    assert bad.status_code == 422
