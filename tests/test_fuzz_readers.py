"""Fuzzed readers (issue 15, item 6): mutated files raise batbench's named errors only.

Each reader gets a valid file, then hypothesis mutates its bytes (flips, inserts, deletes,
truncations, splices of foreign bytes) or replaces it by arbitrary text; NetCDF files are
truncated or get a damaged signature (see :func:`_damaged_netcdf` for why not more).
The only exceptions allowed are :class:`batbench.errors.BatbenchError` subclasses; anything
else (the 21 and 26 ``UnicodeDecodeError`` crashes of 500 mutations each found in the issue,
a ``KeyError`` or ``AssertionError``) fails the test. ``N_EXAMPLES`` per reader keeps the
file's runtime modest.

The corpus at the end keeps the crashing inputs found in the issue and while fixing it as
plain regression tests.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from batbench import schema
from batbench.cameras import Camera, CameraRig
from batbench.errors import BatbenchError
from batbench.io import (
    open_sequence,
    open_track,
    read_calibration,
    read_dlt_coefficients,
    read_dltdv_points,
    read_dltdv_xyz,
    read_easywand_profile,
    read_marker_map,
    read_netcdf,
    write_calibration,
    write_dlt_coefficients,
    write_dltdv_points,
    write_dltdv_xyzpts,
    write_netcdf,
    write_sequence_toml,
)

N_EXAMPLES = 300
FUZZ = settings(max_examples=N_EXAMPLES, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow, HealthCheck.data_too_large])
MARKERS = ("body_front", "body_rear", "left_wrist")


def _rig(n=2):
    return CameraRig([Camera.from_rodrigues(
        f"cam{i}", (640, 480), [[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]], [0.0] * 5,
        [0.1 * i, 0.2, 0.0], [0.0, 0.0, 3.0]) for i in range(n)])


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    """One valid file per reader."""
    d = tmp_path_factory.mktemp("seeds")
    rig = _rig()
    write_calibration(rig, d / "calibration.toml")
    rng = np.random.default_rng(1)
    write_dlt_coefficients(d / "dlt.csv", rng.normal(size=(2, 11)))
    uv = rng.uniform(10, 400, size=(4, 2, 3, 2))
    uv[1, 0, 2] = np.nan
    write_dltdv_points(d / "xypts.csv", ["pt1", "pt2", "pt3"], uv, origin="top-left",
                       index_base=1)
    write_dltdv_xyzpts(d / "xyzpts.csv", ["pt1", "pt2"], rng.normal(size=(4, 2, 3)))
    (d / "profile.txt").write_text("1 800 640 480 320 240 1 0 0 0 0 0\n"
                                   "2 810 640 480 321 241 1 0.01 0 0 0 0\n")
    (d / "map.toml").write_text('[markers]\npt1 = "body_front"\npt2 = "left_wrist"\n'
                                'pt3 = { segment = "body", name = "sternum" }\n')
    obs = schema.observations_dataset(
        uv, np.ones(uv.shape[:3]), np.ones(uv.shape[:3], np.int8), frames=np.arange(4),
        fps=500.0, cameras=rig.names, markers=list(MARKERS), title="fuzz seed")
    write_netcdf(obs, d / "observations.nc")
    track = xr.Dataset({"q": (("frame", "dof"), rng.normal(size=(4, 5))),
                        "joint_angle": (("frame", "angle"), rng.normal(size=(4, 3))),
                        "marker_xyz": (("frame", "marker", "xyz_axis"),
                                       rng.normal(size=(4, 3, 3)))})
    write_netcdf(track, d / "track.nc")
    import cv2

    fs = cv2.FileStorage(str(d / "cam0.yml"), cv2.FILE_STORAGE_WRITE)
    cam = rig[0]
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", cam.K)
    fs.write("distortion_coefficients", cam.dist.reshape(1, -1))
    fs.write("rvec", cv2.Rodrigues(cam.R)[0])
    fs.write("tvec", cam.t.reshape(3, 1))
    fs.release()
    rows = ["scorer,DLC,DLC,DLC,DLC,DLC,DLC", "bodyparts,a,a,a,b,b,b",
            "coords,x,y,likelihood,x,y,likelihood"]
    rows += [f"{k},{10 + k},{20 + k},0.9,{30 + k},{40 + k},0.8" for k in range(4)]
    (d / "cam0_dlc.csv").write_text("\n".join(rows) + "\n")
    return d


@st.composite
def _mutated(draw, data: bytes) -> bytes:
    """A few byte-level mutations of ``data`` (flip, insert, delete, truncate, splice)."""
    b = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["flip", "insert", "delete", "truncate", "splice"]))
        pos = draw(st.integers(0, max(len(b) - 1, 0)))
        if kind == "flip" and b:
            b[pos] = draw(st.integers(0, 255))
        elif kind == "insert":
            b[pos:pos] = draw(st.binary(min_size=1, max_size=8))
        elif kind == "delete" and b:
            del b[pos:pos + draw(st.integers(1, 16))]
        elif kind == "truncate":
            del b[pos:]
        elif kind == "splice":
            b[pos:pos] = draw(st.sampled_from([b"\xe9", b"\xff\xfe", b"\x00", b"NaN", b"#",
                                               b",", b"\n", b"=", b"[", b'"', b"inf", b"-1e999",
                                               b"\xef\xbb\xbf", b"\r\n"]))
    return bytes(b)


def _inputs(seed: bytes):
    """Mutations of ``seed`` (mostly) or arbitrary text/bytes."""
    return st.one_of(
        _mutated(seed), _mutated(seed), _mutated(seed),
        st.text(max_size=300).map(lambda t: t.encode("utf-8")),
        st.binary(max_size=200),
    )


@st.composite
def _damaged_netcdf(draw, data: bytes) -> bytes:
    """Truncations (an interrupted copy) and damaged signatures of a NetCDF file.

    Random byte flips *inside* HDF5's metadata are not fuzzed here: they can crash libhdf5
    itself (a segmentation fault, seen once in the full suite), which no Python code can
    catch; that would take reading every file in a child process.
    """
    b = bytearray(data)
    kind = draw(st.sampled_from(["truncate", "head", "empty-ish"]))
    if kind == "truncate":
        return bytes(b[:draw(st.integers(0, len(b) - 1))])
    if kind == "head":
        pos = draw(st.integers(0, 7))
        b[pos] = draw(st.integers(0, 255))
        return bytes(b)
    return draw(st.binary(max_size=64))


def _check(read, path: Path, data: bytes):
    path.write_bytes(data)
    try:
        read(path)
    except BatbenchError:
        pass


READERS = {
    "calibration.toml": ("calibration.toml", read_calibration),
    "DLT coefficients": ("dlt.csv", read_dlt_coefficients),
    "DLTdv points": ("xypts.csv", lambda p: read_dltdv_points(p, n_cameras=2,
                                                              origin="top-left")),
    "DLTdv points bottom-left": ("xypts.csv", lambda p: read_dltdv_points(
        p, n_cameras=2, origin="bottom-left", image_height=[480, 480])),
    "DLTdv xyzpts": ("xyzpts.csv", read_dltdv_xyz),
    "easyWand profile": ("profile.txt", read_easywand_profile),
    "marker map": ("map.toml", lambda p: read_marker_map(
        p, valid_markers=MARKERS, point_names=["pt1", "pt2", "pt3"], segments=["body"])),
    "observations NetCDF": ("observations.nc", read_netcdf),
    "track NetCDF": ("track.nc", open_track),
    "OpenCV calibration (by content)": ("cam0.yml", lambda p: _any_calibration(p)),
    "calibration.toml (by content)": ("calibration.toml", lambda p: _any_calibration(p)),
    "DeepLabCut CSV": ("cam0_dlc.csv", lambda p: _markerless(p)),
}


def _any_calibration(path):
    from batbench.io.calibration_formats import read_any_calibration

    return read_any_calibration(path, size=(640, 480))


def _markerless(path):
    from batbench.io.markerless import read_markerless_points

    return read_markerless_points(path)


@pytest.mark.parametrize("reader", list(READERS))
def test_reader_raises_only_named_errors(seeds, tmp_path, reader):
    name, read = READERS[reader]
    seed = (seeds / name).read_bytes()
    read(seeds / name)                               # the seed itself is valid
    target = tmp_path / name

    strategy = _damaged_netcdf(seed) if name.endswith(".nc") else _inputs(seed)

    cases = []

    @FUZZ
    @given(data=strategy)
    def run(data):
        cases.append(len(data))
        _check(read, target, data)

    run()
    # the fuzzing ran (hypothesis stops early only when it runs out of distinct inputs)
    print(f"\nfuzzed {reader}: {len(cases)} cases")
    assert len(cases) >= N_EXAMPLES // 2, f"only {len(cases)} cases of {reader} were run"


@pytest.fixture(scope="module")
def sequence_folder(seeds, tmp_path_factory):
    """A minimal sequence folder: observations, no frames."""
    import cv2

    d = tmp_path_factory.mktemp("fuzzseq")
    shutil.copy(seeds / "calibration.toml", d / "calibration.toml")
    shutil.copy(seeds / "observations.nc", d / "observations.nc")
    for cam in ("cam0", "cam1"):
        (d / cam).mkdir()
        for k in range(4):
            cv2.imwrite(str(d / cam / f"{k:06d}.png"), np.zeros((480, 640), np.uint8))
    write_sequence_toml(d, name="fuzz", fps=500.0, model="bat52", n_frames=4,
                        cameras=["cam0", "cam1"], videos=["cam0", "cam1"],
                        markers=list(MARKERS), observations="observations.nc")
    open_sequence(d)
    return d


def test_sequence_toml_raises_only_named_errors(sequence_folder):
    toml = sequence_folder / "sequence.toml"
    seed = toml.read_bytes()

    cases = []

    @FUZZ
    @given(data=_inputs(seed))
    def run(data):
        cases.append(len(data))
        _check(lambda p: open_sequence(p.parent), toml, data)

    try:
        run()
    finally:
        toml.write_bytes(seed)
    print(f"\nfuzzed sequence.toml: {len(cases)} cases")
    assert len(cases) >= N_EXAMPLES // 2, f"only {len(cases)} cases of sequence.toml were run"


# ------------------------------------------------------------------ corpus (regressions)
CORPUS = [
    # (reader, file content): crashing inputs of issue 15 and of this fuzzing
    ("calibration.toml", b'[cam_0]\nname = "caf\xe9"\n'),                  # Latin-1 byte
    ("calibration.toml", b"\x89HDF\r\n\x1a\n\x00\x00\x00\x00"),             # a NetCDF file
    ("calibration.toml", b"\xff\xfe[\x00c\x00"),                           # UTF-16 junk
    ("DLTdv points", "pt1_cam1_X,pt1_cam1_Y,pt1_cam2_X,pt1_cam2_Y\n1,2,3,4\n".encode("utf-16")),
    ("DLTdv points", b"pt1_cam1_X,pt1_cam1_Y,pt1_cam2_X,pt1_cam2_Y\n"),    # header only
    ("DLTdv points", b"pt1_cam1_X,pt1_cam1_Y,pt1_cam2_X,pt1_cam2_Y\n1,2,x\xe9,4\n"),
    ("DLTdv points", b"pt1_cam1_X,pt1_cam1_Y,pt1_cam2_X,pt1_cam2_Y\n1,2,abc,4\n"),
    ("DLTdv points", b""),
    ("DLT coefficients", b"1,2\n\xe9\n"),
    ("easyWand profile", b"1 800 640 480 \xe9"),
    ("marker map", b"[markers]\npt1 = 3\n"),
    ("observations NetCDF", b"CDF\x01\x00\x00"),
    ("track NetCDF", b"\x89HDF\r\n\x1a\n"),
    # found by this fuzzing in the new formats' readers (cv2.error, ValueError)
    ("OpenCV calibration (by content)", b"%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\n"
     b"camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
     b"   !ata: [ 1., 0., 0., 0., 1., 0., 0., 0., 1. ]\n"),
    ("DeepLabCut CSV", b"scorer,DLC,DLC,DLC\nbodyparts,a,a,a\ncoords,x,y,likelihood\n"
     b"0,\x001,2,0.9\n"),
]


@pytest.mark.parametrize(("reader", "content"), CORPUS)
def test_corpus_of_crashing_inputs(seeds, tmp_path, reader, content):
    name, read = READERS[reader]
    path = tmp_path / name
    path.write_bytes(content)
    if reader == "DLTdv points" and content.startswith(b"\xff\xfe"):
        assert read(path).uv.shape == (1, 2, 1, 2)        # UTF-16 with BOM is read
        return
    with pytest.raises(BatbenchError):
        read(path)


# ------------------------------------------------------------------ video readers
N_VIDEO_EXAMPLES = 200
VIDEO_CHILD = Path(__file__).with_name("fuzz_video_child.py")


@pytest.fixture(scope="module")
def video_seeds(tmp_path_factory):
    """Small valid files of each video reader: 4 frames of 24 x 16 px (cine, MRAW), 32 x 24
    px (FFV1 .mkv as batbench writes it, MJPG .avi as many labs' cameras do)."""
    import cv2
    import pyMRAW
    from cine_fixture import write_cine

    from batbench.io import write_video

    d = tmp_path_factory.mktemp("video_seeds")
    rng = np.random.default_rng(5)
    write_cine(d / "cam.cine", rng.integers(0, 4096, size=(4, 16, 24)), real_bpp=12)
    pyMRAW.save_mraw(rng.integers(0, 4096, size=(4, 16, 24)).astype(np.uint16),
                     str(d / "cam.cih"), bit_depth=16, info_dict={"Record Rate(fps)": 2000})
    frames = [np.full((24, 32), 40 * k + 20, np.uint8) for k in range(4)]
    write_video(d / "cam.mkv", frames, fps=100)
    writer = cv2.VideoWriter(str(d / "cam.avi"), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*"MJPG"),
                             100, (32, 24), isColor=False)
    for f in frames:
        writer.write(f)
    writer.release()
    return d


VIDEO_KINDS = {"cine (pycine)": ("cine", "cam.cine"),
               "MRAW .cih header (pyMRAW)": ("mraw-header", "cam.cih"),
               "MRAW .mraw data (pyMRAW)": ("mraw-data", "cam.cih"),
               "FFV1 .mkv (OpenCV)": ("video", "cam.mkv"),
               "MJPG .avi (OpenCV)": ("video", "cam.avi")}


@pytest.fixture(scope="module")
def video_fuzz(video_seeds, tmp_path_factory):
    """Fuzz every video reader in one child process (one interpreter start for all).

    Returns ``{reader: counts}`` for the readers it finished; for the one it was on when it
    failed (an exception other than a named error, or a crash) or timed out, ``("failed",
    message)`` or ``("hung", message)`` naming the input; readers after that one are missing.
    """
    import json
    import subprocess
    import sys

    work = tmp_path_factory.mktemp("video_fuzz")
    args = [f"{kind}={video_seeds / name}" for kind, name in VIDEO_KINDS.values()]
    cmd = [sys.executable, str(VIDEO_CHILD), str(work), str(N_VIDEO_EXAMPLES), *args]
    log = work / "current_case.txt"
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        stdout, failure = done.stdout, None
        if done.returncode != 0:
            failure = ("failed", f"exit {done.returncode} (negative: killed by that signal) "
                                  f"on {log.read_text() if log.is_file() else '(no case)'}\n"
                                  f"{done.stderr[-3000:]}")
    except subprocess.TimeoutExpired as exc:
        stdout = exc.stdout.decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
        failure = ("hung", f"timed out on {log.read_text() if log.is_file() else '(no case)'}")
    results = {}
    for line in stdout.splitlines():
        if line.startswith("{"):
            row = json.loads(line)
            results[row.pop("reader")] = row
    if failure is not None:
        unfinished = [r for r, a in zip(VIDEO_KINDS, args, strict=True) if a not in results]
        results[unfinished[0] if unfinished else "?"] = failure
    return {r: results.get(a, results.get(r)) for r, a in zip(VIDEO_KINDS, args, strict=True)}


@pytest.mark.parametrize("reader", list(VIDEO_KINDS))
def test_video_readers_raise_only_named_errors(video_fuzz, reader):
    """Truncated or byte-flipped video files open and read every frame as uint8 (H, W) of the
    reader's size, or raise a named error. The readers run in a child process, so that a
    crash of their C code (a signal) or a hang (the timeout) fails this test, naming the
    input, instead of ending the session."""
    counts = video_fuzz[reader]
    assert counts is not None, f"{reader} was not fuzzed: an earlier reader crashed or hung"
    assert isinstance(counts, dict), f"{reader} {counts[0]}: {counts[1]}"
    print(f"\nfuzzed {reader}: {counts['cases']} cases ({counts['named_errors']} named errors, "
          f"{counts['read']} read)")
    assert counts["cases"] >= N_VIDEO_EXAMPLES // 2, counts
