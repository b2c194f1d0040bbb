"""Sequence folders (DESIGN.md, data contract): ``open_sequence`` and the writers behind it.

A sequence folder holds::

    sequence.toml      [sequence] name, fps, model, n_frames, pixel_convention, cameras (order),
                       calibration, observations, truth, align = "trigger" (optional);
                       [video] camera -> file or folder (.mkv/.avi/.mp4, .cine, .cih/.cihx);
                       [offsets] camera -> frame offset (optional);
                       [markers] name in the files -> model marker; optional [simulation]
    calibration.toml   the rig (batbench.io.write_calibration), cameras in file order
    <camera>.mkv  or  <camera>/000000.png ...   frames
    observations.nc    optional 2D observations (schema.observations_dataset)
    truth.nc           optional simulated truth (schema.truth_dataset)

Everything is read lazily: frames on request (random access), NetCDF files on first use, loaded
into memory and closed (no file handle stays open).
"""

from __future__ import annotations

import tomllib
from functools import cached_property
from pathlib import Path

import numpy as np
import tomli_w
import xarray as xr

from batbench.errors import CalibrationError, FormatError, SequenceError
from batbench.io.calibration import read_calibration
from batbench.io.files import atomic_write, atomic_write_text, read_text
from batbench.io.video import open_frames
from batbench.schema import PIXEL_CONVENTION

__all__ = [
    "Sequence",
    "open_sequence",
    "write_sequence_toml",
    "write_netcdf",
    "read_netcdf",
    "SEQUENCE_FILE",
]

SEQUENCE_FILE = "sequence.toml"


def write_netcdf(ds: xr.Dataset, path, *, compression: int = 4,
                 chunks: dict[str, tuple[int, ...]] | None = None) -> None:
    """Write a Dataset to NetCDF-4 atomically (:func:`batbench.io.files.atomic_write`).

    A temporary file in the same folder, fsync'ed, then renamed; Ctrl-C and SIGTERM during the
    write are honoured once it is done (interrupting HDF5 mid-write deadlocked xarray's lock).

    Data variables are zlib-compressed (``compression`` 1–9, 0 for none); values are unchanged.
    ``chunks`` gives the HDF5 chunk shape of some variables (default: netCDF's own choice).
    """
    path = Path(path)
    encoding = {}
    if compression:
        encoding = {name: {"zlib": True, "complevel": int(compression)}
                    for name, var in ds.data_vars.items() if var.dtype.kind in "fiub"}
    for name, shape in (chunks or {}).items():
        encoding.setdefault(name, {})["chunksizes"] = tuple(int(n) for n in shape)
    atomic_write(path, lambda tmp: ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4",
                                                encoding=encoding))


def read_netcdf(path, *, error: type[Exception] = SequenceError,
                what: str = "NetCDF file") -> xr.Dataset:
    """Read a NetCDF file fully into memory and close it.

    Parameters
    ----------
    path : str or Path
    error : exception class, default SequenceError
        Raised, naming the file, when it is missing or not a readable NetCDF file.
    what : str
        What the file is, for the message ("track file", ...).
    """
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: no such {what}")
    # a damaged file fails in netCDF4/HDF5 as RuntimeError ("NetCDF: HDF error") or while
    # decoding a variable (KeyError, IndexError): all of them mean "not readable" (fuzzing)
    try:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            return ds.load()
    except (OSError, ValueError, RuntimeError, KeyError, IndexError) as exc:
        raise error(f"{path}: not a readable NetCDF file ({exc})") from None


def write_sequence_toml(folder, *, name: str, fps: float, model: str, n_frames: int,
                        cameras, videos, markers=None, calibration="calibration.toml",
                        observations: str | None = None, truth: str | None = None,
                        extra: dict | None = None) -> Path:
    """Write ``sequence.toml`` into ``folder`` atomically and return its path.

    Parameters
    ----------
    folder : str or Path
    name : str
    fps : float
        Frames per second.
    model : str
        Articulated model name (``"bat52"``).
    n_frames : int
    cameras : sequence of str
        Camera order (the calibration's file order).
    videos : sequence of str
        Video file or image folder of each camera, relative to ``folder``, in camera order.
    markers : dict or sequence of str, optional
        Marker map: name used in the files -> model marker name (a sequence means identity).
    calibration, observations, truth : str, optional
        File names relative to ``folder`` (``None`` leaves the optional ones out).
    extra : dict, optional
        Further TOML tables (e.g. ``{"simulation": {...}}``).
    """
    folder = Path(folder)
    cameras = [str(c) for c in cameras]
    videos = [str(v) for v in videos]
    if len(videos) != len(cameras):
        raise SequenceError(f"{folder}: {len(cameras)} cameras but {len(videos)} videos")
    head = {"name": str(name), "fps": float(fps), "model": str(model), "n_frames": int(n_frames),
            "pixel_convention": PIXEL_CONVENTION, "cameras": cameras,
            "calibration": str(calibration)}
    if observations:
        head["observations"] = str(observations)
    if truth:
        head["truth"] = str(truth)
    doc = {"sequence": head, "video": dict(zip(cameras, videos, strict=True))}
    if markers is not None:
        doc["markers"] = (dict(markers) if isinstance(markers, dict)
                          else {str(m): str(m) for m in markers})
    for key, table in (extra or {}).items():
        doc[key] = table
    path = folder / SEQUENCE_FILE
    atomic_write_text(path, tomli_w.dumps(doc))
    return path


class Sequence:
    """An opened sequence folder (see :func:`open_sequence`).

    Attributes
    ----------
    path : Path
        The folder.
    config : dict
        The parsed ``sequence.toml``.
    name : str
    fps : float
    model : str
    n_frames : int
    camera_names : tuple of str
        In the sequence's (calibration's) order.
    marker_names : tuple of str
        Model marker names observed in this sequence (values of the marker map).
    rig : CameraRig
    """

    def __init__(self, path: Path, config: dict, rig, readers: dict):
        self.path = path
        self.config = config
        head = config["sequence"]
        self.name = str(head.get("name", path.name))
        self.fps = float(head["fps"])
        self.model = str(head.get("model", "bat52"))
        self.rig = rig
        self.camera_names = tuple(rig.names)
        self._readers = readers
        self.n_frames = next(iter(readers.values())).n_frames
        markers = config.get("markers", {})
        self.marker_names = tuple(str(v) for v in markers.values())
        self.marker_map = {str(k): str(v) for k, v in markers.items()}

    @property
    def has_frames(self) -> bool:
        """Whether the sequence has frames (videos or image folders) to track from."""
        return bool(self._readers)

    def __repr__(self) -> str:
        return (f"Sequence({str(self.path)!r}, cameras={list(self.camera_names)}, "
                f"n_frames={self.n_frames}, fps={self.fps})")

    def _reader(self, camera):
        if isinstance(camera, int | np.integer):
            camera = self.camera_names[int(camera)]
        try:
            return self._readers[str(camera)]
        except KeyError:
            raise KeyError(f"no camera {camera!r}; cameras are {list(self.camera_names)}") from None

    def frames(self, camera, index):
        """Frames of one camera, read lazily.

        Parameters
        ----------
        camera : str or int
            Camera name or position.
        index : int, slice or sequence of int
            Frame index (0-based) or indices.

        Returns
        -------
        (H, W) uint8 ndarray for an int index, ``(n, H, W)`` otherwise.
        """
        reader = self._reader(camera)
        if isinstance(index, int | np.integer):
            return reader.read(int(index))
        if isinstance(index, slice):
            index = range(*index.indices(self.n_frames))
        return np.stack([reader.read(int(i)) for i in index])

    def video_path(self, camera) -> Path:
        """The video file (or image folder) of a camera."""
        return self._reader(camera).path

    def _optional(self, key: str):
        name = self.config["sequence"].get(key)
        if name is None:
            default = self.path / f"{key}.nc"
            return read_netcdf(default) if default.is_file() else None
        return read_netcdf(self.path / name)

    @cached_property
    def observations(self) -> xr.Dataset | None:
        """The observations Dataset (``observations.nc``), or None when the folder has none."""
        return self._optional("observations")

    @cached_property
    def truth(self) -> xr.Dataset | None:
        """The simulated truth Dataset (``truth.nc``), or None when the folder has none."""
        return self._optional("truth")

    def close(self) -> None:
        """Release the video decoders (they reopen on the next read)."""
        for reader in self._readers.values():
            reader.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _load_config(path: Path) -> dict:
    toml_path = path / SEQUENCE_FILE
    if not toml_path.is_file():
        raise SequenceError(f"{toml_path}: sequence.toml not found (is {path} a sequence "
                            "folder?)")
    try:
        config = tomllib.loads(read_text(toml_path, "sequence.toml", error=SequenceError))
    except tomllib.TOMLDecodeError as exc:
        raise SequenceError(f"{toml_path}: not valid TOML ({exc})") from None
    head = config.get("sequence")
    if not isinstance(head, dict):
        raise SequenceError(f"{toml_path}: missing the [sequence] table")
    for key in ("fps", "cameras"):
        if key not in head:
            raise SequenceError(f"{toml_path}: [sequence] is missing {key!r}")
    fps = head["fps"]
    if isinstance(fps, bool) or not isinstance(fps, int | float) or not (
            np.isfinite(fps) and fps > 0):
        raise SequenceError(f"{toml_path}: fps must be a positive finite number (frames per "
                            f"second, e.g. fps = 1000); got {fps!r}")
    return config


def _check_frame_times(reader, fps: float) -> None:
    """A file with its own image times (a cine's time block) must be evenly spaced at ``fps``.

    The tracker takes frame ``k`` at ``k / fps``; a gap in the camera's clock (frames not
    recorded, a frame-rate change within the recording) would put every later frame at the
    wrong time, so a step more than 10 % away from ``1 / fps`` is a :class:`SequenceError`
    naming the file and the frames.
    """
    if getattr(reader, "timestamps_source", None) != "file":
        return
    steps = np.diff(reader.timestamps())
    bad = np.flatnonzero(np.abs(steps * fps - 1.0) > 0.1)
    if bad.size:
        k = int(bad[0])
        raise SequenceError(f"{reader.path}: images {k} and {k + 1} were taken "
                            f"{steps[k] * 1e3:.4f} ms apart by the file's own clock, but fps = "
                            f"{fps:g} means {1e3 / fps:.4f} ms ({bad.size} such step(s)): frames "
                            "are missing or the rate changed during the recording; batbench "
                            "tracks evenly spaced frames, so split the recording at the gap")


def _offset_readers(toml_path: Path, config: dict, readers: dict) -> dict:
    """Readers shifted by the per-camera frame offsets of ``sequence.toml`` (if any).

    ``[offsets]`` maps a camera to a non-negative frame offset: sequence frame ``k`` is frame
    ``k + offset`` of that camera's file (DLTdv and Argus offsets, as integers). Or
    ``[sequence] align = "trigger"`` computes them from files that record their trigger
    (Phantom, Photron), so that every camera's sequence frame ``k`` has the same frame number
    relative to the trigger. The sequence then has the frames every camera covers. A file
    that records its frame rate must agree with ``fps`` (to 0.1%).
    """
    head = config["sequence"]
    fps = float(head["fps"])
    for reader in readers.values():
        rate = getattr(reader, "fps", None)
        if rate is not None and abs(rate - fps) > 1e-3 * fps:
            raise SequenceError(f"{reader.path}: recorded at {rate:g} frames/s but {toml_path} "
                                f"says fps = {fps:g}")
        _check_frame_times(reader, fps)
    offsets = config.get("offsets")
    align = head.get("align")
    if offsets is None and align is None:
        return readers
    if align is not None:
        if align != "trigger" or offsets is not None:
            raise SequenceError(f"{toml_path}: align must be \"trigger\", and not given with an "
                                f"[offsets] table; got align = {align!r}")
        firsts = {}
        for cam, reader in readers.items():
            if not hasattr(reader, "first_frame_number"):
                raise SequenceError(f"{reader.path}: align = \"trigger\" needs files that "
                                    "record their trigger (Phantom .cine, Photron .cih); give "
                                    "[offsets] instead")
            firsts[cam] = int(reader.first_frame_number)
        start = max(firsts.values())
        offsets = {cam: start - first for cam, first in firsts.items()}
    if not isinstance(offsets, dict) or not set(offsets) <= set(readers):
        raise SequenceError(f"{toml_path}: [offsets] maps camera names {sorted(readers)} to "
                            f"frame offsets; got {offsets!r}")
    for cam, off in offsets.items():
        if not isinstance(off, int) or isinstance(off, bool) or off < 0:
            raise SequenceError(f"{toml_path}: offset of camera {cam!r} must be a non-negative "
                                f"integer number of frames; got {off!r} (shift all offsets so "
                                "the smallest is 0)")
    from batbench.io.highspeed import OffsetFrames

    full = {cam: int(offsets.get(cam, 0)) for cam in readers}
    n = min(r.n_frames - full[cam] for cam, r in readers.items())
    if n <= 0:
        raise SequenceError(f"{toml_path}: with offsets {full} the cameras share no frame")
    return {cam: OffsetFrames(r, full[cam], n) for cam, r in readers.items()}


def open_sequence(path) -> Sequence:
    """Open a sequence folder lazily.

    Parameters
    ----------
    path : str or Path
        The folder (or its ``sequence.toml``).

    Returns
    -------
    Sequence

    Raises
    ------
    SequenceError
        Naming the file: a missing ``sequence.toml``, calibration, video or image folder; a
        video that cannot be decoded or is truncated; cameras with different frame counts; a
        calibration whose cameras are not those of ``sequence.toml``; a frame count that
        disagrees with ``n_frames``.
    """
    path = Path(path)
    if path.name == SEQUENCE_FILE:
        path = path.parent
    config = _load_config(path)
    head = config["sequence"]
    cameras = [str(c) for c in head["cameras"]]
    calib_path = path / head.get("calibration", "calibration.toml")
    if not calib_path.is_file():
        raise SequenceError(f"{calib_path}: calibration file not found")
    try:
        rig = read_calibration(calib_path)
    except (CalibrationError, FormatError) as exc:
        raise SequenceError(f"{calib_path}: {exc}") from None
    if sorted(rig.names) != sorted(cameras):
        raise SequenceError(f"{calib_path}: cameras {list(rig.names)} are not the cameras "
                            f"{cameras} of {path / SEQUENCE_FILE}")
    if list(rig.names) != cameras:
        rig = rig.subset(cameras)
    videos = config.get("video", {})
    readers = {}
    for cam in cameras:
        name = videos.get(cam)
        if name is None:
            raise SequenceError(f"{path / SEQUENCE_FILE}: [video] has no entry for camera "
                                f"{cam!r}")
        readers[cam] = open_frames(path / name)
    readers = _offset_readers(path / SEQUENCE_FILE, config, readers)
    counts = {cam: r.n_frames for cam, r in readers.items()}
    if len(set(counts.values())) != 1:
        detail = ", ".join(f"{readers[c].path} has {n}" for c, n in counts.items())
        raise SequenceError(f"cameras have different frame counts: {detail}")
    for cam, reader in readers.items():
        size = tuple(rig[cam].size)
        if tuple(reader.size) != size:
            raise SequenceError(f"{reader.path}: frames are {reader.size[0]}x{reader.size[1]} "
                                f"px but {calib_path} says camera {cam!r} is "
                                f"{size[0]}x{size[1]}")
    n = next(iter(counts.values()))
    if "n_frames" in head and int(head["n_frames"]) != n:
        first = next(iter(readers.values())).path
        raise SequenceError(f"{first}: has {n} frames but {path / SEQUENCE_FILE} says "
                            f"n_frames = {head['n_frames']}")
    _check_observation_frames(path, head, n)
    return Sequence(path, config, rig, readers)


def _check_observation_frames(path: Path, head: dict, n_frames: int) -> None:
    """The observations (and truth) must have one entry per frame of the videos."""
    for key in ("observations", "truth"):
        name = head.get(key)
        file = path / (name or f"{key}.nc")
        if not file.is_file():
            continue
        try:
            with xr.open_dataset(file, engine="netcdf4") as ds:
                count = ds.sizes.get("frame")
        except (OSError, ValueError, RuntimeError, KeyError, IndexError) as exc:
            raise SequenceError(f"{file}: not a readable NetCDF file ({exc})") from None
        if count is not None and count != n_frames:
            raise SequenceError(f"{file}: has {count} frames but the videos have {n_frames}; "
                                "they must describe the same frames")
