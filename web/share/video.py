"""A run's video: the frames of :mod:`web.share.frames`, encoded with PyAV (FFmpeg's
libraries, shipped in its wheels: no system ffmpeg).

MP4 is H.264 (``libx264``, yuv420p, ``+faststart`` so a browser plays it while it loads);
WebM is VP9 (``libvpx-vp9``, yuv420p, constant quality, its fastest "realtime" setting: the
frames are flat drawings, which VP9 keeps small even so); GIF is FFmpeg's GIF encoder on
8-bit frames, every frame indexed into one palette made by Pillow from frames at the
window's start, middle and end (so the palette holds the funnel's colours as they change
and the red of a divergence), without dithering, which would make every frame differ and
the file large.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from fractions import Fraction
from pathlib import Path
from typing import cast

import av
import numpy as np
from PIL import Image

from web.share.frames import FrameDrawer
from web.share.source import Shared, VideoOptions, t_end

#: ``progress(frames done, frames in all)``
Progress = Callable[[int, int], None]

MEDIA_TYPES = {"mp4": "video/mp4", "webm": "video/webm", "gif": "image/gif"}
#: the encoder of each video format and its options (GIF's is set up apart: a palette)
ENCODERS = {
    "mp4": ("libx264", {"crf": "23", "preset": "veryfast"}),
    "webm": ("libvpx-vp9", {"crf": "32", "b": "0", "deadline": "realtime", "cpu-used": "8", "row-mt": "1"}),
}


def frame_times(shared: Shared, options: VideoOptions) -> np.ndarray:
    """The simulated time of each frame of the video ``options`` ask for."""
    return options.times(t_end(shared))


def _palette(drawer: FrameDrawer, times: np.ndarray) -> Image.Image:
    """One 256-colour palette (a "P" image) for every frame of a GIF."""
    picks = sorted({float(times[0]), float(times[len(times) // 2]), float(times[-1])})
    strip = np.concatenate([drawer.draw(t) for t in picks], axis=0)
    # 255 colours: the last entry is left transparent (see _argb)
    return Image.fromarray(strip).quantize(255, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)


def _argb(palette: Image.Image) -> np.ndarray:
    """A "P" image's palette as the (256, 4) array of A, R, G, B PyAV's pal8 frames take."""
    rgb = np.zeros((256, 3), dtype=np.uint8)
    raw = np.frombuffer(bytes(palette.getpalette() or []), dtype=np.uint8)[: 256 * 3].reshape(-1, 3)
    rgb[: len(raw)] = raw
    alpha = np.full(256, 255, np.uint8)
    # an entry no pixel uses, transparent: with one, FFmpeg's encoder writes a pixel that
    # has not changed since the last frame as transparent (its "transdiff"), so a frame
    # costs what changed in it; without, every frame is stored whole
    alpha[255] = 0
    # columns A, R, G, B (PyAV packs each entry into FFmpeg's native-endian 0xAARRGGBB)
    return np.ascontiguousarray(np.c_[alpha, rgb[:, 0], rgb[:, 1], rgb[:, 2]])


def render_video(shared: Shared, options: VideoOptions, path: Path, progress: Progress | None = None) -> int:
    """Draw and encode the video ``options`` ask for into ``path`` (written whole, then
    renamed into place: a reader never sees half a file); its number of frames."""
    times = frame_times(shared, options)
    a, b = options.window(t_end(shared))
    drawer = FrameDrawer(shared, options.width, options.height, a, b, options.speed)
    part = path.with_name(path.name + f".part{os.getpid()}")
    rate = Fraction(options.fps).limit_denominator(1001)
    try:
        mux = {"movflags": "+faststart"} if options.format == "mp4" else {}
        with av.open(str(part), mode="w", format=options.format, options=mux) as container:
            if options.format in ENCODERS:
                codec, codec_options = ENCODERS[options.format]
                stream = cast(av.VideoStream, container.add_stream(codec, rate=rate, options=codec_options))
                stream.pix_fmt = "yuv420p"
            else:
                stream = container.add_stream("gif", rate=rate)
                stream.pix_fmt = "pal8"
                palette = _palette(drawer, times)
                argb = _argb(palette)
            stream.width, stream.height = options.width, options.height
            for k, t in enumerate(times):
                image = drawer.draw(float(t))
                if options.format in ENCODERS:
                    frame = av.VideoFrame.from_ndarray(image, format="rgb24")
                else:
                    indexed = Image.fromarray(image).quantize(palette=palette, dither=Image.Dither.NONE)
                    pair = (np.asarray(indexed), argb)  # pal8: indices and their palette
                    frame = av.VideoFrame.from_ndarray(pair, format="pal8")  # type: ignore[arg-type]
                frame.pts = k
                frame.time_base = 1 / rate
                for packet in stream.encode(frame):
                    container.mux(packet)
                if progress is not None:
                    progress(k + 1, len(times))
            for packet in stream.encode():
                container.mux(packet)
        part.replace(path)
    finally:
        drawer.close()
        part.unlink(missing_ok=True)
    return len(times)
