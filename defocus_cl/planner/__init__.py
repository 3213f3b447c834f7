"""The scheduler: plan what a render needs (:mod:`.schedule`), from which pixels need what
(:mod:`.classify`) and what fits the device (:mod:`.memory`).  ``defocus_cl.plan`` is the
public function :func:`~defocus_cl.planner.schedule.plan`; this package is named apart from it."""
from .classify import AUTO_TILE, classify_pixels, classify_tiles
from .schedule import DEFAULT_MAX_PASS, LayerOp, Pass, Plan, plan

__all__ = ["plan", "Plan", "Pass", "LayerOp", "classify_pixels", "classify_tiles", "AUTO_TILE", "DEFAULT_MAX_PASS"]
