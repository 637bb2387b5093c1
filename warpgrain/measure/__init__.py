"""Packing measurement: phi (Voronoi of surface points, as the paper) and Z (force contacts, with
rattlers and a geometric cross-check) in an RVE circle checked to lie inside the packing, the
RVE-size study, the scene-sizing law (`warpgrain.measure.scene`), and `run_pluviation` (engine +
measurement + recording in one call).

The measurement functions take plain numpy arrays and know nothing of the simulator; only
`warpgrain.measure.run` and `warpgrain.measure.studies` drive it (imported lazily).
"""

from warpgrain.measure.packing import (
    CoordinationStats,
    PackingMeasurement,
    RveFit,
    VoronoiCells,
    Wall,
    box_walls,
    contact_degree,
    contacts_by_gap,
    coordination,
    coordination_stats,
    default_gap_tol,
    free_surface,
    grain_areas,
    in_circle,
    largest_inside_diameter,
    measure_packing,
    pair_disagreement,
    phi_clipped,
    phi_voronoi,
    placed_outlines,
    rattler_mask,
    rve_center,
    rve_fit,
    surface_points,
    unique_pairs,
    voronoi_cells,
)
from warpgrain.measure.rve import rve_diameters, z_against_diameter, z_fluctuation

__all__ = [
    "CoordinationStats",
    "PackingMeasurement",
    "RveFit",
    "VoronoiCells",
    "Wall",
    "box_walls",
    "contact_degree",
    "contacts_by_gap",
    "coordination",
    "coordination_stats",
    "default_gap_tol",
    "free_surface",
    "grain_areas",
    "in_circle",
    "largest_inside_diameter",
    "measure_packing",
    "pair_disagreement",
    "phi_clipped",
    "phi_voronoi",
    "placed_outlines",
    "rattler_mask",
    "run_pluviation",
    "rve_center",
    "rve_fit",
    "rve_diameters",
    "surface_points",
    "unique_pairs",
    "voronoi_cells",
    "z_against_diameter",
    "z_fluctuation",
]


def __getattr__(name: str):  # lazy: importing the engine (warp) only when a run is asked for
    if name == "run_pluviation":
        from warpgrain.measure.run import run_pluviation

        return run_pluviation
    raise AttributeError(name)
