"""Writing synthetic frames to disk: an H.264 / MPEG-4 Part 2 video through PyAV, or a folder of
JPEG frames named like EPIC-KITCHENS' (frame_0000000001.jpg is the first frame)."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path
from types import TracebackType

import av
import cv2
import numpy as np

CODECS = ("libx264", "mpeg4")


class VideoWriter:
    """Streams (H, W, 3) uint8 RGB frames into a yuv420p video at a constant frame rate.

    codec "libx264" uses `crf` (constant quality); "mpeg4" (the "mp4v" family) uses a target
    `bitrate` in bit/s (PyAV does not pass a qscale through). A keyframe at least every `gop_s`
    seconds, so that readers have to seek.

    `exact_gops` (libx264): closed GOPs of exactly round(gop_s * fps) frames, no scene-cut
    keyframes, a constant quantiser (`crf` used as the QP) and one thread, so each GOP is coded
    from its own frames alone: a video that starts at a GOP boundary of another one and holds the
    same frames from there decodes to the same pixels (the Ego4D layout's canonical clips)."""

    def __init__(self, path: str | Path, fps: float, width: int, height: int, codec: str = "libx264",
                 crf: int = 23, bitrate: int = 1_000_000, gop_s: float = 2.0, exact_gops: bool = False):
        if codec not in CODECS:
            raise ValueError(f"unknown codec {codec!r}; known: {', '.join(CODECS)}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.size = (width, height)
        self.n_frames = 0
        self._container = av.open(str(self.path), mode="w")
        rate = Fraction(fps).limit_denominator(1001)
        stream = self._container.add_stream(codec, rate=rate)
        assert isinstance(stream, av.VideoStream)  # CODECS are video codecs
        self._stream = stream
        self._stream.width, self._stream.height = width, height
        self._stream.pix_fmt = "yuv420p"
        gop = max(1, int(round(gop_s * fps)))
        self._stream.codec_context.gop_size = gop
        if codec == "libx264" and exact_gops:
            self._stream.options = {"qp": str(crf), "preset": "medium", "x264-params":
                                    f"keyint={gop}:min-keyint={gop}:scenecut=0:open-gop=0:threads=1"}
        elif exact_gops:
            raise ValueError("exact_gops needs codec libx264")
        elif codec == "libx264":
            self._stream.options = {"crf": str(crf), "preset": "medium"}
        else:
            self._stream.bit_rate = int(bitrate)

    def write(self, frame: np.ndarray) -> None:
        if frame.shape != (self.size[1], self.size[0], 3) or frame.dtype != np.uint8:
            raise ValueError(f"expected a ({self.size[1]}, {self.size[0]}, 3) uint8 frame, got "
                             f"{frame.shape} {frame.dtype}")
        vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24")
        for packet in self._stream.encode(vf):
            self._container.mux(packet)
        self.n_frames += 1

    def close(self) -> None:
        if self._container is None:
            return
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()
        self._container = None  # type: ignore[assignment]

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


class FrameFolderWriter:
    """Writes frame k (0-based, in call order) as `frame_{k + 1:010d}.jpg` (1-indexed, as EPIC)."""

    def __init__(self, folder: str | Path, quality: int = 85, pattern: str = "frame_{:010d}.jpg"):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.quality = quality
        self.pattern = pattern
        self.n_frames = 0

    def write(self, frame: np.ndarray) -> None:
        path = self.folder / self.pattern.format(self.n_frames + 1)
        ok = cv2.imwrite(str(path), frame[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        if not ok:
            raise OSError(f"could not write {path}")
        self.n_frames += 1

    def close(self) -> None:
        pass

    def __enter__(self) -> FrameFolderWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
