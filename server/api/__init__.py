"""Routers by resource: health, presets, runs (REST + export), compare, the run websocket."""
