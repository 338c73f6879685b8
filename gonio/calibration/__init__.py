"""Calibration, the procedures that measure a rig and write its calibration
documents (:mod:`gonio.rigs.caldocs`): the camera's intrinsics, the stage's
zeros and the sample's pose, the light's place (:mod:`~gonio.calibration.camera`,
:mod:`~gonio.calibration.pose`, :mod:`~gonio.calibration.light`, on board views
from :mod:`~gonio.calibration.boards`), the radiometry and the white reference
(:mod:`~gonio.calibration.radiometric`, :mod:`~gonio.calibration.white`).
Every geometric estimate keeps its nominal value unless significant
(:mod:`~gonio.calibration.nominal`); every calibration keeps its frames and
scene beside its file by one rule (:mod:`~gonio.calibration.sidefiles`)."""
