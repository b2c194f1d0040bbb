"""2D points from markerless trackers: DeepLabCut (``.h5``/``.csv``) and SLEAP (``.slp``,
analysis ``.h5``) predictions, one file per camera, read through ``movement``'s loaders.

Pixel convention: DeepLabCut and SLEAP (file format ≥ 1.1, what sleap-io reads) both give
image-array coordinates — origin top-left, first pixel centre at 0 — which is OpenCV's and
batbench's (reference/formats.md §2.9), so points are taken as they are.

A likelihood (DLC) or instance-point score (SLEAP) comes with each point. Points below a
threshold are missing; the others get a standard deviation from a likelihood → σ mapping
**estimated from the recording itself** (:func:`estimate_sigma_map`): the points are
triangulated with the calibration, each view's reprojection residual is corrected for the
part of the noise the triangulation absorbed (its leverage), and the residuals are pooled in
likelihood bins. The mapping is stored in the observations (``sigma_map_*`` variables).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from batbench import schema
from batbench.cameras import CameraRig, projection_jacobian, triangulate
from batbench.errors import FormatError, InputError

__all__ = [
    "DEFAULT_LIKELIHOOD_THRESHOLD",
    "MarkerlessPoints",
    "SigmaMap",
    "MarkerlessRecording",
    "read_markerless_points",
    "estimate_sigma_map",
    "load_markerless_recording",
]

DEFAULT_LIKELIHOOD_THRESHOLD = 0.6
"""DeepLabCut's default ``pcutoff``: points below it are treated as not detected."""

# median of a chi-square with 2 degrees of freedom: |r|^2 / sigma^2 of an isotropic 2D residual
_CHI2_2_MEDIAN = 2.0 * np.log(2.0)


@dataclass(frozen=True, eq=False)
class MarkerlessPoints:
    """The predictions of one camera's file.

    Attributes
    ----------
    path : Path
    source_software : str
        ``"DeepLabCut"`` or ``"SLEAP"``.
    names : tuple of str
        Body parts (keypoints) in file order.
    uv : (frame, keypoint, 2) ndarray
        OpenCV pixels (the files' own convention); NaN where not predicted.
    likelihood : (frame, keypoint) ndarray
        The tracker's likelihood/score per point (NaN where not predicted).
    """

    path: Path
    source_software: str
    names: tuple[str, ...]
    uv: np.ndarray
    likelihood: np.ndarray


def _detect_software(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix == ".slp":
        return "SLEAP"
    if suffix == ".csv":
        return "DeepLabCut"
    if suffix in (".h5", ".hdf5"):
        import h5py

        try:
            with h5py.File(path, "r") as f:
                keys = set(f.keys())
        except OSError as exc:
            raise FormatError(f"{path}: not a readable HDF5 file ({exc})") from None
        if "df_with_missing" in keys:
            return "DeepLabCut"
        if "tracks" in keys:
            return "SLEAP"
        raise FormatError(f"{path}: an HDF5 file that is neither DeepLabCut predictions "
                          "('df_with_missing' table) nor a SLEAP analysis file ('tracks' "
                          f"dataset); it holds {sorted(keys)}")
    raise FormatError(f"{path}: not a DeepLabCut (.h5, .csv) or SLEAP (.slp, analysis .h5) "
                      "predictions file")


def read_markerless_points(path, *, individual: str | None = None) -> MarkerlessPoints:
    """Read one camera's DeepLabCut or SLEAP predictions through ``movement``.

    Parameters
    ----------
    path : str or Path
        DeepLabCut ``.h5``/``.csv``, SLEAP ``.slp`` or SLEAP analysis ``.h5`` (told apart by
        content).
    individual : str, keyword-only
        Which animal of a multi-animal file to take (required when the file has several).

    Returns
    -------
    MarkerlessPoints

    Raises
    ------
    FormatError
        Naming the file: missing, unreadable, not one of these layouts (movement's own
        validation message is included), 3D rather than 2D, or several individuals without
        ``individual``.
    """
    from movement.io import load_dataset

    path = Path(path)
    if not path.is_file():
        raise FormatError(f"{path}: predictions file not found")
    software = _detect_software(path)
    try:
        ds = load_dataset(path, software)
    except (ValueError, OSError, KeyError, TypeError, IndexError) as exc:
        raise FormatError(f"{path}: cannot read it as {software} predictions ({exc})") from None
    if ds.sizes.get("space") != 2:
        raise FormatError(f"{path}: expected 2D predictions, got {ds.sizes.get('space')} "
                          "spatial coordinates")
    individuals = [str(v) for v in ds["individuals"].values]
    if individual is None:
        if len(individuals) != 1:
            raise FormatError(f"{path}: {len(individuals)} individuals {individuals}; say which "
                              "bat to track (batbench track --individual NAME, or "
                              "individual=NAME)")
        individual = individuals[0]
    elif individual not in individuals:
        raise FormatError(f"{path}: no individual {individual!r}; the file has {individuals}")
    one = ds.sel(individuals=individual)
    try:
        uv = one["position"].transpose("time", "keypoints", "space").values.astype(float)
        lik = one["confidence"].transpose("time", "keypoints").values.astype(float)
    except (ValueError, TypeError) as exc:    # a cell that is not a number (fuzzing, issue 15)
        raise FormatError(f"{path}: a value that is not a number ({exc})") from None
    names = tuple(str(k) for k in ds["keypoints"].values)
    lik = np.where(np.isfinite(uv).all(-1), lik, np.nan)
    return MarkerlessPoints(path, software, names, uv, lik)


# --------------------------------------------------------------------------------------------
# likelihood -> sigma
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class SigmaMap:
    """A likelihood → 2D standard deviation mapping estimated from a recording.

    Attributes
    ----------
    likelihood : (bin,) ndarray
        Median likelihood of the observations in each bin.
    edges : (bin + 1,) ndarray
        Bin edges (likelihood).
    sigma : (bin,) ndarray
        Estimated standard deviation per image axis of an observation in the bin, px.
    count : (bin,) ndarray of int
        Observations (camera views of triangulated points) behind each bin.
    """

    likelihood: np.ndarray
    edges: np.ndarray
    sigma: np.ndarray
    count: np.ndarray

    def __call__(self, likelihood) -> np.ndarray:
        """σ (px) of observations of the given likelihoods: linear between bin medians, the
        end bins' values beyond them; NaN for NaN."""
        lik = np.asarray(likelihood, dtype=float)
        out = np.interp(np.where(np.isfinite(lik), lik, 0.0), self.likelihood, self.sigma)
        return np.where(np.isfinite(lik), out, np.nan)


def _weighted_triangulation(rig: CameraRig, uv, weight, x0, n_iter: int):
    """Gauss-Newton refinement of points ``x0 (F, M, 3)`` under per-view weights ``(F, C, M)``.

    Returns the points, the residuals ``(F, C, M, 2)`` and each view's 2 x 2 block of the
    weighted hat matrix ``(F, C, M, 2, 2)`` (their traces sum to 3 per point).
    """
    x = x0.copy()
    w = np.where(np.isfinite(uv).all(-1), weight, 0.0)
    uv0 = np.nan_to_num(uv)
    for step in range(n_iter + 1):
        r = np.where(w[..., None] > 0, uv0 - rig.project(x), 0.0)      # (F, C, M, 2)
        jac = projection_jacobian(rig, x)                                # (F, C, M, 2, 3)
        jac = np.where(np.isfinite(jac), jac, 0.0)
        wj = w[..., None, None] * jac
        a = np.einsum("fcmki,fcmkj->fmij", wj, jac)
        b = np.einsum("fcmki,fcmk->fmi", wj, r)
        ok = np.linalg.det(a) > 0
        a_safe = np.where(ok[..., None, None], a, np.eye(3))
        if step == n_iter:          # the residuals and normal matrix at the final point
            break
        x = x + np.where(ok[..., None], np.linalg.solve(a_safe, b[..., None])[..., 0], 0.0)
    # each view's 2 x 2 block of the weighted hat matrix, W_i J_i A^-1 J_i^T (solve, no inverse)
    jt = np.moveaxis(jac, -1, -2)                                        # (F, C, M, 3, 2)
    y = np.linalg.solve(a_safe[:, None], jt)
    hat = w[..., None, None] * np.einsum("fcmki,fcmij->fcmkj", jac, y)
    hat = np.where(ok[:, None, :, None, None], hat, np.nan)
    return x, r, hat


def estimate_sigma_map(rig: CameraRig, uv, likelihood, *, n_bins: int = 8,
                       min_per_bin: int = 50, n_iter: int = 4,
                       min_dof_fraction: float = 0.2) -> SigmaMap:
    """Estimate σ(likelihood) from reprojection residuals of the recording's own points.

    Parameters
    ----------
    rig : CameraRig
        The calibration (C cameras).
    uv : (frame, C, M, 2) array_like
        Observed pixels, NaN = missing (already thresholded).
    likelihood : (frame, C, M) array_like
        Likelihood of each observation.
    n_bins : int, keyword-only
        Likelihood bins (equal counts); merged until each holds ``min_per_bin`` usable
        residuals.
    n_iter : int, keyword-only
        Reweighting rounds (each triangulates with the current σ as weights).
    min_dof_fraction : float, keyword-only
        Views whose residual keeps less than this fraction of the noise along some image axis
        (smallest eigenvalue of ``I - H_ii``) are not used: a point seen twice leaves one
        degree of freedom for four numbers.

    Returns
    -------
    SigmaMap

    Raises
    ------
    InputError
        Too few points seen by two or more cameras to estimate anything.

    Notes
    -----
    Each point seen by two or more cameras is triangulated by weighted least squares with
    weights ``1/σ(ℓ)²`` (Gauss-Newton from the linear triangulation). For weighted least
    squares with the right weights, a view's residual has covariance ``σ² (I - H_ii)``, ``H_ii``
    its 2 x 2 block of the hat matrix (traces summing to 3 per point). So
    ``rᵀ (I - H_ii)⁻¹ r`` is ``σ²`` times a χ²₂ variable; per bin, σ² is its median divided by
    the χ²₂ median ``2 ln 2`` (the median, not the mean, so that mislabelled points with a high
    likelihood do not inflate the bin; whitening first makes the median exact, where the plain
    ``|r|²`` of an anisotropic residual would bias it low). σ(ℓ) is updated and the
    triangulation reweighted ``n_iter`` times.
    """
    uv = np.asarray(uv, dtype=float)
    lik = np.asarray(likelihood, dtype=float)
    if uv.ndim != 4 or uv.shape[-1] != 2 or lik.shape != uv.shape[:-1]:
        raise InputError(f"uv must be (frame, camera, marker, 2) and likelihood (frame, "
                         f"camera, marker); got {uv.shape} and {lik.shape}")
    seen = np.isfinite(uv).all(-1) & np.isfinite(lik)
    n_views = seen.sum(axis=1)                                           # (F, M)
    multi = n_views >= 2
    usable_views = seen & multi[:, None]
    if usable_views.sum() < 2 * min_per_bin:
        raise InputError(f"only {int(multi.sum())} points are seen by two or more cameras "
                         f"above the likelihood threshold ({int(usable_views.sum())} views): "
                         "too few to estimate sigma from the data; give a fixed sigma instead")
    uv_m = np.where(usable_views[..., None], uv, np.nan)
    x0 = triangulate(rig, uv_m)                                          # (F, M, 3)
    ls = lik[usable_views]
    q = np.quantile(ls, np.linspace(0, 1, n_bins + 1))
    edges = np.unique(q)
    edges[0], edges[-1] = -np.inf, np.inf
    sigma_obs = np.where(usable_views, 1.0, np.nan)
    result = None
    for _ in range(n_iter):
        weight = np.where(usable_views, 1.0 / np.where(usable_views, sigma_obs, 1.0) ** 2, 0.0)
        _x, r, hat = _weighted_triangulation(rig, uv_m, weight, x0, n_iter=3)
        # cov(r) = sigma^2 G with G = I - hat: whiten by G so |r_w|^2 / sigma^2 is chi-square 2
        g = np.eye(2) - np.nan_to_num(hat)
        dof = np.linalg.eigvalsh(g)[..., 0]
        good = usable_views & np.isfinite(hat).all((-1, -2)) & (dof >= min_dof_fraction)
        g_safe = np.where(good[..., None, None], g, np.eye(2))
        z = np.einsum("...k,...k->...", r, np.linalg.solve(g_safe, r[..., None])[..., 0])
        z = np.where(good, z, np.nan)
        zl, ll = z[good], lik[good]
        bins = _merge_bins(edges, ll, min_per_bin)
        centres, sig, count = [], [], []
        for lo, hi in zip(bins[:-1], bins[1:], strict=True):
            inside = (ll >= lo) & (ll < hi)
            centres.append(np.median(ll[inside]))
            sig.append(np.sqrt(np.median(zl[inside]) / _CHI2_2_MEDIAN))
            count.append(int(inside.sum()))
        finite_edges = np.array(bins, dtype=float)
        finite_edges[0], finite_edges[-1] = ll.min(), ll.max()
        result = SigmaMap(np.array(centres), finite_edges, np.array(sig), np.array(count))
        sigma_obs = np.where(usable_views, result(lik), np.nan)
    return result


def _merge_bins(edges: np.ndarray, values: np.ndarray, min_count: int) -> list[float]:
    """Merge adjacent bins of ``edges`` until every bin holds ``min_count`` values."""
    bins = list(edges)
    while len(bins) > 2:
        counts = np.histogram(values, bins=np.array(bins))[0]
        k = int(np.argmin(counts))
        if counts[k] >= min_count:
            break
        # drop the inner edge on the side of the smaller neighbour
        if k == 0:
            del bins[1]
        elif k == len(counts) - 1:
            del bins[-2]
        else:
            del bins[k if counts[k - 1] <= counts[k + 1] else k + 1]
    return bins


# --------------------------------------------------------------------------------------------
# a recording
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MarkerlessRecording:
    """Markerless predictions of C cameras as a rig and an Observations Dataset.

    Attributes
    ----------
    rig : CameraRig
    observations : xarray.Dataset
        ``uv``, ``sigma`` (from :attr:`sigma_map`), ``source`` (imported), ``likelihood``, and
        the mapping as ``sigma_map_likelihood``/``sigma_map_sigma``/``sigma_map_count``
        (dimension ``likelihood_bin``); attrs ``likelihood_threshold``, ``source_software``.
    sigma_map : SigmaMap
    landmarks : tuple of str
        The files' body parts behind each ``marker``.
    custom_markers : tuple of CustomMarker
    """

    rig: CameraRig
    observations: object
    sigma_map: SigmaMap
    landmarks: tuple[str, ...]
    custom_markers: tuple = ()

    @property
    def model_custom_markers(self) -> list[tuple]:
        """``(name, segment, offset)`` triples for :meth:`ArticulatedModel.with_custom_markers`."""
        return [(c.name, c.segment, c.offset) for c in self.custom_markers]


def load_markerless_recording(files: Sequence, rig: CameraRig, *, marker_map=None, fps=None,
                              threshold: float = DEFAULT_LIKELIHOOD_THRESHOLD,
                              individual: str | None = None, valid_markers=None,
                              segments=None) -> MarkerlessRecording:
    """Read one DeepLabCut/SLEAP file per camera and build the observations.

    Parameters
    ----------
    files : sequence of path
        One predictions file per camera, **in the calibration's camera order**.
    rig : CameraRig
        The calibration.
    marker_map : path, optional
        TOML ``[markers]`` (body part → model marker; the rules of the DLTdv path:
        :func:`batbench.io.read_marker_map`). Body parts it does not name are dropped; without
        it the body parts keep their names.
    fps : float, optional
        Frame rate (default 1: time in frames).
    threshold : float, keyword-only
        Points whose likelihood is below it are missing (default 0.6, DLC's ``pcutoff``).
    individual : str, keyword-only
        Animal to take from multi-animal files.
    valid_markers, segments : sequence of str, optional
        The model's markers and segments, to check the map against.

    Raises
    ------
    InputError
        Not one file per camera.
    FormatError
        Naming the file: a file whose body parts differ from the first file's, lack ones the
        marker map names, or whose frame count differs.
    """
    from batbench.io.dltdv import CustomMarker, read_marker_map

    files = [Path(f) for f in files]
    if len(files) != len(rig):
        raise InputError(f"{len(files)} predictions files for {len(rig)} cameras "
                         f"({', '.join(rig.names)}): give one file per camera, in the "
                         "calibration's order")
    if not 0.0 <= float(threshold) <= 1.0:
        raise InputError(f"likelihood threshold must be in [0, 1]; got {threshold}")
    points = [read_markerless_points(f, individual=individual) for f in files]
    first = points[0]
    mapping = None
    if marker_map is not None:
        mapping = read_marker_map(marker_map, valid_markers=valid_markers, segments=segments)
    for p in points:
        if mapping is not None:
            missing = [k for k in mapping if k not in p.names]
            if missing:
                raise FormatError(f"{p.path}: body part(s) {missing} named in the marker map "
                                  f"{marker_map} are not in this {p.source_software} file, "
                                  f"which has {list(p.names)}; fix the map's left-hand names")
        elif p.names != first.names:
            raise FormatError(f"{p.path}: body parts {list(p.names)} differ from those of "
                              f"{first.path} ({list(first.names)}); give a marker map")
        if p.uv.shape[0] != first.uv.shape[0]:
            raise FormatError(f"{p.path}: {p.uv.shape[0]} frames, but {first.path} has "
                              f"{first.uv.shape[0]}; the cameras' files must cover the same "
                              "frames")
    landmarks = list(mapping) if mapping is not None else list(first.names)
    uv = np.stack([p.uv[:, [p.names.index(k) for k in landmarks]] for p in points], axis=1)
    lik = np.stack([p.likelihood[:, [p.names.index(k) for k in landmarks]] for p in points],
                   axis=1)
    keep = np.isfinite(uv).all(-1) & (lik >= threshold)
    uv = np.where(keep[..., None], uv, np.nan)
    sigma_map = estimate_sigma_map(rig, uv, np.where(keep, lik, np.nan))
    sigma = np.where(keep, sigma_map(lik), np.nan)
    if mapping is not None:
        markers = [v.name if isinstance(v, CustomMarker) else v for v in mapping.values()]
        custom = tuple(v for v in mapping.values() if isinstance(v, CustomMarker))
    else:
        markers, custom = landmarks, ()
    obs = schema.observations_dataset(
        uv, sigma, np.where(keep, int(schema.Source.IMPORTED), int(schema.Source.NONE)),
        frames=np.arange(uv.shape[0]), fps=float(fps) if fps else 1.0, cameras=rig.names,
        markers=markers, title=f"imported from {first.source_software} predictions",
        source_file=" ".join(f.name for f in files),
        source_software=first.source_software,
        likelihood_threshold=float(threshold),
        pixel_convention_of_file="origin top-left, first pixel centre 0 (as OpenCV)")
    obs["likelihood"] = (("frame", "camera", "marker"), lik)
    obs["sigma_map_likelihood"] = ("likelihood_bin", sigma_map.likelihood)
    obs["sigma_map_sigma"] = ("likelihood_bin", sigma_map.sigma)
    obs["sigma_map_count"] = ("likelihood_bin", sigma_map.count)
    obs = schema.annotate(obs)
    return MarkerlessRecording(rig=rig, observations=obs, sigma_map=sigma_map,
                               landmarks=tuple(landmarks), custom_markers=custom)
