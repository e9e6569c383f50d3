"""Service-wide plumbing with no game logic: settings, database engine, security."""
