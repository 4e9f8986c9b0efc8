"""Episode videos: what the agent saw, and when it looked away.

Each frame is the scene its env family draws (``EnvFamily.draw``: the whole grid, or the screen)
beside, where the family draws one, the agent's own view (greyed out on predicted steps, when it
received nothing), inside
a border green for an observed step and orange for a predicted one, over a strip of the last
decisions, each as wide as the env ticks it took. ``write_video`` encodes MP4 where imageio's ffmpeg plugin is installed, else a GIF.
"""

from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import numpy as np

__all__ = ["decision_frame", "write_video", "VIDEO_FORMATS", "OBSERVED_COLOUR", "PREDICTED_COLOUR"]

OBSERVED_COLOUR = np.array([46, 160, 67], np.uint8)
PREDICTED_COLOUR = np.array([230, 130, 20], np.uint8)
BORDER = 8
STRIP = 16
STRIP_STEPS = 48


def decision_frame(scene: np.ndarray, view: np.ndarray | None, decisions: list[bool],
                   ticks: list[int] | None = None) -> np.ndarray:
    """One video frame; ``decisions`` holds whether each step so far observed, the last one shown, and
    ``ticks`` the env ticks each took (one each by default): the strip gives a step a cell per tick,
    so where observing takes longer the world's time shows."""
    observed = decisions[-1]
    panels = [scene]
    if view is not None:
        seen = view if observed else (0.25 * view + 0.75 * 128).astype(np.uint8)
        pad = np.full((max(scene.shape[0] - seen.shape[0], 0), seen.shape[1], 3), 255, np.uint8)
        panels.append(np.concatenate([seen, pad]) if pad.size else seen)
    height = max(panel.shape[0] for panel in panels)
    panels = [np.pad(p, ((0, height - p.shape[0]), (0, 0), (0, 0)), constant_values=255) for p in panels]
    body = np.concatenate(panels, axis=1)
    colour = OBSERVED_COLOUR if observed else PREDICTED_COLOUR
    framed = np.empty((body.shape[0] + 2 * BORDER, body.shape[1] + 2 * BORDER, 3), np.uint8)
    framed[:] = colour
    framed[BORDER:-BORDER, BORDER:-BORDER] = body
    strip = np.full((STRIP, framed.shape[1], 3), 255, np.uint8)
    cell = framed.shape[1] / STRIP_STEPS
    ticks = [1] * len(decisions) if ticks is None else ticks
    shown, start = 0, len(decisions)
    while start > 0 and shown + ticks[start - 1] <= STRIP_STEPS:  # the latest steps whose ticks fit the strip
        start, shown = start - 1, shown + ticks[start - 1]
    at = 0
    for step_observed, step_ticks in zip(decisions[start:], ticks[start:]):
        colour = OBSERVED_COLOUR if step_observed else PREDICTED_COLOUR
        strip[2:-2, int(at * cell) + 1:int((at + step_ticks) * cell) - 1] = colour
        at += step_ticks
    frame = np.concatenate([framed, strip])
    height, width = (-frame.shape[0]) % 16, (-frame.shape[1]) % 16  # video codecs want multiples of 16
    return np.pad(frame, ((0, height), (0, width), (0, 0)), constant_values=255)


VIDEO_FORMATS = ("mp4", "gif")


def write_video(frames: list[np.ndarray], stem: Path, fps: int = 8, video_format: str = "mp4") -> Path:
    """Writes ``frames`` to ``stem.mp4``, or to ``stem.gif`` where asked or where no MP4 encoder is
    installed, and removes a video of the other format left at ``stem`` by an earlier call."""
    if video_format not in VIDEO_FORMATS:
        raise ValueError(f"video_format must be one of {VIDEO_FORMATS}, actual value: {video_format!r}")
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        video_format = "gif"
    path = stem.with_suffix(f".{video_format}")
    if video_format == "gif":
        iio.imwrite(path, np.stack(frames), duration=1000 / fps, loop=0)
    else:
        iio.imwrite(path, np.stack(frames), plugin="FFMPEG", fps=fps, codec="libx264")
    for other in VIDEO_FORMATS:
        if other != video_format:
            stem.with_suffix(f".{other}").unlink(missing_ok=True)
    return path
