"""Cadence service: the ways in — FastAPI app, storage, background jobs and the command line."""
