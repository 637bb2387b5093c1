"""Granular cloning: a DEAP genetic algorithm from (R, C, A) targets to grains, and the shape library.

`clone` grows one grain; `warpgrain.clone.library` builds, resumes and reads libraries of them
(`load_library`, `record_to_grain`).
"""

from warpgrain.clone.ga import CloneParams, CloneReport, check_target, clone, grain_from_control_points
from warpgrain.clone.library import (
    LibraryRecord,
    build_grid_library,
    build_training_library,
    grid_points,
    library_summary,
    load_library,
    record_to_grain,
)

__all__ = [
    "CloneParams",
    "CloneReport",
    "LibraryRecord",
    "build_grid_library",
    "build_training_library",
    "check_target",
    "clone",
    "grain_from_control_points",
    "grid_points",
    "library_summary",
    "load_library",
    "record_to_grain",
]
