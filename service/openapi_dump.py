"""``python -m service.openapi_dump openapi/openapi.json``: write the app's OpenAPI 3.1 document."""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

from psfa.settings import Settings


def generate() -> dict:
    """The OpenAPI document of an app built on throwaway embedded settings (deterministic)."""
    with tempfile.TemporaryDirectory() as d:
        from service.app import create_app

        app = create_app(Settings(data_dir=Path(d), bootstrap_dev_keys=False), migrate=False)
        spec = app.openapi()
        app.state.registry.dispose()
        return spec


def render(spec: dict) -> str:
    return json.dumps(spec, indent=2, sort_keys=True) + "\n"


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    out = Path(argv[0] if argv else "openapi/openapi.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(render(generate()))


if __name__ == "__main__":
    main()
