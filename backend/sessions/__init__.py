"""Live play sessions: a Dogged Learning loop ticked at 30 Hz by an asyncio task
(:mod:`backend.sessions.live`) and the registry that owns them
(:mod:`backend.sessions.registry`)."""
