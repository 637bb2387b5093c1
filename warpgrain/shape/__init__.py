"""Grain shapes: the immutable `Grain`, descriptors (R, C, A), validity checks, level sets, rasters."""

from warpgrain.shape.grain import Grain, ShapeError, read_polygon_csv, write_polygon_csv
from warpgrain.shape.levelset import LevelSet, build_levelset, polygon_signed_distance

__all__ = [
    "Grain",
    "LevelSet",
    "ShapeError",
    "build_levelset",
    "polygon_signed_distance",
    "read_polygon_csv",
    "write_polygon_csv",
]
