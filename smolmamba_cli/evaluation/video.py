"""MP4 files of rollouts, written frame by frame with PyAV (lerobot's dependency) so that a long
rollout never holds its frames in memory, and moved into place only when complete."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

FPS = 20  # LIBERO's control frequency: the video plays in real time


def video_name(
    label: str, seed: int, suite: str, task_id: int, trial: int, horizon: int, delay: int = 0, execution: str = "sync"
) -> str:
    cell = "" if execution == "sync" else f"_{execution}_d{delay}"  # sync names stay as they were
    return f"{label}_seed{seed}_{suite}_task{task_id}_trial{trial}_N{horizon}{cell}.mp4"


class VideoWriter:
    """`add(frame)` HxWx3 uint8 frames, then `close()`; `abort()` drops the partial file."""

    def __init__(self, path: str | os.PathLike, fps: int = FPS):
        self.path = Path(path)
        self._tmp = self.path.with_name(f".{self.path.name}.partial")
        self._fps = fps
        self._container = None
        self._stream = None

    def add(self, frame: np.ndarray) -> None:
        import av

        if self._container is None:
            self._container = av.open(str(self._tmp), mode="w", format="mp4")
            self._stream = self._container.add_stream("libx264", rate=self._fps)
            # yuv420p needs even sizes; both cameras are square and even in practice.
            self._stream.height, self._stream.width = frame.shape[0] // 2 * 2, frame.shape[1] // 2 * 2
            self._stream.pix_fmt = "yuv420p"
        frame = np.ascontiguousarray(frame[: self._stream.height, : self._stream.width])
        for packet in self._stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
            self._container.mux(packet)

    def close(self) -> None:
        if self._container is None:
            return
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()
        self._container = None
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        if self._container is not None:
            self._container.close()
            self._container = None
        self._tmp.unlink(missing_ok=True)
