"""What an observing pathway sees: views of the inner env's observation.

A pathway with a ``view`` (``Pathway(..., view=Downscale(2, grey=True, key="screen"))``) delivers
``view(observation, rng)`` into an observation key of its own, named after the pathway, instead of
the full observation; on its steps the full observation's keys are masked, and on the full
pathway's steps its key is. So a cheap, coarse glance can be modelled beside the full look.

* ``Downscale``: an image averaged over blocks, optionally grey.
* ``Crop``: a window of an image.
* ``GaussianNoise``: a float observation with noise drawn from the env's generator.
* ``Transform``: any function, with the space it maps into.
* ``block_mean``: the block average the image views (and the pixel presets) use.

Each view reads one key of a ``Dict`` observation (``key=``), or the whole observation.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

__all__ = ["View", "Downscale", "Crop", "GaussianNoise", "Transform", "block_mean"]


def block_mean(screen: np.ndarray, factor: int, grey: bool) -> np.ndarray:
    """The floor of the mean of each ``factor`` x ``factor`` block of ``screen`` (height, width,
    channels; uint8), over its channels too with ``grey``: integer sums of whole rows, then strided
    slices (``benchmarks/pixel_pipeline.py``: 4.6x the former per-offset sums on a grey screen)."""
    h, w, c = screen.shape
    f = factor
    count = f * f * (c if grey else 1)
    dtype = np.uint16 if count * 255 <= np.iinfo(np.uint16).max else np.uint32
    pixels = screen.astype(dtype).reshape(h // f, f, w * c)
    rows = pixels[:, 0]
    for i in range(1, f):
        rows = rows + pixels[:, i]
    parts = rows.reshape(h // f, w // f, f * c).transpose(0, 2, 1)  # a block's columns and channels in axis 1
    if grey:
        total = sum(parts[:, j] for j in range(1, f * c)) + parts[:, 0]
        return (total // count).astype(np.uint8)[..., None]
    total = sum(parts[:, j * c:(j + 1) * c] for j in range(1, f)) + parts[:, :c]
    return np.ascontiguousarray((total // count).astype(np.uint8).transpose(0, 2, 1))


class View:
    """A pathway's view: ``space(inner)`` is the space it maps the inner observation space into,
    ``view(observation, rng)`` what it delivers (``rng``: the env's generator, for views that draw)."""

    key: str | None = None

    def _source(self, inner: spaces.Space) -> spaces.Space:
        if self.key is None:
            if isinstance(inner, spaces.Dict):
                raise ValueError(f"{type(self).__name__} of a Dict observation needs key=, one of {list(inner.spaces)}")
            return inner
        if not isinstance(inner, spaces.Dict) or self.key not in inner.spaces:
            raise ValueError(f"{type(self).__name__}: key {self.key!r} is not a key of the observation space {inner}")
        return inner[self.key]

    def _read(self, observation: Any) -> Any:
        return observation if self.key is None else observation[self.key]

    def space(self, inner: spaces.Space) -> spaces.Space:
        raise NotImplementedError

    def __call__(self, observation: Any, rng: np.random.Generator) -> Any:
        raise NotImplementedError


def _image(view: View, inner: spaces.Space) -> spaces.Box:
    source = view._source(inner)
    if not (isinstance(source, spaces.Box) and len(source.shape) == 3 and source.dtype == np.uint8):
        raise ValueError(f"{type(view).__name__} needs a (height, width, channels) uint8 image, actual value: {source}")
    return source


@dataclass(frozen=True)
class Downscale(View):
    """The image averaged over ``factor`` x ``factor`` blocks, with ``grey`` one grey channel."""

    factor: int
    grey: bool = False
    key: str | None = None

    def space(self, inner: spaces.Space) -> spaces.Box:
        height, width, channels = _image(self, inner).shape
        if not isinstance(self.factor, int) or self.factor < 1 or height % self.factor or width % self.factor:
            raise ValueError(f"Downscale: factor must be an integer >= 1 that divides {height}x{width}, "
                             f"actual value: {self.factor!r}")
        return spaces.Box(0, 255, (height // self.factor, width // self.factor, 1 if self.grey else channels), np.uint8)

    def __call__(self, observation: Any, rng: np.random.Generator) -> np.ndarray:
        return block_mean(self._read(observation), self.factor, self.grey)


@dataclass(frozen=True)
class Crop(View):
    """The ``height`` x ``width`` window of the image whose top left corner is ``(top, left)``."""

    top: int
    left: int
    height: int
    width: int
    key: str | None = None

    def space(self, inner: spaces.Space) -> spaces.Box:
        image = _image(self, inner)
        if min(self.top, self.left) < 0 or min(self.height, self.width) < 1 or \
                self.top + self.height > image.shape[0] or self.left + self.width > image.shape[1]:
            raise ValueError(f"Crop: the window {self} does not lie inside the {image.shape[0]}x{image.shape[1]} image")
        return spaces.Box(0, 255, (self.height, self.width, image.shape[2]), np.uint8)

    def __call__(self, observation: Any, rng: np.random.Generator) -> np.ndarray:
        image = self._read(observation)
        return image[self.top:self.top + self.height, self.left:self.left + self.width].copy()


@dataclass(frozen=True)
class GaussianNoise(View):
    """A float ``Box`` observation plus noise of standard deviation ``std``, kept inside its bounds."""

    std: float
    key: str | None = None

    def space(self, inner: spaces.Space) -> spaces.Box:
        source = self._source(inner)
        if not (isinstance(source, spaces.Box) and np.issubdtype(source.dtype, np.floating)):
            raise ValueError(f"GaussianNoise needs a float Box, actual value: {source}")
        if not np.isfinite(self.std) or self.std < 0:
            raise ValueError(f"GaussianNoise: std must be a finite float >= 0, actual value: {self.std!r}")
        object.__setattr__(self, "_bounds", (source.low, source.high))
        return source

    def __call__(self, observation: Any, rng: np.random.Generator) -> np.ndarray:
        value = np.asarray(self._read(observation))
        noisy = value + rng.normal(0.0, self.std, value.shape)
        return np.clip(noisy, *self._bounds).astype(value.dtype)


@dataclass(frozen=True)
class Transform(View):
    """Any ``function`` of the observation (the whole of it, a ``Dict`` too, or its ``key``) into
    ``output_space``."""

    function: Callable[[Any], Any]
    output_space: spaces.Space
    key: str | None = None

    def space(self, inner: spaces.Space) -> spaces.Space:
        if self.key is not None:
            self._source(inner)
        if isinstance(self.output_space, spaces.Dict):
            raise ValueError("Transform: output_space must not be a Dict (SB3 takes no nested Dict observation)")
        return self.output_space

    def __call__(self, observation: Any, rng: np.random.Generator) -> Any:
        return self.function(self._read(observation))
