import stat
from pathlib import Path

import pytest

from backend.core import config


def test_default_secret_is_made_once_and_kept(monkeypatch: pytest.MonkeyPatch, tmp_path: Path):
    path = tmp_path / "var" / "secret_key"
    monkeypatch.setattr(config, "LOCAL_SECRET_PATH", path)
    monkeypatch.delenv("SECRET_KEY", raising=False)
    monkeypatch.delenv("RGAME_SECRET_KEY", raising=False)
    first = config.Settings().secret_key.get_secret_value()
    second = config.Settings().secret_key.get_secret_value()  # as after a restart
    assert first == second and len(first) >= 32
    assert path.read_text() == first
    assert stat.S_IMODE(path.stat().st_mode) == 0o600


def test_secret_from_the_environment_wins(monkeypatch: pytest.MonkeyPatch, tmp_path: Path):
    path = tmp_path / "secret_key"
    monkeypatch.setattr(config, "LOCAL_SECRET_PATH", path)
    monkeypatch.setenv("SECRET_KEY", "from-the-environment-0123456789")
    assert config.Settings().secret_key.get_secret_value() == "from-the-environment-0123456789"
    assert not path.exists()
