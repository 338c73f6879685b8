"""Data files shipped with gonio (example materials)."""
