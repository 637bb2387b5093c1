"""Packing measurement: pure functions of a packing, no engine.

phi (Voronoi of surface points, as the paper, with a clipping cross-check), Z (force contacts,
with rattlers and a geometric cross-check) in an RVE circle checked to lie inside the packing
(`warpgrain.measure.packing`), and the RVE-size study's functions (`warpgrain.measure.rve`). They
take plain numpy arrays (grain shapes, positions, angles, contact pairs, wall lines) and know
nothing of the simulator. Pouring and measuring a packing, the studies and the scene sizing are
the experiment layer, `warpgrain.experiment`.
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
    "rve_center",
    "rve_fit",
    "rve_diameters",
    "surface_points",
    "unique_pairs",
    "voronoi_cells",
    "z_against_diameter",
    "z_fluctuation",
]

