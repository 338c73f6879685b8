"""Hardware interfaces and the real back ends: stage axes, cameras, lights.

This package imports neither ``gonio`` nor ``simulator`` (../shared/DESIGN.md).
Its interfaces arrive with the hardware-interface issue; for now it holds
nothing but its place in the distribution.
"""

__all__: list[str] = []
