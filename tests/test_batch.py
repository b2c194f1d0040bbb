"""``batbench batch`` / ``track_many`` / ``open_tracks`` (issue 14), on small simulated flights."""

from __future__ import annotations

import os
import signal
import socket
import threading
import time

import numpy as np
import pytest
import xarray as xr

import batbench
from batbench.batch import read_manifest, track_many
from batbench.cli import main
from batbench.errors import ManifestError, SchedulerUnavailableError, TrackMismatchError
from batbench.sim import SimulationConfig, simulate

N_FRAMES = 24


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    """Three small simulated sequence folders and a manifest naming them and a missing one.

    Tracked in marker mode, so the frames are never read: 384 x 384 px renders seven times
    fewer pixels than the default 1024 x 1024 (the rig's focal lengths follow the size)."""
    root = tmp_path_factory.mktemp("batch")
    for k, seed in enumerate((41, 42, 43)):
        simulate(root / "seqs" / f"f{k}", SimulationConfig(n_frames=N_FRAMES, seed=seed,
                                                            size=(384, 384)), progress=False)
    (root / "manifest.toml").write_text(
        '[defaults]\nmode = "markers"\nno_personalise = true\n\n'
        '[[flight]]\nname = "a"\nsequence = "seqs/f0"\n\n'
        '[[flight]]\nname = "b"\nsequence = "seqs/f1"\nsmooth = true\n\n'
        '[[flight]]\nname = "gone"\nsequence = "seqs/not_there"\n\n'
        '[[flight]]\nname = "c"\nsequence = "seqs/f2"\n')
    return root


def same_track(a: xr.Dataset, b: xr.Dataset):
    """Equal values, coordinates and attributes, except the creation time."""
    xr.testing.assert_identical(a.assign_attrs(created=""), b.assign_attrs(created=""))


@pytest.fixture(scope="module")
def serial(flights, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    result = track_many(flights / "manifest.toml", out, workers=0, progress=False)
    return out, result


def test_serial_results_are_the_track_commands_and_missing_folder_is_a_row(flights, serial,
                                                                           tmp_path):
    out, result = serial
    assert [f.status for f in result.flights] == ["done", "done", "failed", "done"]
    assert "seqs/not_there does not exist" in result["gone"].error
    assert "ManifestError" in result["gone"].error
    assert all(result[n].frames == N_FRAMES for n in "abc")
    # the same file `batbench track` writes for the same inputs
    single = tmp_path / "b.nc"
    assert main(["track", str(flights / "seqs" / "f1"), "--mode", "markers", "--smooth",
                 "--no-personalise", "--out", str(single), "--quiet"]) == 0
    same_track(xr.open_dataset(out / "b.nc"), xr.open_dataset(single))
    assert xr.open_dataset(out / "b.nc").attrs["smoothed"] == 1
    with xr.open_dataset(out / "a.nc") as ds:
        assert ds.attrs["smoothed"] == 0
        assert result["a"].diverged == int(ds["diverged"].sum())
        ratio = float((ds["nis"] / ds["n_measurements"]).mean())
        assert result["a"].nis_per_measurement == pytest.approx(ratio)
    assert "FAILED" in result.table() and "3 of 4 flights" in result.table()


def test_resume_skips_only_complete_results_of_the_same_arguments(flights, serial, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    for name in ("a", "b", "c"):
        for suffix in (".nc", ".done.json"):
            (out / f"{name}{suffix}").write_bytes((serial[0] / f"{name}{suffix}").read_bytes())
    # a: complete; b: truncated (as a copy interrupted by hand would leave it); c: no record
    data = (out / "b.nc").read_bytes()
    (out / "b.nc").write_bytes(data[: len(data) // 2])
    (out / "c.done.json").unlink()
    result = track_many(flights / "manifest.toml", out, workers=0, progress=False)
    assert result["a"].status == "skipped"
    assert result["b"].status == "done" and result["c"].status == "done"
    same_track(xr.open_dataset(out / "b.nc"), xr.open_dataset(serial[0] / "b.nc"))
    assert not list(out.glob(".*partial*"))


def test_batch_command_exit_code_and_summary(flights, serial, tmp_path, capsys):
    out = tmp_path / "cli"
    out.mkdir()
    for name in ("a", "b", "c"):
        for suffix in (".nc", ".done.json"):
            (out / f"{name}{suffix}").write_bytes((serial[0] / f"{name}{suffix}").read_bytes())
    code = main(["batch", str(flights / "manifest.toml"), "--out", str(out), "--workers", "0",
                 "--quiet"])
    text = capsys.readouterr().out
    assert code == 1                                # one flight failed: the missing folder
    assert "gone" in text and "does not exist" in text and "skipped" in text
    assert (out / "summary.json").is_file()


def test_glob_of_sequence_folders(flights, tmp_path):
    specs_out = tmp_path / "g"
    result = track_many(str(flights / "seqs" / "f[01]"), specs_out, workers=0, progress=False,
                        defaults={"mode": "markers", "no_personalise": True})
    assert [f.name for f in result.flights] == ["f0", "f1"]
    assert all(f.status == "done" for f in result.flights)


@pytest.mark.parametrize("text, match", [
    ('[[flight]]\nname = "a"\nsequence = "x"\nfrobnicate = 1\n', "unknown key 'frobnicate'"),
    ('[[flight]]\nname = "a"\nsequence = "x"\n[[flight]]\nname = "a"\nsequence = "y"\n',
     "two flights are named 'a'"),
    ('[[flight]]\nname = "a"\n', "needs one of 'sequence'"),
    ('[[flight]]\nname = "a"\nsequence = "x"\npoints = "p.csv"\n', "needs one of"),
    ('[[flight]]\nname = "a/b"\nsequence = "x"\n', "plain file name"),
    ('[[flight]]\nname = "a"\nsequence = "x"\nmode = "pixels"\n', "invalid choice"),
    ('[[flight]]\nname = "a"\nsequence = "x"\nsmooth = "yes"\n', "is a switch"),
    ('[[flight]]\nname = "a"\nsequence = "x"\nout = "y.nc"\n', "not allowed"),
])
def test_malformed_manifest_is_named_before_any_work(tmp_path, text, match):
    path = tmp_path / "m.toml"
    path.write_text(text)
    with pytest.raises(ManifestError, match=match):
        read_manifest(path)


def test_a_scheduler_that_does_not_answer_fails_fast(flights, tmp_path):
    with socket.socket() as s:      # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    start = time.perf_counter()
    with pytest.raises(SchedulerUnavailableError, match=f"127.0.0.1:{port}"):
        track_many(flights / "manifest.toml", tmp_path, scheduler=f"tcp://127.0.0.1:{port}",
                   connect_timeout=2.0, progress=False)
    assert time.perf_counter() - start < 20


def test_open_tracks_lazy_along_sequence_with_attributes(serial, tmp_path):
    out, _ = serial
    ds = batbench.open_tracks([out / "a.nc", out / "b.nc"])
    assert ds.sizes["sequence"] == 2 and list(ds.sequence.values) == ["a", "b"]
    assert ds["q"].chunks is not None                       # dask-backed, not read yet
    assert list(ds["smoothed"].values) == [0, 1]            # a per-flight attribute
    assert ds.attrs["model"] == "bat52"
    with xr.open_dataset(out / "b.nc") as b:
        np.testing.assert_array_equal(ds["q"].sel(sequence="b").values, b["q"].values)
    # a track of another model cannot share the axis
    other = tmp_path / "other.nc"
    xr.open_dataset(out / "a.nc").assign_attrs(model="bird_wing").to_netcdf(other)
    with pytest.raises(TrackMismatchError, match="bird_wing"):
        batbench.open_tracks([out / "a.nc", other])


def test_a_killed_worker_loses_and_duplicates_nothing(flights, serial, tmp_path):
    """SIGKILL a worker process while it tracks a flight: the results equal the serial ones."""
    from distributed import Client, LocalCluster

    out = tmp_path / "kill"
    killed = {}
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        pids = client.run(os.getpid)

        def killer():
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and not killed:
                busy = [(w, keys) for w, keys in client.processing().items() if keys]
                if busy:
                    time.sleep(1.0)     # well into the flight, before it can finish
                    worker, keys = busy[0]
                    if client.processing().get(worker):
                        os.kill(pids[worker], signal.SIGKILL)
                        killed[worker] = keys
                time.sleep(0.1)

        thread = threading.Thread(target=killer, daemon=True)
        thread.start()
        result = track_many(flights / "manifest.toml", out, client=client, progress=False)
        thread.join(5)
    assert killed, "no worker was killed mid-flight"
    assert [f.status for f in result.flights] == ["done", "done", "failed", "done"]
    for name in "abc":
        same_track(xr.open_dataset(out / f"{name}.nc"), xr.open_dataset(serial[0] / f"{name}.nc"))
    assert sorted(p.name for p in out.iterdir()) == [
        "a.done.json", "a.nc", "b.done.json", "b.nc", "c.done.json", "c.nc"]


def test_local_cluster_workers_compute_like_a_process_run_by_hand(monkeypatch):
    """One BLAS thread per worker, and glibc's own malloc (no MALLOC_TRIM_THRESHOLD_, which
    Dask sets by default and which costs the tracker a fifth more CPU in page faults)."""
    from distributed import Client

    # a Dask nanny writes its variables into this process's environment for good, so another
    # test's default cluster may have left it here (a user's own setting would be kept)
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)

    from batbench.batch import local_cluster

    def environment():
        return (os.environ.get("MALLOC_TRIM_THRESHOLD_"), os.environ.get("OPENBLAS_NUM_THREADS"))

    with local_cluster(1) as cluster, Client(cluster) as client:
        assert list(client.run(environment).values()) == [(None, "1")]
