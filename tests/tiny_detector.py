"""A detector config small enough to train and run in a test (shared by the detector CLI
tests)."""

TINY_CONFIG = """
[map]
cell_size_m = 1.0
[[map.nodes]]
id = "A"
row = 0
col = 0
[[map.nodes]]
id = "B"
row = 0
col = 2
[[map.edges]]
from = "A"
to = "B"

[detector]
classes = ["box", "cone"]
width_multiplier = 0.125
input_size = 72
roi_output_size = 3
fc_width = 32
rpn_pre_nms_top_n_train = 200
rpn_post_nms_top_n_train = 32
rpn_pre_nms_top_n_test = 200
rpn_post_nms_top_n_test = 20
roi_batch_size = 16
"""
