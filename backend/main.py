"""App factory. For now it serves the platforms' spaces and the learner kinds; the session
service (websockets, storage, accounts) builds on this."""

from __future__ import annotations

from fastapi import FastAPI

from backend import __version__
from backend.learners import kinds
from backend.sim.aibo_spaces import AIBO_ACTUATION, AIBO_PERCEPTION


def create_app() -> FastAPI:
    app = FastAPI(title="RGame", version=__version__)

    @app.get("/api/health")
    def health() -> dict[str, str]:
        return {"status": "ok", "version": __version__}

    @app.get("/api/platforms/aibo")
    def aibo_spaces() -> dict[str, object]:
        return {
            "perception": AIBO_PERCEPTION.describe(),
            "actuation": AIBO_ACTUATION.describe(),
        }

    @app.get("/api/learners")
    def learner_kinds() -> list[str]:
        return kinds()

    return app


app = create_app()
