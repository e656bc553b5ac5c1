"""Pictures of samples and batches: ``occdata.viz.draw(sample_or_batch, dataset)`` and ``occdata.viz.save``.

``draw`` takes a numpy sample (``OccDataset.load_numpy``), a torch sample (``OccDataset[i]``) or a collated
batch (``OccDataset.collate``) and returns an RGB uint8 (H, W, 3) image: the boxes on the image, the
depth-index map with a colour bar in metres, and a bird's-eye view of the voxel grid with metre axes and the
ego vehicle. Class colours come from one table, :data:`CLASS_COLOURS`, by class name.

Modules, one idea each: :mod:`~occdata.viz.colours` (the colour table), :mod:`~occdata.viz.image` (image
panels), :mod:`~occdata.viz.bev` (bird's-eye view), :mod:`~occdata.viz.text` (captions, legends, layout, PNG),
:mod:`~occdata.viz.figure` (a sample's or a batch's picture). Importing this package does not import torch.
"""

from occdata.viz.bev import BevView, bev_panel, bev_view, column_states
from occdata.viz.colours import CLASS_COLOURS, DONTCARE_RGB, class_colour, depth_bin_colours
from occdata.viz.figure import DRAWN_FIELDS, as_numpy_sample, draw, is_batch, sample_figure, save, unbatch
from occdata.viz.image import depth_colour_bar, depth_map_overlay, depth_overlay, draw_boxes
from occdata.viz.text import caption, grid, stack_vertical, write_png

__all__ = [
    "DRAWN_FIELDS",
    "depth_map_overlay",
    "CLASS_COLOURS",
    "DONTCARE_RGB",
    "BevView",
    "as_numpy_sample",
    "bev_panel",
    "bev_view",
    "caption",
    "class_colour",
    "column_states",
    "depth_bin_colours",
    "depth_colour_bar",
    "depth_overlay",
    "draw",
    "draw_boxes",
    "grid",
    "is_batch",
    "sample_figure",
    "save",
    "stack_vertical",
    "unbatch",
    "write_png",
]
