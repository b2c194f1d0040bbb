"""The Tracker as an engine for interaction (issue 12, item 9): the additions the workbench uses
give the plain API's numbers bit for bit.

Every test compares two ways of reaching the same state on the same simulated flight: the new
call (``iter_run``, ``correct(frame=...)``, ``undo``, the constructors) against the stepwise
calls it stands for, with exact equality of the posterior (mean and Cholesky factor).
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from batbench.errors import InputError
from batbench.io import open_sequence
from batbench.sim import SimulationConfig, simulate
from batbench.tracker import Tracker, TrackerStateError

EXACT = ("q", "state_mean", "chol_cov", "observed_uv", "observed_source", "predicted_uv")


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    out = tmp_path_factory.mktemp("engine") / "seq"
    simulate(out, SimulationConfig(n_frames=40, seed=5), progress=False)
    return open_sequence(out)


def assert_same_track(a, b):
    for name in EXACT:
        np.testing.assert_array_equal(a.ds[name].values, b.ds[name].values, err_msg=name)


def truth_uv(sequence, frame, camera, marker):
    return sequence.truth.uv.sel(frame=frame, camera=camera, marker=marker).values


def test_iter_run_cancelled_and_resumed_equals_run(sequence):
    plain = Tracker(sequence)
    plain.initialize()
    plain.run(stop=30, progress=False)
    engine = Tracker(sequence)
    engine.initialize()
    seen = []
    for frame in engine.iter_run(stop=30):
        seen.append(frame)
        if frame == 12:
            break                                 # a user pressed Stop
    assert engine.frame == 12 and seen == list(range(1, 13))
    assert np.isnan(engine.ds.q.values[13:]).all()
    assert list(engine.iter_run(stop=30)) == list(range(13, 30))
    assert_same_track(engine, plain)


def test_correct_an_earlier_frame_equals_rewind_and_correct(sequence):
    uv = truth_uv(sequence, 15, "cam1", "left_wrist") + [1.0, -1.0]
    plain = Tracker(sequence)
    plain.initialize()
    plain.run(stop=25, progress=False)
    plain.rewind(14)
    plain.predict()
    plain.correct("cam1", "left_wrist", uv)
    plain.run(stop=25, progress=False)
    engine = Tracker(sequence)
    engine.initialize()
    engine.run(stop=25, progress=False)
    engine.correct("cam1", "left_wrist", uv, frame=15)
    assert engine.frame == 15                     # later frames wait for re-tracking
    assert np.isnan(engine.ds.q.values[16:]).all()
    engine.run(stop=25, progress=False)
    assert_same_track(engine, plain)
    assert engine.corrections[0][:3] == (15, "cam1", "left_wrist")
    assert list(engine.ds.correction_frame.values) == [15]


def test_correct_a_later_frame_is_used_when_tracking_gets_there(sequence):
    uv = truth_uv(sequence, 20, "cam2", "right_elbow") + [0.5, 0.5]
    plain = Tracker(sequence)
    plain.initialize()
    plain.run(stop=21, progress=False)
    plain.correct("cam2", "right_elbow", uv)
    engine = Tracker(sequence)
    engine.initialize()
    engine.run(stop=10, progress=False)
    assert engine.correct_at(20, "cam2", "right_elbow", uv) is None
    engine.run(stop=21, progress=False)
    assert_same_track(engine, plain)
    np.testing.assert_array_equal(
        engine.ds.observed_uv.sel(frame=20, camera="cam2", marker="right_elbow").values, uv)


def test_undo_restores_the_track_without_the_correction(sequence):
    plain = Tracker(sequence)
    plain.initialize()
    plain.run(stop=20, progress=False)
    engine = Tracker(sequence)
    engine.initialize()
    engine.run(stop=20, progress=False)
    uv = truth_uv(sequence, 19, "cam0", "left_d3_tip") + [3.0, 0.0]
    engine.correct("cam0", "left_d3_tip", uv)
    assert not np.array_equal(engine.ds.q.values[19], plain.ds.q.values[19])
    removed = engine.undo()
    assert removed[:3] == (19, "cam0", "left_d3_tip")
    assert engine.corrections == ()
    assert "correction_frame" not in engine.ds
    assert_same_track(engine, plain)
    with pytest.raises(TrackerStateError, match="no correction to undo"):
        engine.undo()


def test_undo_of_a_correction_at_the_initial_frame_refits_the_given_clicks(sequence):
    plain = Tracker(sequence)
    plain.initialize()
    engine = Tracker(sequence)
    engine.initialize()
    uv = truth_uv(sequence, 0, "cam0", "body_front") + [2.0, 1.0]
    engine.correct("cam0", "body_front", uv)
    assert not np.array_equal(engine.ds.q.values[0], plain.ds.q.values[0])
    engine.undo()
    assert_same_track(engine, plain)


def test_constructors_equal_the_plain_constructor(sequence):
    plain = Tracker(sequence)
    plain.initialize()
    plain.run(stop=8, progress=False)
    for engine in (Tracker.from_sequence(sequence.path),
                   Tracker.from_observations(sequence.observations, sequence.rig)):
        engine.initialize()
        engine.run(stop=8, progress=False)
        assert_same_track(engine, plain)
    assert Tracker.from_sequence(sequence, mode="auto").evidence.name == "images"
    obs = sequence.observations.copy()
    del obs.attrs["fps"]
    with pytest.raises(InputError, match="fps"):
        Tracker.from_observations(obs, sequence.rig)


def test_clicks_recorded_in_the_dataset_and_close(sequence):
    with Tracker.from_sequence(sequence, mode="images") as tracker:
        uv = np.full((len(sequence.rig), tracker.model.n_marker, 2), np.nan)
        uv[0, 0] = (100.0, 200.0)
        tracker.record_clicks(3, uv, 1.5)
        ds = tracker.ds
        assert ds.attrs["click_frame"] == 3
        np.testing.assert_array_equal(ds.click_uv.values, uv)
        assert ds.click_sigma.values[0, 0] == 1.5 and np.isnan(ds.click_sigma.values[1, 0])
        assert ds.click_uv.attrs["units"] == "1" and "pixels" in ds.click_uv.attrs["comment"]
        others = set(reader_threads())          # other tests' trackers may have their own
        tracker.evidence.frame_image(tracker.sequence, 0, 0)  # starts the reader thread
        mine = set(reader_threads()) - others
        assert mine
    assert not any(t.is_alive() for t in mine)                  # close() stopped it


def reader_threads():
    return [t for t in threading.enumerate() if t.name.startswith("batbench-frames")]
