"""Simulated back ends of the ``drivers`` interfaces (a rig on a virtual clock).

Imports ``drivers`` and gonio's physics only, never gonio's application layer
(../shared/DESIGN.md). Its back ends arrive with the simulated-rig issue.
"""

__all__: list[str] = []
