"""High-speed video (issue 13): Phantom cine built to the published layout and checked against
pycine, Photron MRAW written by pyMRAW, OpenCV containers, the bit-depth rule, per-camera
offsets and trigger alignment in sequence.toml, and named errors for bad files."""

from __future__ import annotations

import struct

import cv2
import numpy as np
import pyMRAW
import pytest
from cine_fixture import write_cine

from batbench.cameras import Camera, CameraRig
from batbench.errors import SequenceError
from batbench.io import open_frames, open_sequence, write_calibration, write_sequence_toml
from batbench.io.highspeed import CineFrames, MrawFrames, to_8bit
from batbench.io.video import VideoFrames

H, W = 24, 40


def samples(n, bits, seed=0):
    """Random frames using the whole range of ``bits``, with the extremes present."""
    f = np.random.default_rng(seed).integers(0, 1 << bits, (n, H, W)).astype(np.uint16)
    f[0, 0, 0], f[-1, -1, -1] = 0, (1 << bits) - 1
    return f


# ------------------------------------------------------------------------------ the rule
@pytest.mark.parametrize("bits", [8, 10, 12, 16])
def test_bit_depth_rule_keeps_the_top_8_bits_without_clipping(bits):
    v = np.arange(1 << bits, dtype=np.uint16 if bits > 8 else np.uint8).reshape(1, -1)
    out = to_8bit(v.astype(np.uint16), bits, "x")
    assert out.dtype == np.uint8 and out[0, 0] == 0 and out[0, -1] == 255
    assert np.all(np.diff(out[0].astype(int)) >= 0)
    # every 8-bit level is used by exactly 2**(bits-8) samples: nothing is stretched or clipped
    assert np.all(np.bincount(out[0], minlength=256) == 1 << (bits - 8))
    with pytest.raises(SequenceError, match=f"cam.cine.*{bits}-bit"):
        to_8bit(np.array([[1 << bits]], dtype=np.uint32), bits, "cam.cine")


# ------------------------------------------------------------------------------ cine
def test_cine_reads_like_pycine(tmp_path):
    from pycine.raw import read_frames

    frames = samples(7, 12)
    path = tmp_path / "cam1.cine"
    write_cine(path, frames, fps=4000, real_bpp=12, first_image_no=-4)
    cine = open_frames(path)
    assert isinstance(cine, CineFrames)
    assert cine.n_frames == 7 and cine.size == (W, H) and cine.bit_depth == 12
    assert cine.fps == 4000 and cine.trigger_index == 4
    np.testing.assert_allclose(cine.timestamps(), (np.arange(7) - 4) / 4000)
    gen, _setup, bpp = read_frames(str(path))
    oracle = np.stack(list(gen))
    assert bpp == 12
    np.testing.assert_array_equal(oracle, frames)
    for k in [6, 0, 3, 3, 5]:                       # random access
        np.testing.assert_array_equal(cine.read_raw(k), frames[k])
        np.testing.assert_array_equal(cine.read(k), (frames[k] >> 4).astype(np.uint8))
    with pytest.raises(IndexError):
        cine.read(7)


def test_cine_truncated_wrong_depth_and_not_cine_are_named_errors(tmp_path):
    frames = samples(5, 12)
    good = tmp_path / "good.cine"
    write_cine(good, frames)
    cut = tmp_path / "cut.cine"
    cut.write_bytes(good.read_bytes()[:-100])
    with pytest.raises(SequenceError, match=r"cut\.cine.*truncated"):
        CineFrames(cut)
    wrong = tmp_path / "wrong.cine"             # says 10 bits, holds 12-bit samples
    write_cine(wrong, frames, real_bpp=10)
    with pytest.raises(SequenceError, match=r"wrong\.cine.*white level 1023"):
        CineFrames(wrong)
    other = tmp_path / "other.cine"
    other.write_bytes(b"RIFF" + bytes(100))
    with pytest.raises(SequenceError, match=r"other\.cine.*not a Phantom cine"):
        open_frames(other)


def test_cine_8bit_monochrome_read_by_hand_as_pycine_cannot(tmp_path):
    from pycine.raw import read_frames

    frames = samples(4, 8, seed=3)
    path = tmp_path / "cam8.cine"
    write_cine(path, frames, real_bpp=8, bit_count=8)
    cine = CineFrames(path)
    assert cine.bit_depth == 8 and cine.colour == "mono"
    for k in [3, 0, 2]:
        np.testing.assert_array_equal(cine.read_raw(k), frames[k])
        np.testing.assert_array_equal(cine.read(k), frames[k].astype(np.uint8))
    with pytest.raises(ValueError):              # why it is read by hand: pycine reads 16-bit
        next(read_frames(str(path))[0])
    # black and white levels map to 0 .. 255 as pycine maps 16-bit ones
    levels = tmp_path / "levels8.cine"
    clipped = np.clip(frames, 16, 235)
    write_cine(levels, clipped, real_bpp=8, bit_count=8, black_level=16, white_level=235)
    want = np.interp(clipped[1], [16, 235], [0, 255]).astype(np.uint16)
    np.testing.assert_array_equal(CineFrames(levels).read_raw(1), want)
    wrong = tmp_path / "wrong8.cine"             # 8-bit words, header says 7 bits
    write_cine(wrong, frames, real_bpp=7, bit_count=8)
    with pytest.raises(SequenceError, match=r"wrong8\.cine.*RealBPP = 7"):
        CineFrames(wrong)


def colour_scene(n, bits, seed=0):
    """``(n, H, W, 3)`` RGB frames: smooth ramps (so bilinear demosaicking is exact inside) with
    red and blue far apart (so a swapped Bayer pattern shows)."""
    yy, xx = np.mgrid[0:H, 0:W].astype(float)
    top = (1 << bits) - 1
    out = []
    for k in range(n):
        r = 0.9 * top * (0.3 + 0.6 * xx / W) * (1 - 0.05 * k)
        g = 0.5 * top * (0.2 + 0.7 * yy / H)
        b = 0.1 * top * (0.5 + 0.4 * (xx + yy) / (W + H))
        out.append(np.stack([r, g, b], axis=-1))
    return np.round(np.array(out)).astype(np.uint16)


def mosaic(rgb, pattern):
    """The Bayer mosaic of ``rgb (..., H, W, 3)`` whose top-left 2 x 2 is ``pattern``."""
    out = np.zeros(rgb.shape[:-1], dtype=rgb.dtype)
    for (dy, dx), colour in zip([(0, 0), (0, 1), (1, 0), (1, 1)], pattern, strict=True):
        out[..., dy::2, dx::2] = rgb[..., dy::2, dx::2, "rgb".index(colour)]
    return out


def luminance(rgb):
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


@pytest.mark.parametrize(("cfa", "pattern"), [(3, "gbrg"), (4, "rggb")])
def test_cine_bayer_mosaic_demosaicked_to_luminance(tmp_path, cfa, pattern):
    from pycine.raw import read_frames

    scene = colour_scene(3, 12)
    raw = mosaic(scene, pattern)
    path = tmp_path / "colour.cine"
    write_cine(path, raw, real_bpp=12, compression=2, cfa=cfa)
    cine = CineFrames(path)
    assert cine.colour == f"bayer-{pattern}" and cine.bit_depth == 12
    oracle = np.stack(list(read_frames(str(path))[0]))     # pycine reads the mosaic itself
    np.testing.assert_array_equal(oracle, raw)
    other = {"gbrg": "rggb", "rggb": "gbrg"}[pattern]
    for k in range(3):
        np.testing.assert_array_equal(cine.read_raw(k), raw[k])
        want = to_8bit(luminance(scene[k]), 12, "x").astype(int)
        got = cine.read(k).astype(int)
        inner = (slice(2, -2), slice(2, -2))
        assert np.max(np.abs(got[inner] - want[inner])) <= 1
        # the other pattern's reading is far off: the CFA code decides the colours
        swapped = to_8bit(cv2.cvtColor(raw[k], getattr(
            cv2, {"gbrg": "COLOR_BayerGR2GRAY", "rggb": "COLOR_BayerBG2GRAY"}[other])), 12, "x")
        assert np.median(np.abs(swapped[inner].astype(int) - want[inner])) > 10


@pytest.mark.parametrize(("bits", "bit_count"), [(8, 24), (12, 48)])
def test_cine_interpolated_colour_rgb(tmp_path, bits, bit_count):
    scene = colour_scene(3, bits)
    path = tmp_path / "rgb.cine"
    write_cine(path, scene, real_bpp=bits, bit_count=bit_count)
    cine = CineFrames(path)
    assert cine.colour == "rgb" and cine.bit_depth == bits
    for k in [2, 0]:
        np.testing.assert_array_equal(cine.read_raw(k), scene[k])
        np.testing.assert_array_equal(cine.read(k), to_8bit(luminance(scene[k]), bits, "x"))


def test_cine_time_block_gives_the_timestamps(tmp_path):
    fps, first = 4000, -4
    trigger = 1_790_000_000.5
    # the camera's own clock: 1/fps steps and a few tens of ns of jitter
    jitter = np.array([0, 3e-8, -2e-8, 5e-8, 0, -4e-8, 1e-8])
    times = (first + np.arange(7)) / fps + jitter
    exposures = np.full(7, 200e-6)
    path = tmp_path / "timed.cine"
    write_cine(path, samples(7, 12), fps=fps, first_image_no=first, times=times,
               exposures=exposures, trigger_time=trigger)
    cine = CineFrames(path)
    assert cine.timestamps_source == "file"
    # TIME64 resolution is 2**-32 s (0.23 ns)
    np.testing.assert_allclose(cine.timestamps(), (first + np.arange(7)) / fps + jitter,
                               atol=1e-9)
    np.testing.assert_allclose(cine.exposures, exposures, atol=1e-9)
    plain = tmp_path / "plain.cine"
    write_cine(plain, samples(7, 12), fps=fps, first_image_no=first)
    assert CineFrames(plain).timestamps_source == "frame rate"
    assert CineFrames(plain).exposures is None
    back = tmp_path / "back.cine"
    write_cine(back, samples(7, 12), fps=fps, times=times[[0, 1, 2, 4, 3, 5, 6]])
    with pytest.raises(SequenceError, match=r"back\.cine.*not increasing.*image 3"):
        CineFrames(back)
    damaged = bytearray(path.read_bytes())
    struct_at = 44 + 40 + 12432                   # the first tagged block's size word
    damaged[struct_at:struct_at + 4] = (10 ** 6).to_bytes(4, "little")
    (tmp_path / "damaged.cine").write_bytes(bytes(damaged))
    with pytest.raises(SequenceError, match=r"damaged\.cine.*tagged block"):
        CineFrames(tmp_path / "damaged.cine")


def test_cine_unsupported_pixel_formats_are_named_errors(tmp_path):
    frames = samples(2, 12)
    write_cine(tmp_path / "jpeg.cine", frames, compression=1)
    with pytest.raises(SequenceError, match=r"jpeg\.cine.*Compression 1"):
        CineFrames(tmp_path / "jpeg.cine")
    write_cine(tmp_path / "vri.cine", frames, compression=2, cfa=1)
    with pytest.raises(SequenceError, match=r"vri\.cine.*CFA code 1"):
        CineFrames(tmp_path / "vri.cine")


def test_cine_damaged_headers_are_named_errors(tmp_path):
    """Damage that made pycine or numpy fail with their own errors (found by fuzzing)."""
    path = tmp_path / "good.cine"
    write_cine(path, samples(2, 12))
    good = path.read_bytes()

    def damaged(name, offset, value, fmt="<I"):
        b = bytearray(good)
        struct.pack_into(fmt, b, offset, value)
        (tmp_path / name).write_bytes(bytes(b))
        return tmp_path / name

    with pytest.raises(SequenceError, match=r"count\.cine.*10+ image offsets.*runs past"):
        CineFrames(damaged("count.cine", 20, 10 ** 9))           # CINEFILEHEADER.ImageCount
    with pytest.raises(SequenceError, match=r"width\.cine.*image size 0 x"):
        CineFrames(damaged("width.cine", 44 + 4, 0, "<i"))       # BITMAPINFOHEADER.biWidth
    first_image = 44 + 40 + 12432 + 8 * 2
    with pytest.raises(SequenceError, match=r"annot\.cine: frame 0.*annotation size 0"):
        CineFrames(damaged("annot.cine", first_image, 0))
    with pytest.raises(SequenceError, match=r"short\.cine.*44-byte file header"):
        (tmp_path / "short.cine").write_bytes(good[:30])
        CineFrames(tmp_path / "short.cine")


# ------------------------------------------------------------------------------ MRAW
@pytest.mark.parametrize("bits", [8, 16])
def test_mraw_written_by_pymraw(tmp_path, bits):
    frames = samples(6, 12 if bits == 16 else 8)
    _mraw, cih = pyMRAW.save_mraw(frames, str(tmp_path / "cam2.cih"), bit_depth=bits,
                                  info_dict={"Record Rate(fps)": 2000, "Start Frame": -1})
    reader = open_frames(cih)
    assert isinstance(reader, MrawFrames)
    assert reader.bit_depth == (12 if bits == 16 else 8) and reader.size == (W, H)
    assert reader.fps == 2000 and reader.trigger_index == 1
    oracle, _ = pyMRAW.load_video(cih)
    np.testing.assert_array_equal(np.asarray(oracle), frames)
    for k in [5, 2, 0]:
        np.testing.assert_array_equal(reader.read_raw(k), frames[k])
        np.testing.assert_array_equal(reader.read(k),
                                      (frames[k] >> (reader.bit_depth - 8)).astype(np.uint8))
    # the .mraw itself opens through its header
    assert open_frames(tmp_path / "cam2.mraw").n_frames == 6


def pack12(frames):
    """Photron 12-bit packing: two samples in three bytes, big-nibble first."""
    v = frames.reshape(-1, 2).astype(np.uint16)
    b0 = v[:, 0] >> 4
    b1 = ((v[:, 0] & 0xF) << 4) | (v[:, 1] >> 8)
    b2 = v[:, 1] & 0xFF
    return np.stack([b0, b1, b2], axis=1).astype(np.uint8).tobytes()


def test_mraw_12bit_packed_against_pymraw_loader(tmp_path):
    frames = samples(4, 12, seed=3)
    _mraw, cih = pyMRAW.save_mraw(frames, str(tmp_path / "p.cih"), bit_depth=16)
    text = (tmp_path / "p.cih").read_text().replace("Color Bit : 16", "Color Bit : 12")
    (tmp_path / "p.cih").write_text(text)
    (tmp_path / "p.mraw").write_bytes(pack12(frames))
    oracle, _ = pyMRAW.load_video(cih)
    np.testing.assert_array_equal(np.asarray(oracle), frames)
    reader = MrawFrames(cih)
    for k in [3, 0, 2]:
        np.testing.assert_array_equal(reader.read_raw(k), frames[k])


def test_mraw_higher_side_truncated_and_wrong_depth(tmp_path):
    frames = samples(4, 12)
    _m, cih = pyMRAW.save_mraw(frames << 4, str(tmp_path / "hi.cih"), bit_depth=16,
                               info_dict={"EffectiveBit Side": "Higher"})
    np.testing.assert_array_equal(MrawFrames(cih).read_raw(2), frames[2])
    _m, cih = pyMRAW.save_mraw(frames, str(tmp_path / "cut.cih"), bit_depth=16)
    data = (tmp_path / "cut.mraw").read_bytes()
    (tmp_path / "cut.mraw").write_bytes(data[:-10])
    with pytest.raises(SequenceError, match=r"cut\.mraw.*truncated.*3 whole frames"):
        MrawFrames(cih)
    _m, cih = pyMRAW.save_mraw(frames, str(tmp_path / "d.cih"), bit_depth=16,
                               info_dict={"EffectiveBit Depth": 10})
    with pytest.raises(SequenceError, match=r"d\.cih.*10-bit"):
        MrawFrames(cih)


# ------------------------------------------------------------------------------ OpenCV
def numbered(n):
    out = []
    for k in range(n):
        im = np.full((96, 128), 20, np.uint8)
        cv2.putText(im, str(k), (5, 70), cv2.FONT_HERSHEY_SIMPLEX, 2, 230, 4)
        out.append(im)
    return out


@pytest.mark.parametrize("ext,fourcc", [("avi", "MJPG"), ("mp4", "mp4v"), ("mkv", "FFV1")])
def test_opencv_containers_seek_exactly(tmp_path, ext, fourcc):
    frames = numbered(40)
    path = tmp_path / f"v.{ext}"
    writer = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*fourcc), 100,
                             (128, 96), isColor=False)
    assert writer.isOpened()
    for f in frames:
        writer.write(f)
    writer.release()
    seq = VideoFrames(path)
    sequential = [seq.read(k) for k in range(seq.n_frames)]
    assert len(sequential) == 40
    rnd = VideoFrames(path)
    for k in np.random.default_rng(0).permutation(40):
        np.testing.assert_array_equal(rnd.read(int(k)), sequential[k])
    # lossy codecs stay near the truth; each frame is its own, not a neighbour
    errs = [np.abs(sequential[k].astype(int) - frames[k]).mean() for k in range(40)]
    nbr = [np.abs(sequential[k].astype(int) - frames[k - 1]).mean() for k in range(1, 40)]
    assert max(errs) < 3 < min(nbr)


def test_truncated_opencv_video_is_named_error(tmp_path):
    path = tmp_path / "t.mkv"
    writer = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*"FFV1"), 100,
                             (128, 96), isColor=False)
    for f in numbered(30):
        writer.write(f)
    writer.release()
    path.write_bytes(path.read_bytes()[:len(path.read_bytes()) // 2])
    with pytest.raises(SequenceError, match=r"t\.mkv"):
        VideoFrames(path)


# ------------------------------------------------------------------------------ sequence.toml
def sequence_folder(tmp_path, *, offsets=None, align=None, fps=4000, cine_times=None):
    tmp_path.mkdir(parents=True)
    rig = CameraRig([Camera.look_at(f"c{i}", (W, H), 60.0, (2 * i - 1, -2, 0.5), (0, 0, 0))
                     for i in range(2)])
    write_calibration(rig, tmp_path / "calibration.toml")
    a, b = samples(10, 12, seed=1), samples(12, 12, seed=2)
    write_cine(tmp_path / "c0.cine", a, fps=4000, first_image_no=-2, times=cine_times)
    pyMRAW.save_mraw(b, str(tmp_path / "c1.cih"), bit_depth=16,
                     info_dict={"Record Rate(fps)": 4000, "Start Frame": -5})
    extra = {"offsets": offsets} if offsets is not None else None
    write_sequence_toml(tmp_path, name="hs", fps=fps, model="bat52", n_frames=0,
                        cameras=["c0", "c1"], videos=["c0.cine", "c1.cih"], extra=extra)
    text = (tmp_path / "sequence.toml").read_text().replace("n_frames = 0\n", "")
    if align:
        text = text.replace('[sequence]\n', f'[sequence]\nalign = "{align}"\n')
    (tmp_path / "sequence.toml").write_text(text)
    return a, b


def test_sequence_offsets_and_trigger_alignment(tmp_path):
    a, b = sequence_folder(tmp_path / "o", offsets={"c1": 3})
    seq = open_sequence(tmp_path / "o")
    assert seq.n_frames == min(10, 12 - 3) == 9
    np.testing.assert_array_equal(seq.frames("c0", 4), (a[4] >> 4).astype(np.uint8))
    np.testing.assert_array_equal(seq.frames("c1", 4), (b[7] >> 4).astype(np.uint8))
    # triggers: c0's first frame is number -2, c1's -5 -> c1 is shifted by 3 frames
    a, b = sequence_folder(tmp_path / "t", align="trigger")
    seq = open_sequence(tmp_path / "t")
    assert seq.n_frames == 9
    np.testing.assert_array_equal(seq.frames("c1", 0), (b[3] >> 4).astype(np.uint8))
    np.testing.assert_array_equal(seq.frames("c0", 0), (a[0] >> 4).astype(np.uint8))


def test_sequence_bad_offsets_and_fps_are_named_errors(tmp_path):
    sequence_folder(tmp_path / "n", offsets={"c1": -1})
    with pytest.raises(SequenceError, match=r"sequence\.toml.*c1.*non-negative"):
        open_sequence(tmp_path / "n")
    sequence_folder(tmp_path / "f", fps=1000)
    with pytest.raises(SequenceError, match=r"c0\.cine.*4000.*fps = 1000"):
        open_sequence(tmp_path / "f")


def test_sequence_checks_the_cine_clock(tmp_path):
    """The cine's time block is used: evenly spaced images open, a missing frame is an error
    naming the file and the frames."""
    times = (np.arange(10) - 2) / 4000 + 2e-8 * np.sin(np.arange(10))
    sequence_folder(tmp_path / "ok", cine_times=times, align="trigger")
    assert open_sequence(tmp_path / "ok").n_frames == 9
    gap = times.copy()
    gap[6:] += 1 / 4000                          # one frame not recorded after image 5
    sequence_folder(tmp_path / "gap", cine_times=gap, align="trigger")
    with pytest.raises(SequenceError, match=r"c0\.cine: images 5 and 6 .* 0\.5000 ms apart"):
        open_sequence(tmp_path / "gap")


def test_video_read_speed_benchmark_fast_version(benchmarks, capsys):
    bench = benchmarks("video_read_speed")
    assert bench.main(["--frames", "6", "--repeats", "1", "--size", "64", "48"]) == 0
    rows = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("| ")][1:]
    assert len(rows) == 9 and all(ln.count("|") == 4 for ln in rows)
