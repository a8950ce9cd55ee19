"""The API's OpenAPI document, as served at ``/openapi.json``, written to ``docs/openapi.json``.

    python -m service.openapi [--out docs/openapi.json]

Building the document needs no Redis: the app's lifespan, which connects, does not run.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from service.app import create_app
from service.settings import ServiceSettings

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "docs" / "openapi.json"


def document() -> dict[str, Any]:
    """The OpenAPI document of the app with default settings."""
    # The URL is never connected to; create_app only checks that one is set.
    return create_app(ServiceSettings(redis_url="redis://127.0.0.1:0/0")).openapi()


def render() -> str:
    """The document as committed: sorted keys, two-space indent, a final newline."""
    return json.dumps(document(), indent=2, sort_keys=True, ensure_ascii=False) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m service.openapi")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(render())
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
