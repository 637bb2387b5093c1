"""warpgrain: which grain shape gives which packing, for 2D granular materials.

Data flows one way: shape -> (clone | vae) -> sim -> measure -> sweep/optimize -> record/plots.
"""

__version__ = "0.1.0"
