"""The physics, pure vectorised numpy: local-frame geometry and the
Rusinkiewicz half/difference transform (:mod:`~gonio.physics.geometry`),
BRDF models and material files (:mod:`~gonio.physics.brdf`), and binned BRDF
tables with their file formats (:mod:`~gonio.physics.table`). Knows nothing of
rigs, devices or the application."""
