"""Frames of an MP4 (e.g. from `psc play --video`) side by side as one PNG, for docs.

    .venv/bin/python scripts/video_strip.py VIDEO.mp4 OUT.png --times 1,3,5,7.8 [--cols 2] [--scale 0.5]

Frames are picked at the given times (seconds) and laid out in a grid of `--cols` columns, each
scaled by `--scale`.
"""

from __future__ import annotations

import argparse

import imageio_ffmpeg
import numpy as np
from PIL import Image


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("video")
    ap.add_argument("out")
    ap.add_argument("--times", default="1,3,5,7")
    ap.add_argument("--cols", type=int, default=2)
    ap.add_argument("--scale", type=float, default=0.5)
    args = ap.parse_args()
    reader = imageio_ffmpeg.read_frames(args.video)
    meta = next(reader)
    width, height = meta["size"]
    wanted = {int(round(float(t) * meta["fps"])) - 1: float(t) for t in args.times.split(",")}
    picked = {}
    for i, raw in enumerate(reader):
        if i in wanted:
            picked[i] = np.frombuffer(raw, np.uint8).reshape(height, width, 3)
    missing = sorted(set(wanted) - set(picked))
    if missing:
        raise SystemExit(f"{args.video} has no frames at {[wanted[i] for i in missing]} s")
    w, h = int(width * args.scale), int(height * args.scale)
    tiles = [Image.fromarray(picked[i]).resize((w, h), Image.LANCZOS) for i in sorted(picked)]
    rows = -(-len(tiles) // args.cols)
    sheet = Image.new("RGB", (w * min(args.cols, len(tiles)), h * rows), "white")
    for k, tile in enumerate(tiles):
        sheet.paste(tile, ((k % args.cols) * w, (k // args.cols) * h))
    sheet.save(args.out, optimize=True)


if __name__ == "__main__":
    main()
