"""``python -m backend``: serve RGame with uvicorn on ``HOST``:``PORT`` (127.0.0.1:8000)."""

from __future__ import annotations

import os

import uvicorn

from backend.core.config import get_settings


def main() -> None:
    host = os.environ.get("HOST", "127.0.0.1")
    port = int(os.environ.get("PORT", "8000"))
    print(f"RGame on http://{host}:{port}/", flush=True)
    uvicorn.run(
        "backend.main:app",
        host=host,
        port=port,
        log_level="info",
        ws_per_message_deflate=get_settings().ws_deflate,
    )


if __name__ == "__main__":
    main()
