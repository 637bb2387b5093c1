"""The experiment layer: pours set up, run and measured, and the studies built from them.

Above the engine (`warpgrain.sim`) and the pure measurement (`warpgrain.measure`: functions of a
packing, no engine), below the many-run layers (`warpgrain.sweep`, `optimize`) and the command
line. Its modules:

- `warpgrain.experiment.scene`: the scene of a pour (box and RVE circle) sized by the number of
  grains, one law for every pour (`size_scene`, `plan_scene`); no engine.
- `warpgrain.experiment.inputs`: grain shapes for a pour from polygon files or a shape library.
- `warpgrain.experiment.run`: one pour and its measurement (`run_pluviation`), repeats
  (`run_repeats`), the walls of a model as measurement wall lines (`model_walls`).
- `warpgrain.experiment.studies`: the paper's validation studies (Figs. 8 and 9), resumable.

It may draw recordings (`warpgrain.record`) and figures (`warpgrain.plots`): those two take plain
arrays and import nothing of the layers that call them (docs/architecture.md, "Layers and the one
rule"). Nothing is imported here, so importing a submodule (say `scene`, as the optimiser does at
start-up) never starts the engine.
"""
