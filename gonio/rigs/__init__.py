"""Rigs as the application sees them: rig files (:mod:`~gonio.rigs.rigfile`,
loaded once per command and passed down), their kinematics
(:mod:`~gonio.rigs.kinematics`), opening one through the back-end entry points
(:mod:`~gonio.rigs.rig`), scenes and calibration boards, and the calibration
documents that record a rig's measured truth (:mod:`~gonio.rigs.caldocs`)."""
