"""HTTP and websocket API: REST routes (``routes/``), the session websocket (``ws``),
dependencies (``deps``), accounts (``accounts``); gathered in :mod:`backend.api.main`."""
