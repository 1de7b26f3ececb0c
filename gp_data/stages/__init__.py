"""The per-garment pipeline: ingest -> remesh -> lift -> pack -> layout check -> particles (plus captions)."""
