"""The detector's training side: everything the robot does not run.

- the synthetic scene generator: `synth` (the dataset of rendered scenes, and the names the
  rest of the generator exports), `synth_world` (walls, doors, obstacles, scene looks),
  `synth_geometry`, `synth_meshes`, `synth_textures`, `synth_annotate`, `synth_render`
  (`render_view`), `synth_scenes` (random layouts), `synth_styles` (style families), and
  `plain_scenes` (an independently written second drawer, for evaluation);
- `datasets`: Pascal VOC / COCO loading and the `Sample` every data source yields;
- `train`: the SGD trainer, checkpoints and the prediction records evaluation scores;
- `evaluate`: mAP, the 2-fold table, the path-blocked ROC;
- `plots`: the PR, ROC and training-curve figures (matplotlib).

Import rule: the inference side (`alpha_n_daemon.detection`: the model, its parts, the
camera model, the live detector, the config and the class names of `detection.classes`)
never imports this package, so `alpha-n run` on the robot loads none of it
(tests/test_detection_import_graph.py). This package imports the inference side freely.
The simulator's rendered camera (`drivers/sim/rendered_camera.py`) uses the renderer; the
daemon imports it only when `[camera] sim_detector = "model"` builds that camera.

This `__init__` imports nothing, so loading one module (the renderer, say) does not load
the trainer or the dataset readers.
"""
