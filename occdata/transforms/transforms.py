"""Augmentations in the style of torchvision transforms v2: parameters drawn once, one kernel per leaf type.

A transform is called as ``transform(sample, rng)`` with ``rng`` a :class:`numpy.random.Generator` and
``sample`` a dict of typed leaves (:mod:`occdata.sample`): it draws its parameters once
(:meth:`Transform.sample_params`) and applies them to every leaf through the kernel registered for the
leaf's type (:meth:`Transform.transform`, dispatching in :mod:`occdata.transforms.functional`). Transforms
move geometry only; the labels are made after them (:mod:`occdata.labels.stage`). The input sample is never
modified; the same generator state gives the same output.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from occdata.sample import check_sample, sample_camera
from occdata.transforms import functional as F
from occdata.transforms.functional import DEFAULT_MIN_VISIBLE, check_out_size, crop_scale_matrix, resize_matrix

Params = dict[str, Any]
Sample = dict[str, Any]

GUPNET_OUT_SIZE = (384, 1280)
"""GUPNet's / DID-M3D's input resolution on KITTI, (H, W)."""


def _check_probability(p: float) -> float:
    if isinstance(p, bool) or not (0.0 <= float(p) <= 1.0):
        raise ValueError(f"p must be a probability in [0, 1], got {p!r}")
    return float(p)


def _check_min_visible(min_visible: float) -> float:
    if not 0.0 <= float(min_visible) <= 1.0:
        raise ValueError(f"min_visible must lie in [0, 1], got {min_visible!r}")
    return float(min_visible)


def _check_rng(rng) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    return rng


def image_size(sample: Mapping[str, Any]) -> tuple[int, int]:
    """``(H, W)`` of the sample's image as it is now (its Camera's, checked against its Image)."""
    return sample_camera(sample).image_size


class Transform:
    """Base class: ``__call__(sample, rng)`` draws ``sample_params(sample, rng)`` once, then maps every leaf
    through ``transform(leaf, params)``.

    Subclasses draw everything random in :meth:`sample_params` and keep :meth:`transform` deterministic, so
    an augmentation can be replayed, logged or inverted from its parameters.
    """

    def sample_params(self, sample: Mapping[str, Any], rng: np.random.Generator) -> Params:
        """Draw this transform's parameters for one sample (the only method that uses ``rng``)."""
        return {}

    def transform(self, leaf: Any, params: Params) -> Any:
        """One leaf with the parameters applied (a leaf without a kernel comes back unchanged)."""
        raise NotImplementedError

    def apply(self, sample: Mapping[str, Any], params: Params) -> Sample:
        """Every leaf of the sample with the parameters applied; a new dict, the input untouched."""
        check_sample(sample)
        return {key: self.transform(leaf, params) for key, leaf in sample.items()}

    def __call__(self, sample: Mapping[str, Any], rng: np.random.Generator) -> Sample:
        params = self.sample_params(sample, _check_rng(rng))
        return self.apply(sample, params)


class RandomFlip(Transform):
    """Horizontal flip with probability ``p``: the image u -> W - 1 - u, the scene y -> -y (the kernels'
    table in :mod:`occdata.transforms.functional`).

    Parameters
    ----------
    p : float
        Probability of flipping; ``p = 1`` always flips, ``p = 0`` never (the output is then a new dict
        holding the input's leaves).

    Whether the stored voxel grid is mirrored or made again from the mirrored points is the label stage's
    choice (``OccDataset(recompute_voxels=...)``), not the flip's: the flip moves the points and the pose only.
    """

    def __init__(self, p: float = 0.5):
        self.p = _check_probability(p)

    def sample_params(self, sample: Mapping[str, Any], rng: np.random.Generator) -> Params:
        # One draw whatever p is (as GUPNet): the random stream does not depend on p being 0 or 1.
        return {"flip": bool(rng.random() < self.p), "width": image_size(sample)[1]}

    def transform(self, leaf: Any, params: Params) -> Any:
        return F.flip(leaf, params["width"]) if params["flip"] else leaf

    def __repr__(self) -> str:
        return f"RandomFlip(p={self.p})"


class _Affine(Transform):
    """A transform whose parameters are a pixel map ``matrix`` to an image of ``out_size``."""

    min_visible: float

    def transform(self, leaf: Any, params: Params) -> Any:
        return F.affine(leaf, params["matrix"], params["out_size"], self.min_visible)


class Resize(_Affine):
    """Resize the whole image to ``out_size`` (H, W) by one uniform scale ``a = W_out / W``.

    Deterministic. The image is centred vertically: with KITTI's aspect ratio at 384 x 1280 a few rows at the
    top and bottom are cut; with a taller output it is padded with zeros. The pixel map is
    :func:`~occdata.transforms.functional.resize_matrix`; every leaf follows as in
    :func:`~occdata.transforms.functional.affine_objects` (objects whose 2D box leaves the output are
    dropped by the same rule).

    Parameters
    ----------
    out_size : (H_out, W_out)
        Output image size, pixels.
    min_visible : float
        Object filter threshold, see :func:`~occdata.transforms.functional.affine_objects`.
    """

    def __init__(self, out_size: tuple[int, int] = GUPNET_OUT_SIZE, min_visible: float = DEFAULT_MIN_VISIBLE):
        self.out_size = check_out_size(out_size)
        self.min_visible = _check_min_visible(min_visible)

    def sample_params(self, sample: Mapping[str, Any], rng: np.random.Generator) -> Params:
        return {"matrix": resize_matrix(image_size(sample), self.out_size), "out_size": self.out_size}

    def __repr__(self) -> str:
        return f"Resize(out_size={self.out_size}, min_visible={self.min_visible})"


class RandomCropScale(_Affine):
    """The random crop-and-rescale of GUPNet / DID-M3D / OccupancyM3D, then a warp to ``out_size``.

    With probability ``p`` the crop window is drawn as in GUPNet's ``kitti_dataset.py`` (same distributions,
    same clipping, same draw order; ``rng`` replaces ``np.random``):

    - scale factor ``f = clip(N(1, scale), 1 - scale, 1 + scale)``, one scalar for both axes; the window is
      ``f * W`` input pixels wide;
    - centre ``((W - 1) / 2 + W dx, (H - 1) / 2 + H dy)`` with ``dx, dy = clip(N(0, shift), -2 shift,
      2 shift)`` drawn independently: ``shift`` is the standard deviation of the centre's offset as a fraction
      of the image's width (for x) and height (for y), clipped at two standard deviations. ((W - 1) / 2 is
      GUPNet's ``img_size / 2`` in pixel-edge coordinates, moved to ours, where pixel centres are integers.)

    Otherwise the window is the whole image at its centre (GUPNet warps every image to its input resolution,
    augmented or not), which is exactly :class:`Resize`. Either way the window is mapped to the output by one
    scale ``a = W_out / window width`` (GUPNet's ``get_affine_transform`` uses the width only), its centre on
    the output's centre: :func:`~occdata.transforms.functional.crop_scale_matrix`. The window's height is
    therefore ``H_out / a``, whatever ``f * H`` is; parts outside the input image are filled with zeros.

    Parameters
    ----------
    scale : float in [0, 1)
        GUPNet's ``scale`` (0.4 for KITTI).
    shift : float >= 0
        GUPNet's ``shift`` (0.1 for KITTI).
    p : float
        GUPNet's ``random_crop`` probability.
    out_size : (H_out, W_out)
        Output image size, pixels (GUPNet's ``resolution`` [1280, 384] as (W, H)).
    min_visible : float
        Object filter threshold, see :func:`~occdata.transforms.functional.affine_objects`.
    """

    def __init__(
        self,
        scale: float = 0.4,
        shift: float = 0.1,
        p: float = 0.5,
        out_size: tuple[int, int] = GUPNET_OUT_SIZE,
        min_visible: float = DEFAULT_MIN_VISIBLE,
    ):
        if not (0.0 <= float(scale) < 1.0):
            raise ValueError(f"scale must lie in [0, 1) so that the crop keeps a positive size, got {scale!r}")
        if not (float(shift) >= 0.0 and np.isfinite(shift)):
            raise ValueError(f"shift must be a finite non-negative number, got {shift!r}")
        self.scale = float(scale)
        self.shift = float(shift)
        self.p = _check_probability(p)
        self.out_size = check_out_size(out_size)
        self.min_visible = _check_min_visible(min_visible)

    def sample_params(self, sample: Mapping[str, Any], rng: np.random.Generator) -> Params:
        h, w = image_size(sample)
        centre = np.array([(w - 1) / 2, (h - 1) / 2])
        factor = 1.0
        crop = bool(rng.random() < self.p)
        if crop:
            factor = float(np.clip(rng.standard_normal() * self.scale + 1, 1 - self.scale, 1 + self.scale))
            dx = float(np.clip(rng.standard_normal() * self.shift, -2 * self.shift, 2 * self.shift))
            dy = float(np.clip(rng.standard_normal() * self.shift, -2 * self.shift, 2 * self.shift))
            centre = centre + np.array([w * dx, h * dy])
        crop_width = w * factor
        return {
            "crop": crop,
            "factor": factor,
            "centre": (float(centre[0]), float(centre[1])),
            "crop_width": crop_width,
            "matrix": crop_scale_matrix(centre, crop_width, self.out_size),
            "out_size": self.out_size,
        }

    def __repr__(self) -> str:
        return (
            f"RandomCropScale(scale={self.scale}, shift={self.shift}, p={self.p}, out_size={self.out_size}, "
            f"min_visible={self.min_visible})"
        )


class Compose:
    """Apply transforms in order, each drawing its parameters from the same generator after the previous one.

    Each transform samples its parameters from the sample as the previous transform left it (e.g. a crop after
    a flip sees the flipped image), so a Compose has no single parameter set of its own.
    """

    def __init__(self, transforms: Iterable[Transform]):
        self.transforms = list(transforms)
        for t in self.transforms:
            if not callable(t):
                raise TypeError(f"Compose takes transforms, got {type(t).__name__}")

    def __call__(self, sample: Mapping[str, Any], rng: np.random.Generator) -> Sample:
        _check_rng(rng)
        out = dict(sample)
        for t in self.transforms:
            out = t(out, rng)
        return out

    def __repr__(self) -> str:
        inner = ", ".join(repr(t) for t in self.transforms)
        return f"Compose([{inner}])"
