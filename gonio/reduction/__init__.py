"""Reduction, pure array code: raw frames to linear rates and the HDR merge of
a bracket (:mod:`~gonio.reduction.hdr`), then radiance to BRDF through the
radiometric calibration and the rig's kinematics, binned into a table with a
standard error per bin (:mod:`~gonio.reduction.reducer`)."""
