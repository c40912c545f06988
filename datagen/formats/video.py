"""MP4 files of camera frames through PyAV (FFmpeg's libraries): many episodes per file, one frame per
policy tick, frame k presented at k / fps seconds, so a frame's time is its index in the file over fps.

The codec is H.264 (libx264, yuv420p): every FFmpeg build decodes it, which LeRobot's decoders
(torchcodec, PyAV) rely on. Keyframes every `gop` frames (LeRobot's default is 2) keep random access
cheap; no B-frames, so decode order is presentation order. H.264 is lossy: `crf` sets the quality
(lower is closer to the source and larger).
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np

CODEC = "libx264"
PIX_FMT = "yuv420p"
DEFAULT_CRF = 18
DEFAULT_GOP = 2


def import_av():
    try:
        import av
    except ImportError:
        raise ValueError("video needs PyAV: pip install 'lcdp[lerobot-io]' (or: pip install av)") from None
    return av


class VideoWriter:
    """Frames (uint8 H x W x 3) appended to one MP4 file; `frames` counts them."""

    def __init__(self, path: Path, fps: int, *, crf: int = DEFAULT_CRF, gop: int = DEFAULT_GOP):
        av = import_av()
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fps, self.frames = int(fps), 0
        self._container = av.open(str(self.path), "w")
        self._stream = None
        self._options = {"crf": str(crf), "g": str(gop), "bf": "0"}
        self._av = av

    def _open_stream(self, height: int, width: int):
        stream = self._container.add_stream(CODEC, rate=self.fps, options=self._options)
        stream.width, stream.height, stream.pix_fmt = width, height, PIX_FMT
        stream.codec_context.time_base = Fraction(1, self.fps)
        return stream

    def write(self, frames: np.ndarray) -> None:
        frames = np.ascontiguousarray(frames, dtype=np.uint8)
        if self._stream is None:
            self._stream = self._open_stream(*frames.shape[1:3])
        for rgb in frames:
            frame = self._av.VideoFrame.from_ndarray(rgb, format="rgb24")
            frame.pts, frame.time_base = self.frames, Fraction(1, self.fps)
            for packet in self._stream.encode(frame):
                self._container.mux(packet)
            self.frames += 1

    def size(self) -> int:
        return self.path.stat().st_size if self.path.exists() else 0

    def close(self) -> None:
        if self._stream is not None:
            for packet in self._stream.encode():
                self._container.mux(packet)
        self._container.close()


def read_frames(path: Path, start: float, end: float, fps: int) -> np.ndarray:
    """The frames of `path` presented in [start, end) seconds, as uint8 N x H x W x 3."""
    av = import_av()
    first, last = round(start * fps), round(end * fps)
    frames = []
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        if first > 0:
            container.seek(int(start / stream.time_base), stream=stream, backward=True)
        for frame in container.decode(stream):
            index = round(float(frame.pts * stream.time_base) * fps)
            if index >= last:
                break
            if index >= first:
                frames.append(frame.to_ndarray(format="rgb24"))
    if len(frames) != last - first:
        raise ValueError(f"{path}: expected {last - first} frames in [{start}, {end}) s, decoded {len(frames)}")
    return np.stack(frames)


def stream_info(path: Path) -> dict:
    """The `video.*` entries LeRobot keeps in a video feature's `info` (read back from the file)."""
    av = import_av()
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        return {"video.height": stream.height, "video.width": stream.width,
                "video.codec": stream.codec.canonical_name,
                "video.pix_fmt": stream.pix_fmt, "video.is_depth_map": False, "video.fps": int(stream.base_rate),
                "video.channels": 3, "has_audio": bool(container.streams.audio)}
