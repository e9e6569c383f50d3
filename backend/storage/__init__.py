"""Persistence: the schema (``models``), the batched per-tick sample writer (``writer``)."""
