"""DeepLabCut and SLEAP predictions (issue 13): files written in DLC's own layout with pandas,
read through movement; the likelihood -> sigma mapping checked against synthetic truth."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from batbench.cli import main
from batbench.errors import FormatError, InputError
from batbench.io import open_track, write_calibration
from batbench.io.markerless import (
    estimate_sigma_map,
    load_markerless_recording,
    read_markerless_points,
)
from batbench.model import load
from batbench.sim.kinematics import wingbeat
from batbench.sim.rig import corridor_rig

SCORER = "DLC_resnet50_batwingsDec1shuffle1_200000"


def true_sigma(likelihood):
    """The noise (px per axis) the synthetic tracker makes at a likelihood."""
    return 0.5 + 4.0 * (1.0 - np.asarray(likelihood)) ** 2


@pytest.fixture(scope="module")
def flight():
    """A simulated flight seen by 4 cameras: true pixels and noisy predictions with likelihoods.

    Each prediction's likelihood is drawn uniformly in [0.3, 1] and its pixel noise has the
    standard deviation ``true_sigma(likelihood)`` per axis.
    """
    rng = np.random.default_rng(11)
    model = load("bat52")
    fl = wingbeat(model, 240, rng=rng)
    xyz = model.marker_positions(fl.q)                        # (F, M, 3)
    rig = corridor_rig(xyz.reshape(-1, 3), n_camera=4)
    uv = rig.project(xyz)                                     # (F, C, M, 2)
    lik = rng.uniform(0.3, 1.0, uv.shape[:-1])
    noisy = uv + rng.normal(size=uv.shape) * true_sigma(lik)[..., None]
    return {"model": model, "rig": rig, "uv": uv, "noisy": noisy, "lik": lik,
            "names": list(model.marker_names)}


def dlc_frame(uv, lik, bodyparts, scorer=SCORER, individuals=None) -> pd.DataFrame:
    """A DataFrame in DeepLabCut's layout: (scorer, bodyparts, coords) columns, frame index."""
    if individuals is None:
        cols = pd.MultiIndex.from_product([[scorer], bodyparts, ["x", "y", "likelihood"]],
                                          names=["scorer", "bodyparts", "coords"])
        data = np.concatenate([uv, lik[..., None]], axis=-1).reshape(uv.shape[0], -1)
    else:
        cols = pd.MultiIndex.from_product([[scorer], individuals, bodyparts,
                                           ["x", "y", "likelihood"]],
                                          names=["scorer", "individuals", "bodyparts",
                                                 "coords"])
        data = np.concatenate([uv, lik[..., None]], axis=-1)
        data = np.concatenate([data] * len(individuals), axis=1).reshape(uv.shape[0], -1)
    return pd.DataFrame(data, columns=cols)


def write_dlc(path, df):
    """Save as DeepLabCut does: ``to_hdf(key="df_with_missing", format="table")`` or CSV."""
    if path.suffix == ".h5":
        df.to_hdf(path, key="df_with_missing", format="table", mode="w")
    else:
        df.to_csv(path)
    return path


@pytest.fixture(scope="module")
def dlc_files(flight, tmp_path_factory):
    """One DLC .h5 per camera with the lab's own body-part names, and a marker map."""
    d = tmp_path_factory.mktemp("dlc")
    bodyparts = [f"bp_{n}" for n in flight["names"]]
    files = [write_dlc(d / f"cam{c}DLC_resnet50.h5",
                       dlc_frame(flight["noisy"][:, c], flight["lik"][:, c], bodyparts))
             for c in range(len(flight["rig"]))]
    (d / "map.toml").write_text("[markers]\n" + "".join(
        f'bp_{n} = "{n}"\n' for n in flight["names"]))
    write_calibration(flight["rig"], d / "calibration.toml")
    return d, files


def test_dlc_h5_imports_right_markers_and_cameras(flight, dlc_files):
    d, files = dlc_files
    rig = flight["rig"]
    rec = load_markerless_recording(files, rig, marker_map=d / "map.toml", fps=500,
                                    valid_markers=flight["model"].marker_names)
    obs = rec.observations
    assert list(obs.camera.values) == list(rig.names)
    assert list(obs.marker.values) == flight["names"]
    assert rec.landmarks == tuple(f"bp_{n}" for n in flight["names"])
    uv = obs.uv.transpose("frame", "camera", "marker", "uv_axis").values
    keep = flight["lik"] >= 0.6
    np.testing.assert_allclose(uv[keep], flight["noisy"][keep], rtol=1e-12)
    assert np.all(np.isnan(uv[~keep]))
    np.testing.assert_allclose(obs.likelihood.values, flight["lik"], rtol=1e-12)
    sigma = obs.sigma.values
    assert np.all(np.isfinite(sigma[keep])) and np.all(np.isnan(sigma[~keep]))
    np.testing.assert_allclose(sigma[keep], rec.sigma_map(flight["lik"][keep]))
    np.testing.assert_allclose(obs.sigma_map_sigma.values, rec.sigma_map.sigma)
    assert obs.attrs["source_software"] == "DeepLabCut" and obs.attrs["fps"] == 500


def test_dlc_csv_and_file_order_is_camera_order(flight, tmp_path):
    """A CSV written by pandas like DLC's; swapping two files swaps the cameras' points."""
    rig = flight["rig"]
    names = flight["names"]
    files = [write_dlc(tmp_path / f"c{c}.csv",
                       dlc_frame(flight["noisy"][:, c], flight["lik"][:, c], names))
             for c in range(len(rig))]
    pts = read_markerless_points(files[2])
    assert pts.source_software == "DeepLabCut" and pts.names == tuple(names)
    np.testing.assert_allclose(pts.uv, flight["noisy"][:, 2], rtol=1e-9)
    swapped = [files[1], files[0], files[2], files[3]]
    a = load_markerless_recording(files, rig).observations.uv.values
    b = load_markerless_recording(swapped, rig).observations.uv.values
    np.testing.assert_array_equal(a[:, 0], b[:, 1])


def test_dlc_bodyparts_not_in_marker_map_is_named_error(flight, dlc_files, tmp_path):
    d, files = dlc_files
    (tmp_path / "map.toml").write_text('[markers]\nbp_body_front = "body_front"\n'
                                       'wingtip = "left_d3_tip"\n')
    with pytest.raises(FormatError, match=r"cam0DLC_resnet50\.h5.*wingtip"):
        load_markerless_recording(files, flight["rig"], marker_map=tmp_path / "map.toml")
    with pytest.raises(InputError, match="one file per camera"):
        load_markerless_recording(files[:3], flight["rig"])


def test_bad_and_multi_animal_files_are_named_errors(flight, tmp_path):
    bad = tmp_path / "cam0.h5"
    bad.write_bytes(b"not hdf5 at all")
    with pytest.raises(FormatError, match="cam0.h5"):
        read_markerless_points(bad)
    multi = write_dlc(tmp_path / "ma.h5", dlc_frame(flight["noisy"][:, 0], flight["lik"][:, 0],
                                                    flight["names"], individuals=["b1", "b2"]))
    with pytest.raises(FormatError, match="2 individuals"):
        read_markerless_points(multi)
    assert read_markerless_points(multi, individual="b2").uv.shape == flight["noisy"][:, 0].shape


def test_sleap_analysis_file_through_movement_writer(flight, tmp_path):
    """A SLEAP analysis .h5 written by movement's own SLEAP writer reads back the same."""
    from movement.io import load_poses, save_poses

    c = 1
    ds = load_poses.from_numpy(np.transpose(flight["noisy"][:, c], (0, 2, 1))[..., None],
                               flight["lik"][:, c][..., None], individual_names=["bat"],
                               keypoint_names=flight["names"])
    save_poses.to_sleap_analysis_file(ds, tmp_path / "cam1.analysis.h5")
    pts = read_markerless_points(tmp_path / "cam1.analysis.h5")
    assert pts.source_software == "SLEAP" and pts.names == tuple(flight["names"])
    np.testing.assert_allclose(pts.uv, flight["noisy"][:, c], rtol=1e-6)
    np.testing.assert_allclose(pts.likelihood, flight["lik"][:, c], rtol=1e-6)


def test_sigma_map_recovers_the_true_noise(flight):
    """The mapping estimated from reprojection residuals against the noise actually added."""
    keep = flight["lik"] >= 0.6
    uv = np.where(keep[..., None], flight["noisy"], np.nan)
    sm = estimate_sigma_map(flight["rig"], uv, np.where(keep, flight["lik"], np.nan))
    assert len(sm.sigma) >= 6 and np.all(sm.count >= 50)
    truth = true_sigma(sm.likelihood)
    rel = sm.sigma / truth - 1
    # ~1200 views per bin: the median estimator's sampling sd is ~2 % of sigma
    assert np.max(np.abs(rel)) < 0.08, rel
    assert np.mean(np.abs(rel)) < 0.04, rel
    # the noise at the lowest likelihoods is twice that at the highest: the map resolves it
    assert sm.sigma[0] > 1.8 * sm.sigma[-1]


def test_track_cli_with_dlc(flight, dlc_files, tmp_path, capsys):
    d, files = dlc_files
    out = tmp_path / "r.nc"
    assert main(["track", "--dlc", *map(str, files), "--calibration",
                 str(d / "calibration.toml"), "--marker-map", str(d / "map.toml"),
                 "--fps", "500", "--stop", "25", "--no-personalise", "--quiet",
                 "--out", str(out)]) == 0
    assert "likelihood -> sigma" in capsys.readouterr().out
    ds = open_track(out)
    assert list(ds.camera.values) == list(flight["rig"].names)
    assert set(ds.marker.values) == set(flight["names"])
    assert int(ds.q.notnull().all("dof").sum()) >= 24


def test_likelihood_sigma_benchmark_fast_version(benchmarks, capsys, tmp_path):
    bench = benchmarks("likelihood_sigma")
    assert bench.main(["--frames", "60", "--figure", str(tmp_path / "f.png")]) == 0
    out = capsys.readouterr().out
    assert "mean |error|" in out and (tmp_path / "f.png").stat().st_size > 10_000


def write_slp(path, tracks: dict, names):
    """A SLEAP ``.slp`` written by sleap-io: one PredictedInstance per track and frame.

    ``tracks`` maps a track name to ``(uv (frame, keypoint, 2), score (frame, keypoint))``;
    a frame whose points are all NaN gets no instance (as SLEAP leaves it).
    """
    import sleap_io as sio

    skeleton = sio.Skeleton(list(names))
    track_objs = {name: sio.Track(name) for name in tracks}
    video = sio.Video(filename=str(path.with_suffix(".mp4")), backend=None, open_backend=False)
    n_frames = next(iter(tracks.values()))[0].shape[0]
    frames = []
    for f in range(n_frames):
        instances = [sio.PredictedInstance.from_numpy(points_data=uv[f], point_scores=score[f],
                                                      score=1.0, skeleton=skeleton,
                                                      track=track_objs[name])
                     for name, (uv, score) in tracks.items() if np.isfinite(uv[f]).any()]
        frames.append(sio.LabeledFrame(video=video, frame_idx=f, instances=instances))
    sio.Labels(labeled_frames=frames, videos=[video], skeletons=[skeleton],
               tracks=list(track_objs.values())).save(str(path))
    return path


@pytest.fixture(scope="module")
def slp_files(flight, tmp_path_factory):
    """One two-animal SLEAP .slp per camera: ``bat`` is the flight, ``other`` a second bat
    40 px to the side; the first 30 frames only, to keep sleap-io's writing short."""
    d = tmp_path_factory.mktemp("slp")
    n = 30
    files = []
    for c in range(len(flight["rig"])):
        uv, lik = flight["noisy"][:n, c], flight["lik"][:n, c]
        files.append(write_slp(d / f"cam{c}.slp", {"other": (uv + 40.0, lik[:, ::-1]),
                                                   "bat": (uv, lik)}, flight["names"]))
    write_calibration(flight["rig"], d / "calibration.toml")
    return d, files, n


def test_sleap_slp_written_by_sleap_io_one_animal_of_two(flight, slp_files):
    d, files, n = slp_files
    pts = read_markerless_points(files[2], individual="bat")
    assert pts.source_software == "SLEAP" and pts.names == tuple(flight["names"])
    # .slp stores float32 pixels: equal to 1e-4 px at these coordinates
    np.testing.assert_allclose(pts.uv, flight["noisy"][:n, 2], atol=1e-3)
    np.testing.assert_allclose(pts.likelihood, flight["lik"][:n, 2], atol=1e-6)
    other = read_markerless_points(files[2], individual="other")
    np.testing.assert_allclose(other.uv, flight["noisy"][:n, 2] + 40.0, atol=1e-3)
    with pytest.raises(FormatError, match=r"cam2\.slp: 2 individuals.*--individual"):
        read_markerless_points(files[2])
    with pytest.raises(FormatError, match=r"cam2\.slp: no individual 'bat3'.*'bat'"):
        read_markerless_points(files[2], individual="bat3")
    damaged = d / "damaged.slp"
    damaged.write_bytes(files[2].read_bytes()[:5000])
    with pytest.raises(FormatError, match=r"damaged\.slp"):
        read_markerless_points(damaged)


def test_track_cli_individual_from_multi_animal_slp(flight, slp_files, tmp_path, capsys):
    d, files, n = slp_files
    out = tmp_path / "r.nc"
    args = ["track", "--dlc", *map(str, files), "--calibration", str(d / "calibration.toml"),
            "--fps", "500", "--no-personalise", "--quiet", "--out", str(out)]
    assert main(args) == 2
    assert "--individual" in capsys.readouterr().err
    assert main([*args, "--individual", "bat"]) == 0
    ds = open_track(out)
    assert ds.sizes["frame"] == n and int(ds.q.notnull().all("dof").sum()) >= n - 1
    obs = ds["observed_uv"].sel(marker=flight["names"]).transpose(
        "frame", "camera", "marker", "uv_axis").values
    keep = flight["lik"][:n] >= 0.6
    seen = np.isfinite(obs).all(-1)           # the tracker may reject a few outliers
    assert not np.any(seen & ~keep) and seen.sum() > 0.9 * keep.sum()
    # the points of "bat", not of "other" (40 px away)
    np.testing.assert_allclose(obs[seen], flight["noisy"][:n][seen], atol=1e-3)
    assert main(["track", "--points", "x.csv", "--individual", "bat", "--out",
                 str(tmp_path / "p.nc")]) == 2
    assert "--individual" in capsys.readouterr().err
