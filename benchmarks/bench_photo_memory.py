"""Peak memory of reading a 12 MP photo as a frame: ``read_image`` against the plain path
(``images.read_color`` then a ``Frame`` with a full NaN depth), as a ratio (issue 19).

Run: ``.venv/bin/python benchmarks/bench_photo_memory.py`` (tracemalloc counts NumPy's buffers).
"""

from __future__ import annotations

import sys
import tempfile
import tracemalloc
from pathlib import Path

import numpy as np


def _peak(fn) -> float:
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 2**20


def main(width: int = 4000, height: int = 3000) -> None:
    from PIL import Image

    from femtools.geometry.camera import Camera
    from femtools.rgbd.frame import Frame
    from femtools.rgbd.images import read_color
    from femtools.rgbd.photos import read_image

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "big.jpg"
        small = (np.random.default_rng(0).random((300, 400, 3)) * 255).astype(np.uint8)
        Image.fromarray(small).resize((width, height)).save(path, quality=90)
        cam = Camera(fx=3000, fy=3000, cx=(width - 1) / 2, cy=(height - 1) / 2, width=width, height=height)

        def plain():
            return Frame(rgb=read_color(path), depth=np.full((height, width), np.nan), color_camera=cam,
                         depth_camera=cam)

        ours, base = _peak(lambda: read_image(path)), _peak(plain)
    arrays = width * height * 4 * 8 / 2**20
    print(f"{width}x{height} JPEG: read_image peak {ours:.0f} MiB, read_color + Frame {base:.0f} MiB "
          f"(ratio {ours / base:.2f}); the frame's own rgb + depth {arrays:.0f} MiB", file=sys.stdout)


if __name__ == "__main__":
    main()
