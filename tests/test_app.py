from fastapi.testclient import TestClient

from backend.main import create_app


def test_health_and_spaces():
    with TestClient(create_app()) as c:
        assert c.get("/api/health").json()["status"] == "ok"
        spaces = c.get("/api/platforms/aibo").json()
        assert len(spaces["perception"]) == 24 and len(spaces["actuation"]) == 10
