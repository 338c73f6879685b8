"""The settings of an adaptive acquisition (``gonio acquire --adaptive``; decisions 0036, 0037): as given
(:class:`AdaptiveOptions`, each checked), the pilot round they plan (:func:`pilot_options`), and as adaptive.json
keeps them (:func:`stored_options`, each checked again on reading: the file may have been edited).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from gonio.acquisition.planner import PlanOptions
from gonio.base.errors import InputError
from gonio.rigs.kinematics import Sphere
from gonio.rigs.rigfile import RigFile
from gonio.studies.fit import parse_model


@dataclass(frozen=True)
class AdaptiveOptions:
    """The settings of an adaptive acquisition (the module docstring of :mod:`gonio.studies.adaptiverun`)."""

    target_error: float
    budget_s: float | None = None  # rig seconds; None: no budget (the target or min_gain stops it)
    min_gain: float = 0.05  # a round must lower the predicted error by at least this fraction
    growth: float = 2.0
    model: str | None = None  # a family (gonio fit's names); None: the best of gonio fit --compare on the pilot
    snr: float = 20.0
    pilot_stride: tuple | None = None  # merl-grid stride of the pilot; None: pilot_options' default

    def __post_init__(self):
        if not (isinstance(self.target_error, int | float) and math.isfinite(self.target_error)
                and self.target_error >= 0):
            raise InputError("--target-error", f"expected a log error >= 0, got {self.target_error!r}")
        if self.budget_s is not None and not (math.isfinite(self.budget_s) and self.budget_s > 0):
            raise InputError("--budget", f"expected rig seconds > 0, got {self.budget_s!r}")
        if not (math.isfinite(self.min_gain) and 0 <= self.min_gain < 1):
            raise InputError("--min-gain", f"expected a fraction in [0, 1), got {self.min_gain!r}")
        if not (math.isfinite(self.growth) and self.growth > 1):
            raise InputError("growth", f"expected a factor > 1, got {self.growth!r}")
        if self.model is not None:
            parse_model(self.model)


def pilot_options(rig: RigFile, opt: AdaptiveOptions) -> PlanOptions:
    """The pilot: a coarse merl-grid (gonio4: every 30th bin per axis, 21 poses; the sphere: every 30th θd
    slice), on the generic prior — seconds of rig time, enough to fit a model to."""
    sphere = isinstance(rig.model, Sphere)
    stride = tuple(opt.pilot_stride) if opt.pilot_stride else ((1, 30, 1) if sphere else (30, 30, 60))
    return PlanOptions("merl-grid", stride=stride, snr=opt.snr)


def is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


#: each stored setting: (what it must be, its check)
_SETTINGS = {
    "target_error": ("a log error >= 0", lambda v: is_number(v) and v >= 0),
    "budget_s": ("rig seconds > 0, or null (no budget)", lambda v: v is None or (is_number(v) and v > 0)),
    "min_gain": ("a fraction in [0, 1)", lambda v: is_number(v) and 0 <= v < 1),
    "growth": ("a factor > 1", lambda v: is_number(v) and v > 1),
    "model": ("a model family (gonio fit's names), or null", lambda v: v is None or isinstance(v, str)),
    "snr": ("a signal-to-noise ratio > 0", lambda v: is_number(v) and v > 0),
    "pilot_stride": ("three merl-grid strides (integers >= 1), or null",
                     lambda v: v is None or (isinstance(v, list) and len(v) == 3
                                             and all(isinstance(x, int) and not isinstance(x, bool) and x >= 1
                                                     for x in v))),
}


def stored_options(man: dict, path: Path) -> AdaptiveOptions:
    """The settings adaptive.json keeps, each checked (InputError naming the field and what it must be)."""
    o = dict(man["options"])
    unknown = sorted(set(o) - set(_SETTINGS))
    if unknown:
        raise InputError(str(path), f"unknown setting {unknown[0]!r}: the settings are not gonio's (the file was "
                         f"edited, or written by another program); expected {', '.join(_SETTINGS)}", field="options")
    if "target_error" not in o:
        raise InputError(str(path), "missing: the settings are not gonio's (the file was edited or damaged)",
                         field="options.target_error")
    for key, value in o.items():
        what, ok = _SETTINGS[key]
        if not ok(value):
            raise InputError(str(path), f"expected {what}, got {value!r} (the file was edited or damaged)",
                             field=f"options.{key}")
    o["pilot_stride"] = tuple(o["pilot_stride"]) if o.get("pilot_stride") else None
    try:
        return AdaptiveOptions(**o)
    except InputError as e:  # a model family gonio does not know
        raise InputError(str(path), e.message, field=f"options.{'model' if e.source == '--model' else e.source}") \
            from None
