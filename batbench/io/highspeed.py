"""High-speed camera files behind the lazy random-access frame interface of
:mod:`batbench.io.video`: Phantom ``.cine`` (through ``pycine``) and Photron ``.mraw`` with its
``.cih``/``.cihx`` header (through ``pyMRAW``).

**The bit-depth rule** (one rule for every file): a file stores samples of an *effective* bit
depth ``b`` (8, 10, 12, 14 or 16; a 12-bit sensor in 16-bit words is ``b = 12``). The features
take 8-bit frames, made by keeping the top 8 of the ``b`` bits, ``v8 = v >> (b - 8)``: the
sensor's full scale is 255, nothing is stretched, and nothing can clip — a sample above
``2**b - 1`` means the file's declared depth is wrong, and is a :class:`SequenceError` naming
the file (checked on the first and last frame when opening, and on every frame read), never
a silent clip. ``read_raw(i)`` gives the samples themselves (uint16, ``0 .. 2**b - 1``).
Dark footage therefore stays dark (no automatic gain): a gain is a choice for the user, made
visible, not one made here.

Timing: ``fps`` is the file's recorded frame rate, ``first_frame_number`` the number of its
first frame relative to the trigger (Phantom ``FirstImageNo``, Photron ``Start Frame``;
negative when frames were kept from before the trigger) and ``trigger_index`` the 0-based index
of the trigger frame in the file (``None`` when the trigger lies outside it);
``timestamps()`` are seconds from the trigger. :func:`batbench.io.open_sequence` checks the
recorded frame rate against ``sequence.toml`` and can align cameras on their triggers.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from batbench.errors import SequenceError

__all__ = ["CineFrames", "MrawFrames", "OffsetFrames", "HIGHSPEED_SUFFIXES", "to_8bit",
           "check_bit_depth"]

HIGHSPEED_SUFFIXES = (".cine", ".cih", ".cihx")


def to_8bit(raw: np.ndarray, bit_depth: int, path) -> np.ndarray:
    """The bit-depth rule: ``raw >> (bit_depth - 8)`` as uint8, after checking the range.

    Parameters
    ----------
    raw : (H, W) integer ndarray
        Samples of ``bit_depth`` effective bits.
    bit_depth : int
        8 to 16.
    path : path
        For the error message.

    Raises
    ------
    SequenceError
        A sample above ``2**bit_depth - 1``: the declared depth is wrong.
    """
    check_bit_depth(raw, bit_depth, path)
    return np.ascontiguousarray((raw >> (bit_depth - 8)).astype(np.uint8))


def check_bit_depth(raw: np.ndarray, bit_depth: int, path) -> None:
    """Raise :class:`SequenceError` naming ``path`` if a sample exceeds ``2**bit_depth - 1``."""
    top = int(raw.max()) if raw.size else 0
    if top > (1 << bit_depth) - 1:
        raise SequenceError(f"{path}: a sample of {top} does not fit the file's declared "
                            f"{bit_depth}-bit depth (max {(1 << bit_depth) - 1}): the header's "
                            "bit depth is wrong; fix it (e.g. the camera software's export) "
                            "rather than letting batbench clip")


class _RawFrames:
    """Shared read/read_raw/len/close of the high-speed readers (subclasses: ``_raw(i)``)."""

    path: Path
    n_frames: int
    size: tuple[int, int]
    bit_depth: int
    fps: float
    first_frame_number: int

    @property
    def trigger_index(self) -> int | None:
        """Index of the trigger frame (number 0) in the file, or None if outside it."""
        k = -int(self.first_frame_number)
        return k if 0 <= k < self.n_frames else None

    def timestamps(self) -> np.ndarray:
        """``(n_frames,)`` seconds from the trigger (from the recorded rate and frame numbers)."""
        return (self.first_frame_number + np.arange(self.n_frames)) / float(self.fps)

    def _check_index(self, index: int) -> int:
        index = int(index)
        if not 0 <= index < self.n_frames:
            raise IndexError(f"{self.path}: frame {index} out of range 0..{self.n_frames - 1}")
        return index

    def read_raw(self, index: int) -> np.ndarray:
        """Frame ``index`` as its ``(H, W)`` uint16 samples (``0 .. 2**bit_depth - 1``)."""
        return self._raw(self._check_index(index))

    def read(self, index: int) -> np.ndarray:
        """Frame ``index`` (0-based) as ``(H, W)`` uint8 by the module's bit-depth rule."""
        return to_8bit(self.read_raw(index), self.bit_depth, self.path)

    def _check_ends(self) -> None:
        for k in sorted({0, self.n_frames - 1}):
            self.read(k)

    def __len__(self) -> int:
        return self.n_frames

    def close(self) -> None:
        """Release the file (reopened on the next read)."""

    def __repr__(self) -> str:
        return (f"{type(self).__name__}({str(self.path)!r}, n_frames={self.n_frames}, "
                f"size={self.size}, bit_depth={self.bit_depth}, fps={self.fps:g})")


# --------------------------------------------------------------------------------------------
# Phantom cine
# --------------------------------------------------------------------------------------------


_CFA_PATTERNS = {3: "gbrg", 4: "rggb"}
"""Phantom ``SETUP.CFA`` codes of Bayer sensors (CFA_BAYER "gb/rg", CFA_BAYERFLIP "rg/gb"),
as the 2 x 2 pattern of the image's top-left corner once read top row first (pycine's
reading, ``pycine.color``)."""

_OPENCV_BAYER_TO_GRAY = {"gbrg": "COLOR_BayerGR2GRAY", "rggb": "COLOR_BayerBG2GRAY"}
"""OpenCV names Bayer patterns by the second row's second and third pixels: its ``BayerGR``
is the GBRG mosaic and ``BayerBG`` RGGB (checked in the tests on a mosaicked colour image)."""

_TIME_ONLY_BLOCK, _EXPOSURE_ONLY_BLOCK, _RANGE_DATA_BLOCK = 1002, 1003, 1004
"""Tagged-information block types of a cine (Vision Research, "Cine file format"). Its TIME64
is uint32 fractions of 2**-32 s then uint32 seconds since 1970: one uint64 of 2**-32 s."""



class CineFrames(_RawFrames):
    """Lazy random access to a Phantom ``.cine`` file (header and image offsets by ``pycine``).

    The header, setup and image-offset table are read once with ``pycine.file.read_header``.
    16-bit and packed 10-bit monochrome frames (and 16-bit Bayer mosaics) are converted by
    ``pycine.raw.create_raw_array``, which applies the file's black and white levels, unpacks
    10-bit data and flips Phantom's bottom-up rows, so such a frame comes back as pycine gives
    it. pycine cannot read 8-bit, 8-bit Bayer or interpolated-colour (24/48-bit BGR) images;
    those are read here the same way by hand (``uint8``/``uint16`` words, rows flipped, BGR
    reversed to RGB, the same black/white-level map). The effective depth is the setup's
    ``RealBPP`` (12 for packed 10-bit files: pycine linearises them to 12 bits).

    **Colour** (``colour`` attribute): ``"mono"``; ``"bayer-gbrg"``/``"bayer-rggb"`` — an
    uninterpolated sensor mosaic (header ``Compression = 2``, ``SETUP.CFA`` 3 or 4), whose
    ``read_raw`` is the mosaic and ``read`` its luminance, demosaicked by OpenCV
    (``0.299 R + 0.587 G + 0.114 B``, bilinear); ``"rgb"`` — interpolated colour, ``read_raw``
    ``(H, W, 3)`` RGB and ``read`` the same luminance. The bit-depth rule applies to the
    luminance after the raw samples were checked against the depth.

    **Timestamps**: when the file has the tagged "time only" block (one TIME64 per image),
    :meth:`timestamps` gives those, in seconds from the header's ``TriggerTime``
    (``timestamps_source == "file"``); otherwise they come from the frame rate and frame
    numbers (``"frame rate"``). The "exposure only" block gives :attr:`exposures` (s), else
    None. (pycine reads neither block; they are walked here from the end of the setup to the
    image-offset table, as the format documents.)

    Raises
    ------
    SequenceError
        Naming the file: missing, not a cine (no ``CI`` signature), no images, a pixel format
        outside those above (JPEG-compressed, packed colour, an unknown CFA), a bit depth
        outside 8..16 or above the container, a damaged tagged block, or truncated (an image
        offset or image beyond the end of the file).
    """

    def __init__(self, path):
        from pycine.file import read_header

        self.path = Path(path)
        if not self.path.is_file():
            raise SequenceError(f"{self.path}: cine file not found")
        with open(self.path, "rb") as f:
            sig = f.read(2)
        if sig != b"CI":
            raise SequenceError(f"{self.path}: not a Phantom cine file (no 'CI' signature)")
        file_size = self.path.stat().st_size
        with open(self.path, "rb") as f:
            head = f.read(44)
        if len(head) < 44:
            raise SequenceError(f"{self.path}: truncated cine: {len(head)} bytes, not even its "
                                "44-byte file header")
        # pycine reads the offset table whole: check it fits the file before it allocates it
        image_count, = struct.unpack_from("<I", head, 20)
        off_offsets, = struct.unpack_from("<I", head, 32)
        if off_offsets + 8 * image_count > file_size:
            raise SequenceError(f"{self.path}: truncated or damaged cine: the header's table of "
                                f"{image_count} image offsets at byte {off_offsets} runs past "
                                f"the end of the {file_size}-byte file")
        try:
            header = read_header(str(self.path))
        except (struct.error, ValueError, OSError) as exc:
            raise SequenceError(f"{self.path}: truncated or damaged cine header ({exc})") \
                from None
        self._header = header
        cfh, bmi, setup = header["cinefileheader"], header["bitmapinfoheader"], header["setup"]
        self.n_frames = int(cfh.ImageCount)
        if self.n_frames <= 0:
            raise SequenceError(f"{self.path}: the cine holds no images")
        self.size = (int(bmi.biWidth), abs(int(bmi.biHeight)))
        self._packed = bool(bmi.biCompression)
        if min(self.size) <= 0 or (self._packed and self.size[0] * self.size[1] % 4):
            raise SequenceError(f"{self.path}: a damaged bitmap header: image size "
                                f"{self.size[0]} x {self.size[1]}"
                                + (" (packed 10-bit images hold a multiple of 4 pixels)"
                                   if self._packed else ""))
        bit_count = int(bmi.biBitCount)
        self.colour = self._colour(int(cfh.Compression), bit_count, int(setup.CFA))
        self.bit_depth = 12 if self._packed else int(setup.RealBPP)
        container = 12 if self._packed else (8 if bit_count in (8, 24) else 16)
        if not 8 <= self.bit_depth <= container:
            raise SequenceError(f"{self.path}: setup RealBPP = {setup.RealBPP}, not a bit "
                                f"depth in 8..{container} for its {bit_count}-bit pixels")
        self.fps = float(setup.FrameRate)
        self.first_frame_number = int(cfh.FirstImageNo)
        self._offsets = np.asarray(header["pImage"], dtype=np.int64)
        self._frame_bytes = (self.size[0] * self.size[1] * 10 // 8 if self._packed
                             else self.size[0] * self.size[1] * bit_count // 8)
        table_end = int(cfh.OffImageOffsets) + 8 * self.n_frames
        if int(self._offsets.min()) < table_end:
            raise SequenceError(f"{self.path}: a damaged image-offset table (an image at byte "
                                f"{int(self._offsets.min())}, inside the header that ends at "
                                f"byte {table_end})")
        last_end = int(self._offsets.max()) + 8 + self._frame_bytes
        if last_end > file_size:
            raise SequenceError(f"{self.path}: truncated cine: its last image ends at byte "
                                f"{last_end} but the file has {file_size} bytes (an "
                                "interrupted copy or download?)")
        self._times, self.exposures = self._tagged_blocks(cfh, setup)
        self._check_ends()

    def _colour(self, compression: int, bit_count: int, cfa: int) -> str:
        if self._packed:
            if compression == 0:
                return "mono"
        elif compression == 0 and bit_count in (8, 16):
            # Compression 0 ("CC_RGB") with one sample a pixel is grey, whatever the sensor
            return "mono"
        elif compression == 0 and bit_count in (24, 48):
            return "rgb"
        elif compression == 2 and bit_count in (8, 16) and cfa in _CFA_PATTERNS:
            return "bayer-" + _CFA_PATTERNS[cfa]
        raise SequenceError(f"{self.path}: a cine with Compression {compression}, "
                            f"{bit_count}-bit pixels and CFA code {cfa}: batbench reads "
                            "monochrome (8/16-bit, packed 10-bit), Bayer mosaics (CFA 3, 4; "
                            "8/16-bit) and interpolated colour (24/48-bit); re-save the cine "
                            "uncompressed from the Phantom software")

    def _tagged_blocks(self, cfh, setup) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The image times (s from the trigger) and exposures (s) of the tagged blocks."""
        pos = int(cfh.OffSetup) + int(setup.Length)
        end = int(cfh.OffImageOffsets)
        times = exposures = None
        with open(self.path, "rb") as f:
            while pos + 8 <= end:
                f.seek(pos)
                size, kind, _reserved = struct.unpack("<IHH", f.read(8))
                if size < 8 or pos + size > end:
                    raise SequenceError(f"{self.path}: a damaged tagged block at byte {pos} "
                                        f"(size {size}, type {kind}) runs past the image-offset "
                                        f"table at byte {end}")
                if kind == _RANGE_DATA_BLOCK:       # the format: stop reading blocks here
                    break
                if kind in (_TIME_ONLY_BLOCK, _EXPOSURE_ONLY_BLOCK):
                    word = np.dtype("<u8" if kind == _TIME_ONLY_BLOCK else "<u4")
                    raw = f.read(size - 8)
                    data = np.frombuffer(raw[:len(raw) // word.itemsize * word.itemsize],
                                         dtype=word)
                    if data.size < self.n_frames:
                        raise SequenceError(f"{self.path}: the tagged block of type {kind} "
                                            f"holds {data.size} values for {self.n_frames} "
                                            "images")
                    data = data[:self.n_frames]
                    if kind == _TIME_ONLY_BLOCK:
                        # seconds and fractions subtracted as integers before the division:
                        # float seconds since 1970 would keep only 0.2 us
                        secs = (data >> np.uint64(32)).astype(np.int64) - \
                            int(cfh.TriggerTime.seconds)
                        frac = (data & np.uint64(0xFFFFFFFF)).astype(np.int64) - \
                            int(cfh.TriggerTime.fractions)
                        times = secs + frac / 2.0 ** 32
                    else:
                        exposures = data.astype(float) / 2.0 ** 32
                pos += size
        if times is not None and np.any(np.diff(times) <= 0):
            k = int(np.argmax(np.diff(times) <= 0))
            raise SequenceError(f"{self.path}: the image times are not increasing (image {k} "
                                f"at {times[k]:.9f} s, image {k + 1} at {times[k + 1]:.9f} s): "
                                "a damaged time block")
        return times, exposures

    @property
    def timestamps_source(self) -> str:
        """``"file"`` (the cine's time block) or ``"frame rate"``."""
        return "file" if self._times is not None else "frame rate"

    def timestamps(self) -> np.ndarray:
        """``(n_frames,)`` seconds from the trigger: the file's image times where it has them,
        else from the recorded frame rate and frame numbers."""
        if self._times is not None:
            return self._times.copy()
        return super().timestamps()

    def _raw(self, index: int) -> np.ndarray:
        from pycine.raw import create_raw_array

        with open(self.path, "rb") as f:
            f.seek(int(self._offsets[index]))
            head = f.read(4)
            annotation_size = struct.unpack("<I", head)[0] if len(head) == 4 else 0
            if annotation_size < 8:
                raise SequenceError(f"{self.path}: frame {index}: a damaged image header "
                                    f"(annotation size {annotation_size} bytes, at least 8)")
            f.seek(annotation_size - 8, 1)
            head = f.read(4)
            image_size = struct.unpack("<I", head)[0] if len(head) == 4 else 0
            data = f.read(image_size)
        if len(data) != image_size or image_size < self._frame_bytes:
            raise SequenceError(f"{self.path}: frame {index} is truncated ({len(data)} of "
                                f"{max(image_size, self._frame_bytes)} bytes)")
        if self._packed:
            return np.ascontiguousarray(create_raw_array(data[:self._frame_bytes],
                                                         self._header))
        setup = self._header["setup"]
        word = "<u2" if int(self._header["bitmapinfoheader"].biBitCount) in (16, 48) else "u1"
        samples = np.frombuffer(data[:self._frame_bytes], dtype=word)
        # pycine maps [BlackLevel, WhiteLevel] with np.interp, which clamps: a sample above
        # the white level would be clipped silently, so check the samples themselves first
        top = int(samples.max())
        white = int(setup.WhiteLevel)
        if top > white:
            raise SequenceError(f"{self.path}: frame {index} has a sample of {top} above "
                                f"the file's white level {white} (RealBPP "
                                f"{self.bit_depth}): the header's bit depth is wrong")
        if word == "<u2" and self.colour != "rgb":
            return np.ascontiguousarray(create_raw_array(data[:self._frame_bytes], self._header))
        # what pycine does for 16-bit monochrome, for the layouts it cannot read
        w, h = self.size
        shape = (h, w, 3) if self.colour == "rgb" else (h, w)
        raw = samples.reshape(shape)[::-1]
        if self.colour == "rgb":
            raw = raw[..., ::-1]                                  # stored BGR
        black, top_level = int(setup.BlackLevel), 2 ** self.bit_depth - 1
        if black == 0 and white == top_level:      # the identity map: skip the float pass
            return np.ascontiguousarray(raw, dtype=np.uint16)
        raw = np.interp(raw, [black, white], [0, top_level]).astype(np.uint16)
        return np.ascontiguousarray(raw)

    def read(self, index: int) -> np.ndarray:
        """Frame ``index`` (0-based) as ``(H, W)`` uint8: luminance for colour files, then the
        module's bit-depth rule."""
        raw = self.read_raw(index)
        if self.colour == "mono":
            return to_8bit(raw, self.bit_depth, self.path)
        import cv2

        check_bit_depth(raw, self.bit_depth, self.path)
        if self.colour == "rgb":
            gray = cv2.cvtColor(raw, cv2.COLOR_RGB2GRAY)
        else:
            code = getattr(cv2, _OPENCV_BAYER_TO_GRAY[self.colour.removeprefix("bayer-")])
            gray = cv2.cvtColor(raw, code)
        return to_8bit(gray, self.bit_depth, self.path)


# --------------------------------------------------------------------------------------------
# Photron MRAW
# --------------------------------------------------------------------------------------------


def _unpack12(packed: np.ndarray) -> np.ndarray:
    """Photron 12-bit packing (two samples in three bytes, high nibble first; the layout of
    ``pyMRAW._read_uint12_video``) as uint16, vectorised with numpy for one frame. pyMRAW's
    numba kernel (``nb_read_uint12``) is made for the whole file at once: called per frame it
    read 60 frames/s of 256 x 256 here, against about 1350 for this (benchmarks/
    video_read_speed.py)."""
    b = packed.reshape(-1, 3).astype(np.uint16)
    out = np.empty((b.shape[0], 2), dtype=np.uint16)
    out[:, 0] = (b[:, 0] << 4) | (b[:, 1] >> 4)
    out[:, 1] = ((b[:, 1] & 0xF) << 8) | b[:, 2]
    return out.reshape(-1)


class MrawFrames(_RawFrames):
    """Lazy random access to a Photron ``.mraw`` through its ``.cih``/``.cihx`` header (pyMRAW).

    ``pyMRAW.get_cih`` parses the header; 8- and 16-bit samples are memory-mapped, 12-bit packed
    frames are unpacked one at a time by :func:`_unpack12` (pyMRAW's own loader unpacks the
    whole file into memory; the tests check both give the same samples). The effective depth
    is the header's ``EffectiveBit Depth``; with ``EffectiveBit Side: Higher`` the samples are
    shifted down to it first.

    Parameters
    ----------
    path : str or Path
        The ``.cih``/``.cihx`` header (the ``.mraw`` beside it has the same name).

    Raises
    ------
    SequenceError
        Naming the file: missing header or data, a header pyMRAW cannot parse or lacking
        fields, an unsupported format or depth, or a truncated ``.mraw`` (fewer bytes than
        the header's frames need).
    """

    def __init__(self, path):
        import pyMRAW

        self.path = Path(path)
        if not self.path.is_file():
            raise SequenceError(f"{self.path}: Photron header (.cih/.cihx) not found")
        try:
            cih = pyMRAW.get_cih(str(self.path))
        except Exception as exc:  # noqa: BLE001 - pyMRAW raises bare Exception and KeyError
            raise SequenceError(f"{self.path}: cannot parse the Photron header ({exc!r})") \
                from None
        try:
            self.n_frames = int(cih["Total Frame"])
            w, h = int(cih["Image Width"]), int(cih["Image Height"])
            self._container = int(cih["Color Bit"])
            effective = int(cih.get("EffectiveBit Depth", self._container))
            side = str(cih.get("EffectiveBit Side", "Lower")).lower()
            fmt = str(cih.get("File Format", "MRaw")).lower()
            self.fps = float(cih["Record Rate(fps)"])
            self.first_frame_number = int(cih.get("Start Frame", 0))
        except (KeyError, ValueError, TypeError) as exc:
            raise SequenceError(f"{self.path}: Photron header lacks or garbles a field "
                                f"({exc!r})") from None
        if fmt != "mraw":
            raise SequenceError(f"{self.path}: File Format {fmt!r}; batbench reads MRaw data")
        if self._container not in (8, 12, 16):
            raise SequenceError(f"{self.path}: Color Bit {self._container}: MRAW samples are 8, "
                                "12 or 16 bits (colour files are not supported)")
        if not 8 <= effective <= self._container or side not in ("lower", "higher"):
            raise SequenceError(f"{self.path}: EffectiveBit Depth {effective} (side {side!r}) "
                                f"does not fit {self._container}-bit samples")
        self.size = (w, h)
        self.bit_depth = effective
        self._shift = self._container - effective if side == "higher" else 0
        self.mraw_path = self.path.with_suffix(".mraw")
        if not self.mraw_path.is_file():
            raise SequenceError(f"{self.mraw_path}: the data file beside {self.path.name} is "
                                "missing")
        self._frame_bytes = w * h * self._container // 8
        need = self.n_frames * self._frame_bytes
        have = self.mraw_path.stat().st_size
        if have < need:
            raise SequenceError(f"{self.mraw_path}: truncated: {self.n_frames} frames of "
                                f"{w}x{h} at {self._container} bits need {need} bytes, the file "
                                f"has {have} ({have // self._frame_bytes} whole frames)")
        self._map = None
        self._check_ends()

    def _memmap(self):
        if self._map is None:
            self._map = np.memmap(self.mraw_path, dtype=np.uint8, mode="r",
                                  shape=(self.n_frames * self._frame_bytes,))
        return self._map

    def _raw(self, index: int) -> np.ndarray:
        w, h = self.size
        chunk = self._memmap()[index * self._frame_bytes:(index + 1) * self._frame_bytes]
        if self._container == 8:
            raw = np.asarray(chunk).astype(np.uint16)
        elif self._container == 16:
            raw = np.asarray(chunk).view(np.uint16).astype(np.uint16)
        else:
            raw = _unpack12(np.asarray(chunk))
        raw = raw.reshape(h, w)
        return raw >> self._shift if self._shift else raw

    def close(self) -> None:
        """Drop the memory map (remapped on the next read)."""
        self._map = None


# --------------------------------------------------------------------------------------------
# per-camera frame offsets
# --------------------------------------------------------------------------------------------


class OffsetFrames:
    """A camera's frames shifted by a frame offset: sequence frame ``k`` is file frame
    ``k + offset`` (as DLTdv's and Argus' per-camera offsets), over ``n_frames`` frames.

    Parameters
    ----------
    reader : frame reader
        Any reader of :mod:`batbench.io.video` or this module.
    offset : int
        Non-negative frame offset.
    n_frames : int
        Frames of the sequence (``offset + n_frames`` ≤ the file's frames).
    """

    def __init__(self, reader, offset: int, n_frames: int):
        self.reader = reader
        self.offset = int(offset)
        self.n_frames = int(n_frames)
        if self.offset < 0 or self.offset + self.n_frames > reader.n_frames:
            raise SequenceError(f"{reader.path}: frames {self.offset}..{self.offset + n_frames - 1}"
                                f" requested of a file with {reader.n_frames}")
        self.path = reader.path
        self.size = reader.size

    def read(self, index: int) -> np.ndarray:
        """Sequence frame ``index`` (file frame ``index + offset``)."""
        index = int(index)
        if not 0 <= index < self.n_frames:
            raise IndexError(f"{self.path}: frame {index} out of range 0..{self.n_frames - 1}")
        return self.reader.read(index + self.offset)

    def __len__(self) -> int:
        return self.n_frames

    def close(self) -> None:
        """Close the underlying reader."""
        self.reader.close()

    def __repr__(self) -> str:
        return f"OffsetFrames({self.reader!r}, offset={self.offset}, n_frames={self.n_frames})"
