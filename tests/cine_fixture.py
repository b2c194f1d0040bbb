"""A small Phantom cine written to the published file layout, for tests (pycine cannot write).

Layout (Vision Research, "Cine file format"): CINEFILEHEADER (44 bytes) | BITMAPINFOHEADER (40)
| SETUP (12432 bytes in this version) | tagged information blocks (optional) | image-offset
table (int64 per image) | per image an annotation block (uint32 AnnotationSize = 8 here, then
uint32 ImageSize) and the pixels, rows stored bottom-up: 8- or 16-bit little-endian words, one
per pixel (monochrome, or a Bayer mosaic with Compression = 2), or three per pixel in B, G, R
order (interpolated colour, 24/48 bits). The SETUP fields set here are at their published
offsets: FrameRate (uint32) 768, CFA (uint32) 808, RealBPP (uint32) 896, BlackLevel 5732 and
WhiteLevel 5736 (uint32); Length (uint16) 142 holds the SETUP size. A tagged block is uint32
BlockSize (with its 8-byte head), uint16 Type, uint16 Reserved, then the data: type 1002 one
TIME64 per image, type 1003 one uint32 exposure per image (fractions of 2**-32 s). TIME64 and
the header's TriggerTime (bytes 36-43) are uint32 fractions of 2**-32 s then uint32 seconds.
"""

from __future__ import annotations

import struct

import numpy as np

SETUP_SIZE = 12432
_FRAME_RATE, _CFA, _REAL_BPP, _BLACK, _WHITE, _LENGTH = 768, 808, 896, 5732, 5736, 142


def _time64(t: float) -> int:
    seconds = int(np.floor(t))
    fraction = min(int(round((t - seconds) * 2.0 ** 32)), 2 ** 32 - 1)
    return (seconds << 32) | fraction


def _block(kind: int, payload: bytes) -> bytes:
    return struct.pack("<IHH", 8 + len(payload), kind, 0) + payload


def write_cine(path, frames, *, fps=5000, real_bpp=12, first_image_no=-3,
               white_level=None, black_level=0, bit_count=None, compression=0, cfa=0,
               times=None, exposures=None, trigger_time=1_780_000_000.25) -> None:
    """Write ``frames`` as a cine: ``(n, H, W)`` integer samples (monochrome, or a Bayer
    mosaic with ``compression=2`` and ``cfa`` 3/4) or ``(n, H, W, 3)`` RGB, top row first.

    ``bit_count`` is the BITMAPINFOHEADER's bits per pixel (default 16, or 48 for RGB; 8 and
    24 store bytes). ``times`` (seconds from the trigger, one per image) and ``exposures`` (s)
    add the tagged time-only and exposure-only blocks; ``trigger_time`` is the header's
    TriggerTime (seconds since 1970).
    """
    frames = np.asarray(frames)
    rgb = frames.ndim == 4
    n, h, w = frames.shape[:3]
    if bit_count is None:
        bit_count = 48 if rgb else 16
    word = "u1" if bit_count in (8, 24) else "<u2"
    image_bytes = w * h * bit_count // 8
    off_setup = 44 + 40
    blocks = b""
    trig = _time64(trigger_time)
    if times is not None:       # in units of 2**-32 s from the trigger, added as integers
        blocks += _block(1002, struct.pack(f"<{n}Q", *[trig + int(round(t * 2.0 ** 32))
                                                      for t in times]))
    if exposures is not None:
        blocks += _block(1003, struct.pack(f"<{n}I", *[int(round(e * 2.0 ** 32))
                                                      for e in exposures]))
    off_offsets = off_setup + SETUP_SIZE + len(blocks)
    first_image = off_offsets + 8 * n
    offsets = [first_image + k * (8 + image_bytes) for k in range(n)]
    cfh = struct.pack("<2sHHHiIiIIIIII", b"CI", 44, compression, 1, first_image_no, n,
                      first_image_no, n, 44, off_setup, off_offsets, trig & 0xFFFFFFFF,
                      trig >> 32)
    bmi = struct.pack("<IiiHHIIiiII", 40, w, h, 1, bit_count, 0, image_bytes, 0, 0, 0, 0)
    setup = bytearray(SETUP_SIZE)
    struct.pack_into("<H", setup, _LENGTH, SETUP_SIZE)
    struct.pack_into("<I", setup, _FRAME_RATE, int(fps))
    struct.pack_into("<I", setup, _CFA, int(cfa))
    struct.pack_into("<I", setup, _REAL_BPP, int(real_bpp))
    struct.pack_into("<I", setup, _BLACK, int(black_level))
    struct.pack_into("<I", setup, _WHITE, (1 << real_bpp) - 1 if white_level is None
                     else int(white_level))
    with open(path, "wb") as f:
        f.write(cfh)
        f.write(bmi)
        f.write(bytes(setup))
        f.write(blocks)
        f.write(struct.pack(f"<{n}q", *offsets))
        for frame in frames:
            stored = frame[::-1, :, ::-1] if rgb else frame[::-1]
            f.write(struct.pack("<II", 8, image_bytes))
            f.write(np.ascontiguousarray(stored).astype(word).tobytes())
