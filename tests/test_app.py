from pathlib import Path

from fastapi.testclient import TestClient
from service_client import settings_for

from backend.main import create_app


def test_health_and_spaces_on_a_fresh_database(tmp_path: Path):
    # A database that does not exist yet: the app migrates it at startup, and never touches
    # the developer's own var/rgame.db.
    url = f"sqlite:///{tmp_path / 'fresh.db'}"
    with TestClient(create_app(settings_for(url))) as c:
        assert c.get("/api/health").json()["status"] == "ok"
        spaces = c.get("/api/platforms/aibo").json()
        assert len(spaces["perception"]) == 24 and len(spaces["actuation"]) == 10
    assert (tmp_path / "fresh.db").exists()
