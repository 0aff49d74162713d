"""A named block of input columns: what a data set's header says without its data (no torch).

A modality may say its image shape -- ``(rows, cols)`` or ``(channels, rows, cols)``, row-major,
as the simulator's 16 x 64 range image and 3 x 15 x 20 colour image are laid out -- and then it can
be read at a lower resolution (:func:`decimate`): the thesis's "resolution of input data"
(appendix B 2.1.6), which real-time robots chose by hand ("we typically reduced the images'
resolution to 64 x 60", section 6.4).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mammoth_core.spec import Layout

__all__ = ["Modality", "MAX_RESOLUTION", "decimate", "reduced_shape", "layout_at"]

MAX_RESOLUTION = 64
"""The largest factor an image may be reduced by."""


def reduced_shape(shape: tuple[int, ...], factor: int) -> tuple[int, ...]:
    """An image shape reduced by ``factor`` in rows and columns: each output pixel averages a
    ``factor x factor`` block; a last, partial block averages what it has (15 rows by 2 -> 8)."""
    if factor == 1:
        return shape
    *channels, rows, cols = shape
    return (*channels, -(-rows // factor), -(-cols // factor))


@dataclass(frozen=True)
class Modality:
    """A named block of input columns, e.g. ``Modality("range", 1024, (16, 64))``.

    ``shape`` (optional) is its image shape, row-major; its product is ``width``.
    """

    name: str
    width: int
    shape: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        shape = tuple(int(d) for d in self.shape)
        object.__setattr__(self, "shape", shape)
        if shape and (len(shape) not in (2, 3) or any(d < 1 for d in shape) or math.prod(shape) != self.width):
            raise ValueError(f"modality {self.name!r}: image shape {shape} does not hold its {self.width} columns "
                             "(give (rows, cols) or (channels, rows, cols))")

    def at(self, factor: int) -> Modality:
        """This modality read at ``1/factor`` of its resolution. Raises ValueError if it has no
        image shape (a factor of 1 needs none)."""
        if factor == 1:
            return self
        if not self.shape:
            raise ValueError(f"modality {self.name!r} has no image shape, so it cannot be reduced by {factor}")
        shape = reduced_shape(self.shape, factor)
        return Modality(self.name, math.prod(shape), shape)


def layout_at(modalities: Iterable[Modality], factor: int) -> Layout:
    """These modalities, in order, as a net reads them at ``1/factor`` resolution: each block's
    ``(width, image shape)``. Raises ValueError for one without an image shape (a factor of 1 needs none)."""
    return tuple((m.at(factor).width, m.at(factor).shape) for m in modalities)


def decimate(x: npt.NDArray[np.floating], modality: Modality, factor: int) -> npt.NDArray[np.float32]:
    """Rows ``x`` ``(exemplars, modality.width)`` at ``1/factor`` resolution: block means, computed in
    float64 and returned as float32 ``(exemplars, modality.at(factor).width)``."""
    if factor == 1:
        return np.asarray(x, dtype=np.float32)
    small = modality.at(factor)  # raises for a modality without a shape
    *channels, rows, cols = modality.shape
    img = np.asarray(x, dtype=np.float64).reshape(x.shape[0], math.prod(channels) if channels else 1, rows, cols)
    starts_r, starts_c = np.arange(0, rows, factor), np.arange(0, cols, factor)
    sums = np.add.reduceat(np.add.reduceat(img, starts_r, axis=2), starts_c, axis=3)
    counts = np.outer(np.diff(np.append(starts_r, rows)), np.diff(np.append(starts_c, cols)))
    out: npt.NDArray[np.float32] = (sums / counts).reshape(x.shape[0], small.width).astype(np.float32)
    return out
