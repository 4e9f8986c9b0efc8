"""The ViZDoom pixel pipeline, piece by piece, each against its former code in this process.

* Block means (``DownscaleScreen``): the per-offset uint32 sums it used before against the whole-row
  and strided-slice uint16 sums it uses now, on random 120x160x3 screens (the outputs checked equal).
* The pixel CNN's forward and backward on a batch: plain (contiguous) memory against channels-last,
  for colour and grey screens, two widths and the small CNN of 30x40 screens, float32, one torch
  thread.

    python benchmarks/pixel_pipeline.py --repeats 20 --cnn-repeats 5
"""

from __future__ import annotations

import argparse
import timeit

import numpy as np
import torch as th

from opcost_gym.views import block_mean
from opcost_gym.sb3.torch_layers import NATURE_CHANNELS, nature_cnn, small_pixel_cnn


def formerblock_mean(screen: np.ndarray, factor: int, grey: bool) -> np.ndarray:
    """``DownscaleScreen``'s block means before: one uint32 slice per offset in the block."""
    h, w, c = screen.shape
    f = factor
    blocks = screen.reshape(h // f, f, w // f, f, c)
    total = sum(blocks[:, i, :, j].astype(np.uint32) for i in range(f) for j in range(f))
    count = f * f
    if grey:
        total, count = total.sum(axis=2, keepdims=True), count * c
    return (total // count).astype(np.uint8)


def block_means(repeats: int) -> None:
    screens = np.random.default_rng(0).integers(0, 256, (16, 120, 160, 3), dtype=np.uint8)
    print(f"{'block means of a 120x160x3 screen':40s} {'before us':>10s} {'now us':>8s} {'ratio':>6s}")
    for grey in (True, False):
        for factor in (2, 4):
            for screen in screens:
                assert np.array_equal(formerblock_mean(screen, factor, grey), block_mean(screen, factor, grey))
            times = [min(timeit.repeat(lambda: [fn(s, factor, grey) for s in screens], number=repeats, repeat=3))
                     / (repeats * len(screens)) * 1e6 for fn in (former_block_mean, block_mean)]
            name = f"{'grey' if grey else 'colour'}, factor {factor}"
            print(f"{name:40s} {times[0]:10.1f} {times[1]:8.1f} {times[0] / times[1]:6.2f}")


def cnn_forward_backward_ms(cnn: th.nn.Module, images: th.Tensor, channels_last: bool, repeats: int) -> float:
    if channels_last:
        cnn, images = cnn.to(memory_format=th.channels_last), images.contiguous(memory_format=th.channels_last)

    def step():
        cnn(images).square().sum().backward()

    step()
    return min(timeit.repeat(step, number=repeats, repeat=3)) / repeats * 1e3


def cnns(repeats: int, batch: int) -> None:
    print(f"\n{f'CNN forward and backward, batch {batch}':40s} {'plain ms':>10s} {'ch-last':>8s} {'ratio':>6s}")
    nets = {f"{'colour' if c == 3 else 'grey'} 60x80, {'-'.join(map(str, widths))}":
            (lambda c=c, widths=widths: nature_cnn(c, 60, 80, widths)[0], (c, 60, 80))
            for c in (3, 1) for widths in (NATURE_CHANNELS, (24, 48, 48))}
    nets["grey 30x40, the small CNN"] = (lambda: small_pixel_cnn(1, 30, 40)[0], (1, 30, 40))
    for name, (build, shape) in nets.items():
        images = th.rand(batch, *shape)
        plain, last = (cnn_forward_backward_ms(build(), images, fmt, repeats) for fmt in (False, True))
        print(f"{name:40s} {plain:10.1f} {last:8.1f} {plain / last:6.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20, help="block means timed per screen")
    parser.add_argument("--cnn-repeats", type=int, default=5, help="forward and backward passes timed per CNN")
    parser.add_argument("--batch", type=int, default=256)
    args = parser.parse_args()
    th.set_num_threads(1)
    print(f"torch threads 1, cpu {th.cpu.get_capabilities().get('cpu_name', 'unknown')}")
    block_means(args.repeats)
    cnns(args.cnn_repeats, args.batch)


if __name__ == "__main__":
    main()
