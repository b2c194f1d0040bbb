"""Read speed of every video format batbench reads: sequential and random-access frames/s.

Run: ``.venv/bin/python benchmarks/video_read_speed.py [--size W H] [--frames N] [--repeats R]``.

For each format one file of ``N`` frames of ``W x H`` 12-bit-like content (a textured
background with moving blobs, so codecs have real work) is written to a temporary folder —
Phantom ``.cine`` built to the published layout (tests/cine_fixture.py; 12-bit in 16, 8-bit
and a 12-bit Bayer mosaic), Photron ``.mraw``
(16-bit, by pyMRAW) and 12-bit packed, FFV1 ``.mkv``, MJPG ``.avi``, MPEG-4 ``.mp4`` and a PNG
folder — and read through :func:`batbench.io.open_frames` (the reader a sequence uses),
frames as the features get them (uint8 by the bit-depth rule). Sequential: frames 0..N-1 in
order; random: a fixed random permutation. Each is repeated ``R`` times on a fresh reader;
the table gives the median frames/s and the spread (min-max) over the repeats. A measurement,
not a test: it asserts nothing about timing.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from batbench.io import open_frames, write_image_folder

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from cine_fixture import write_cine  # noqa: E402  (the test fixture: pycine cannot write)


def content(n, w, h, seed=0):
    """``(n, h, w)`` 12-bit frames: smooth texture plus moving bright blobs and sensor noise."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    base = 900 + 300 * np.sin(xx / 37.0) * np.cos(yy / 23.0)
    out = np.empty((n, h, w), dtype=np.uint16)
    for k in range(n):
        img = base.copy()
        for j in range(6):
            cx = (w * (0.1 + 0.15 * j) + 7 * k) % w
            cy = h * (0.3 + 0.4 * np.sin(0.1 * k + j))
            img += 2500 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / 40.0)
        img += rng.normal(0, 20, img.shape)
        out[k] = np.clip(img, 0, 4095).astype(np.uint16)
    return out


def pack12(frames):
    v = frames.reshape(-1, 2).astype(np.uint16)
    return np.stack([v[:, 0] >> 4, ((v[:, 0] & 0xF) << 4) | (v[:, 1] >> 8), v[:, 1] & 0xFF],
                    axis=1).astype(np.uint8).tobytes()


def write_all(folder: Path, frames12: np.ndarray) -> dict[str, Path]:
    import pyMRAW

    n, h, w = frames12.shape
    frames8 = (frames12 >> 4).astype(np.uint8)
    files = {}
    write_cine(folder / "cam.cine", frames12, fps=1000, real_bpp=12)
    files["Phantom .cine (12-bit in 16, pycine)"] = folder / "cam.cine"
    write_cine(folder / "cam8.cine", frames8, fps=1000, real_bpp=8, bit_count=8)
    files["Phantom .cine 8-bit (by hand)"] = folder / "cam8.cine"
    bayer = frames12.copy()
    bayer[:, 0::2, 1::2] = frames12[:, 0::2, 1::2] // 3     # a GBRG mosaic: B and R darker
    bayer[:, 1::2, 0::2] = frames12[:, 1::2, 0::2] // 2
    write_cine(folder / "bayer.cine", bayer, fps=1000, real_bpp=12, compression=2, cfa=3)
    files["Phantom .cine Bayer 12-bit (pycine, OpenCV demosaic)"] = folder / "bayer.cine"
    _m, cih = pyMRAW.save_mraw(frames12, str(folder / "m16.cih"), bit_depth=16)
    files["Photron .mraw 16-bit (pyMRAW)"] = Path(cih)
    _m, cih = pyMRAW.save_mraw(frames12, str(folder / "m12.cih"), bit_depth=16)
    Path(cih).write_text(Path(cih).read_text().replace("Color Bit : 16", "Color Bit : 12"))
    (folder / "m12.mraw").write_bytes(pack12(frames12))
    files["Photron .mraw 12-bit packed (pyMRAW)"] = Path(cih)
    for name, ext, fourcc in [("FFV1 .mkv (OpenCV)", "mkv", "FFV1"),
                              ("MJPG .avi (OpenCV)", "avi", "MJPG"),
                              ("MPEG-4 .mp4 (OpenCV)", "mp4", "mp4v")]:
        path = folder / f"v.{ext}"
        writer = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*fourcc),
                                 100, (w, h), isColor=False)
        for f in frames8:
            writer.write(f)
        writer.release()
        files[name] = path
    write_image_folder(folder / "png", frames8, compression=9)
    files["PNG folder (OpenCV)"] = folder / "png"
    return files


def _fps(path, order) -> float:
    reader = open_frames(path)
    start = time.perf_counter()
    for k in order:
        reader.read(int(k))
    elapsed = time.perf_counter() - start
    reader.close()
    return len(order) / elapsed


def measure(files: dict[str, Path], n: int, repeats: int, seed: int = 0) -> list[dict]:
    order_random = np.random.default_rng(seed).permutation(n)
    rows = []
    for name, path in files.items():
        seq = [_fps(path, range(n)) for _ in range(repeats)]
        rnd = [_fps(path, order_random) for _ in range(repeats)]
        rows.append({"format": name, "sequential": seq, "random": rnd})
    return rows


def _fmt(v) -> str:
    return f"{np.median(v):.0f} ({min(v):.0f}-{max(v):.0f})"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, nargs=2, default=(1024, 1024), metavar=("W", "H"))
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--only", metavar="TEXT",
                   help="measure only the formats whose name contains TEXT (e.g. .cine)")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    w, h = args.size
    frames = content(args.frames, w, h)
    with tempfile.TemporaryDirectory() as tmp:
        files = write_all(Path(tmp), frames)
        if args.only:
            files = {k: v for k, v in files.items() if args.only in k}
        rows = measure(files, args.frames, args.repeats)
    print(f"{args.frames} frames of {w}x{h}, median (min-max) frames/s over {args.repeats} "
          "repeats")
    print("| format | sequential frames/s | random-access frames/s |")
    print("|---|---|---|")
    for r in rows:
        print(f"| {r['format']} | {_fmt(r['sequential'])} | {_fmt(r['random'])} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
