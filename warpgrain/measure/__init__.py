"""Packing measurement: phi (Voronoi of surface points, as the paper) and Z in an RVE circle,
the RVE-size study, and `run_pluviation` (engine + measurement + recording in one call).

The measurement functions take plain numpy arrays and know nothing of the simulator; only
`warpgrain.measure.run` and `warpgrain.measure.studies` drive it (imported lazily).
"""

from warpgrain.measure.packing import (
    PackingMeasurement,
    VoronoiCells,
    Wall,
    box_walls,
    contact_degree,
    contacts_by_gap,
    coordination,
    grain_areas,
    in_circle,
    measure_packing,
    phi_clipped,
    phi_voronoi,
    placed_outlines,
    rve_center,
    surface_points,
    unique_pairs,
    voronoi_cells,
)
from warpgrain.measure.rve import rve_diameters, z_against_diameter, z_fluctuation

__all__ = [
    "PackingMeasurement",
    "VoronoiCells",
    "Wall",
    "box_walls",
    "contact_degree",
    "contacts_by_gap",
    "coordination",
    "grain_areas",
    "in_circle",
    "measure_packing",
    "phi_clipped",
    "phi_voronoi",
    "placed_outlines",
    "run_pluviation",
    "rve_center",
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
