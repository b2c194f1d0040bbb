"""Long flights at bounded memory (issue 15, item 5): the fast version of benchmarks/long_flight.

Memory is counted by tracemalloc (numpy reports its buffers to it), from after the tracker is
made: what tracking and smoothing add, not the observations given.
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
import xarray as xr

from batbench.demo import SAMPLE
from batbench.io import open_sequence, save_track
from batbench.tracker import Tracker

N_TRACKED = 64           # one whole chunk of the frame store
# The long flight's length: enough that a per-frame cost of untracked frames, or a whole
# unpacked chol_cov while saving (92 kB a frame: 183 MB), would stand far above the bounds
# below; 2000 rather than 6000 frames because saving under tracemalloc is slow (the 10 000-
# frame flight is measured in benchmarks/long_flight.py).
N_LONG = 2000


@pytest.fixture(scope="module")
def sample():
    return open_sequence(SAMPLE)


def _tracked_memory(seq, n_frames):
    """Bytes of a tracker of a flight of ``n_frames`` (padded with frames without
    observations): made, then added by tracking N_TRACKED frames, then by smoothing them
    (peak, over what tracking left)."""
    obs = seq.observations.reindex(frame=np.arange(n_frames), fill_value={"source": 0})
    tracemalloc.start()
    try:
        start = tracemalloc.get_traced_memory()[0]
        tracker = Tracker(rig=seq.rig, observations=obs, fps=seq.fps)
        base = tracemalloc.get_traced_memory()[0]
        made = base - start
        tracker.initialize(frame=0)
        tracker.run(stop=N_TRACKED, progress=False)
        tracked = tracemalloc.get_traced_memory()[0] - base
        tracemalloc.reset_peak()
        tracker.smooth()
        smoothing = tracemalloc.get_traced_memory()[1] - base - tracked
    finally:
        tracemalloc.stop()
    return tracker, made, tracked, smoothing


def test_untracked_frames_cost_nothing_and_tracked_ones_little(sample, tmp_path):
    short, short_made, short_bytes, short_smooth = _tracked_memory(sample, 240)
    long, long_made, long_bytes, long_smooth = _tracked_memory(sample, N_LONG)
    # the same frames tracked, the same numbers
    np.testing.assert_array_equal(long.ds.chol_cov[:N_TRACKED].values,
                                  short.ds.chol_cov[:N_TRACKED].values)
    assert np.isnan(long.ds.q.values[N_TRACKED:]).all()
    # N_LONG - 240 more frames not tracked cost their observations' arrays (uv, sigma, source in
    # model marker order: 3.2 kB a frame) and nothing else (they used to cost 0.19 MB each)
    assert long_made - short_made < (N_LONG - 240) * 3.5e3, (long_made, short_made)
    assert abs(long_bytes - short_bytes) < 2**20, (long_bytes, short_bytes)
    # a tracked frame: its packed factor (107 states: 46 kB) and outputs (14 kB), not 190 kB
    per_frame = long_bytes / N_TRACKED
    assert per_frame < 70e3, per_frame
    # smoothing adds the smoothed estimates once (the factor and outputs it changes), not the
    # records of every frame and copies of the whole track
    assert long_smooth < 1.5 * long_bytes, (long_smooth, long_bytes)
    assert abs(long_smooth - short_smooth) < 2**20
    # saving writes the big variables a block of frames at a time: the N_LONG frames' chol_cov
    # (183 MB unpacked) is never whole in memory, and the file holds the same numbers
    smoothed = long.smoothed
    whole = smoothed["chol_cov"].size * 8
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        save_track(smoothed, tmp_path / "long.nc", chunk_bytes=8 * 2**20)
        saving = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    assert saving < 120 * 2**20 < whole, (saving / 2**20, whole / 2**20)
    with xr.open_dataset(tmp_path / "long.nc") as back:          # lazily: not 183 MB
        for name in ("q", "chol_cov", "joint_angle_std", "observed_uv"):
            np.testing.assert_array_equal(back[name][:2 * N_TRACKED].values,
                                          smoothed[name][:2 * N_TRACKED].values)
        assert np.isnan(back["chol_cov"][-1].values).all()


def test_rewind_frees_the_frames_after(sample):
    tracker = Tracker(sample)
    tracker.initialize(frame=0)
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        tracker.run(stop=2 * N_TRACKED, progress=False)     # the frames of a second chunk
        tracked = tracemalloc.get_traced_memory()[0] - base
        tracker.rewind(10)
        after = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
    assert np.isnan(tracker.ds.chol_cov.values[11:]).all()
    assert np.isfinite(tracker.ds.chol_cov.values[10]).all()
    assert after < 0.3 * tracked, (after, tracked)     # the second chunk of frames is gone
