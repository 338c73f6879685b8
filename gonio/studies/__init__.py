"""Studies built on every stage below: the main job on the simulated rig
(:mod:`~gonio.studies.demo`), what accuracy costs in time
(:mod:`~gonio.studies.tradeoff`), and the metrics of a table against a
material or another table (:mod:`~gonio.studies.compare`)."""
