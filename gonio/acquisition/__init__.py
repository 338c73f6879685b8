"""Acquisition: the planner, a pure function from a rig and a scheme to a plan
(:mod:`~gonio.acquisition.planner`, :mod:`~gonio.acquisition.ordering`,
:mod:`~gonio.acquisition.planfile`); the engine, the only code that drives
devices (:mod:`~gonio.acquisition.engine`); and the run directory it writes and
the reducer reads (:mod:`~gonio.acquisition.rundir`)."""
