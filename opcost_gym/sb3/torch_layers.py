"""Torch layers of the policy, as SB3 keeps them in its ``torch_layers``.

* ``PerceptionEncoder``: ``phi``, one encoder per observation key (grid CNN, pixel CNN, MLP), fused
  into the latent ``z = tanh(W [features])``.
* ``grid_cnn``, ``nature_cnn`` and ``small_pixel_cnn``: the image encoders it picks from.
* ``mlp``: the heads' multilayer perceptron with orthogonal initialisation.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space, is_image_space_channels_first, preprocess_obs
from torch import nn

__all__ = ["PerceptionEncoder", "grid_cnn", "nature_cnn", "small_pixel_cnn", "mlp", "NATURE_MIN_SIDE",
           "NATURE_CHANNELS", "PIXEL_DTYPES"]

NATURE_MIN_SIDE = 36  # the smallest side on which the Nature CNN's three kernels fit
SMALL_PIXEL_MIN_SIDE = 16  # and small_pixel_cnn's
GRID_MIN_SIDE = 7  # and grid_cnn's; a smaller image is flattened through the MLP
NATURE_CHANNELS = (32, 64, 64)
PIXEL_DTYPES = ("float32", "bfloat16")


def cpu_has_bfloat16() -> bool:
    """Whether this CPU has bfloat16 instructions: AVX-512 BF16 or AMX on x86, BF16 on ARM."""
    capabilities = th.cpu.get_capabilities()
    return any(capabilities.get(name, False) for name in ("avx512_bf16", "amx_bf16", "bf16"))


def _output_size(net: nn.Module, channels: int, height: int, width: int) -> int:
    with th.no_grad():
        return net(th.zeros(1, channels, height, width)).shape[1]


def grid_cnn(channels: int, height: int, width: int) -> tuple[nn.Module, int]:
    """The encoder of a grid of ids (MiniGrid's objects, colours and states): three 2x2 convolutions
    and a max-pool, on the raw ids."""
    net = nn.Sequential(
        nn.Conv2d(channels, 16, 2), nn.ReLU(), nn.MaxPool2d(2),
        nn.Conv2d(16, 32, 2), nn.ReLU(),
        nn.Conv2d(32, 64, 2), nn.ReLU(),
        nn.Flatten(),
    )
    return net, _output_size(net, channels, height, width)


def _conv_stack(channels: int, height: int, width: int,
                layers: tuple[tuple[int, int, int], ...]) -> tuple[nn.Module, int]:
    """ReLU convolutions of ``(out_channels, kernel, stride)`` each, flattened, and the output size."""
    modules: list[nn.Module] = []
    in_channels = channels
    for out_channels, kernel, stride in layers:
        modules += [nn.Conv2d(in_channels, out_channels, kernel, stride=stride), nn.ReLU()]
        in_channels = out_channels
    net = nn.Sequential(*modules, nn.Flatten())
    return net, _output_size(net, channels, height, width)


def nature_cnn(channels: int, height: int, width: int,
               widths: Sequence[int] = NATURE_CHANNELS) -> tuple[nn.Module, int]:
    """The Nature-DQN encoder for pixels scaled to [0, 1]; ``widths`` are its three convolutions'
    output channels."""
    first, second, third = widths
    return _conv_stack(channels, height, width, ((first, 8, 4), (second, 4, 2), (third, 3, 1)))


def small_pixel_cnn(channels: int, height: int, width: int) -> tuple[nn.Module, int]:
    """A lighter encoder for pixels too small for the Nature CNN (e.g. 30x40), scaled to [0, 1]:
    on 30x40 a sixth of the Nature CNN's multiply-adds on 60x80."""
    return _conv_stack(channels, height, width, ((16, 4, 2), (32, 3, 2), (32, 3, 1)))


class _ImageInput(nn.Module):
    """An image (channels last, or first where SB3's ``VecTransposeImage`` moved them) to the CNN's
    channels-first float input. With ``channels_last_memory`` the CNN's weights and inputs are in
    torch's channels-last memory format (faster oneDNN kernels for some shapes); with ``bfloat16``
    (which needs that format) the CNN runs under bfloat16 autocast."""

    def __init__(self, cnn: nn.Module, scale: float, channels_last: bool, bfloat16: bool = False,
                 channels_last_memory: bool = False):
        super().__init__()
        self.channels_last_memory = channels_last_memory or bfloat16
        self.cnn = cnn.to(memory_format=th.channels_last) if self.channels_last_memory else cnn
        self.scale = scale
        self.channels_last = channels_last
        self.autocast_bfloat16 = bfloat16  # not ``bfloat16``: that is nn.Module's cast

    def forward(self, image: th.Tensor) -> th.Tensor:
        image = image.float() * self.scale
        image = image.permute(0, 3, 1, 2) if self.channels_last else image
        if self.channels_last_memory:
            image = image.contiguous(memory_format=th.channels_last)
        if not self.autocast_bfloat16:
            return self.cnn(image)
        with th.autocast("cpu", dtype=th.bfloat16):
            return self.cnn(image).float()


def _image_side(space: spaces.Space) -> int | None:
    """The smaller side of a 3-D ``Box`` (channels first or last), ``None`` for any other space."""
    if not (isinstance(space, spaces.Box) and len(space.shape) == 3):
        return None
    height, width, _ = space.shape if not is_image_space_channels_first(space) else np.roll(space.shape, -1)
    return int(min(height, width))


class PerceptionEncoder(nn.Module):
    """``phi``: encodes the perception keys of an observation into a latent of size ``latent_dim``.

    Each key gets an encoder chosen from its declared space: a 3-D ``Box`` of pixels (SB3's
    ``is_image_space``: uint8 in [0, 255]) goes through ``nature_cnn`` on values / 255, or
    ``small_pixel_cnn`` where a side is under 36; any other 3-D ``Box`` is a grid of ids (``grid_cnn``
    on raw values, e.g. MiniGrid's image, declared with its true bounds), as is a uint8 image with a
    side under 16 (on raw values too: MiniGrid's view there holds ids); an image with a side under 7,
    and anything else, is flattened
    (Discrete and MultiDiscrete one-hot) through a 64-unit MLP. ``pixel_channels`` sets the Nature CNN's widths;
    ``pixel_dtype="bfloat16"`` runs the pixel CNNs in bfloat16 (fast on CPUs with AVX-512 BF16 or AMX,
    slow on others, with a warning; the weights stay float32). The CNNs of one-channel screens run in
    channels-last memory.
    """

    def __init__(self, observation_space: spaces.Dict, keys: list[str], latent_dim: int,
                 pixel_channels: Sequence[int] = NATURE_CHANNELS, pixel_dtype: str = "float32"):
        super().__init__()
        if pixel_dtype not in PIXEL_DTYPES:
            raise ValueError(f"pixel_dtype must be one of {PIXEL_DTYPES}, actual value: {pixel_dtype!r}")
        self.observation_space = observation_space
        self.keys = keys
        encoders, total = {}, 0
        for key in keys:
            space = observation_space[key]
            side = _image_side(space)
            if side is not None and side >= GRID_MIN_SIDE:
                channels_last = not is_image_space_channels_first(space)
                height, width, channels = space.shape if channels_last else np.roll(space.shape, -1)
                pixels = is_image_space(space, check_channels=False) and side >= SMALL_PIXEL_MIN_SIDE
                if not pixels:  # a grid of ids, or an image too small for the pixel CNNs (MiniGrid's 7x7 view as uint8)
                    cnn, size = grid_cnn(channels, height, width)
                elif side >= NATURE_MIN_SIDE:
                    cnn, size = nature_cnn(channels, height, width, pixel_channels)
                else:
                    cnn, size = small_pixel_cnn(channels, height, width)
                # channels-last memory for one-channel screens: 1.3x to 2.2x faster forward and backward on
                # an AVX2 CPU, 0.9x to 1.3x on colour ones (benchmarks/pixel_pipeline.py)
                encoders[key] = _ImageInput(cnn, 1.0 / 255.0 if pixels else 1.0, channels_last,
                                            bfloat16=pixels and pixel_dtype == "bfloat16",
                                            channels_last_memory=pixels and channels == 1)
            else:
                size = 64
                encoders[key] = nn.Sequential(nn.Linear(spaces.flatdim(space), size), nn.Tanh())
            total += size
        in_bfloat16 = any(isinstance(encoder, _ImageInput) and encoder.autocast_bfloat16 for encoder in encoders.values())
        if in_bfloat16 and not cpu_has_bfloat16():
            warnings.warn(f"pixel_dtype='bfloat16' on a CPU without bfloat16 instructions "
                          f"({th.cpu.get_capabilities().get('cpu_name', 'unknown')}): torch emulates them and "
                          "the pixel CNN runs several times slower than in float32", stacklevel=2)
        self.encoders = nn.ModuleDict(encoders)
        self.fuse = nn.Sequential(nn.Linear(total, latent_dim), nn.Tanh())

    def forward(self, obs: dict[str, th.Tensor], preprocessed: bool = False) -> th.Tensor:
        """Encodes raw observations, or ones SB3's ``preprocess_obs`` already one-hot encoded (with
        images left unscaled) where ``preprocessed``."""
        features = []
        for key in self.keys:
            value = obs[key]
            if not isinstance(self.encoders[key], _ImageInput):
                value = (value if preprocessed else preprocess_obs(value, self.observation_space[key])).flatten(1)
            features.append(self.encoders[key](value))
        return self.fuse(th.cat(features, dim=1))


def mlp(in_dim: int, hidden: list[int], out_dim: int, out_gain: float) -> nn.Sequential:
    layers: list[nn.Module] = []
    for size in hidden:
        linear = nn.Linear(in_dim, size)
        nn.init.orthogonal_(linear.weight, gain=np.sqrt(2))
        nn.init.zeros_(linear.bias)
        layers += [linear, nn.Tanh()]
        in_dim = size
    head = nn.Linear(in_dim, out_dim)
    nn.init.orthogonal_(head.weight, gain=out_gain)
    nn.init.zeros_(head.bias)
    return nn.Sequential(*layers, head)
