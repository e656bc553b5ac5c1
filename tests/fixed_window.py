"""A test transform: one fixed crop-scale, the same for every sample (tests of the labels under a known window)."""

from __future__ import annotations

from occdata.transforms import functional as F
from occdata.transforms.functional import crop_scale_matrix
from occdata.transforms.transforms import Transform


class Window(Transform):
    """A fixed crop-scale: the window of ``width`` pixels about ``centre`` to ``out_size``."""

    def __init__(self, centre, width, out_size=(384, 1280)):
        self.matrix, self.out_size = crop_scale_matrix(centre, width, out_size), out_size

    def transform(self, leaf, params):
        return F.affine(leaf, self.matrix, self.out_size)
