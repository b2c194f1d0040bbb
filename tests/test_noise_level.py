"""The 2D noise level that follows the innovations (``TrackerConfig.noise_level_frames``).

Synthetic truth: the bundled sample's true markers re-observed with 0.5 px of noise for the
first 80 frames and 1.0 px after, tracked with the animal given (so the noise is learnt from the
data: calibrated on the first frames, then followed). With the level followed the second part's
NIS per measurement returns to about 1 and its frames pass the innovation gate; with one
calibrated level they fail it, the filter's sigmas being half the data's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import batbench
from batbench.errors import InputError
from batbench.model import load
from batbench.tracker import Tracker, TrackerConfig

SAMPLE = Path(__file__).resolve().parents[1] / "data_samples" / "sample_flight"
N_FRAMES, STEP = 200, 80


@pytest.fixture(scope="module")
def noise_step():
    seq = batbench.io.open_sequence(SAMPLE)
    obs = seq.observations.isel(frame=slice(0, N_FRAMES)).copy(deep=True)
    rng = np.random.default_rng(5)
    true_uv = seq.truth.uv.values[:N_FRAMES]
    noise_px = np.where(np.arange(N_FRAMES) < STEP, 0.5, 1.0)[:, None, None, None]
    seen = np.isfinite(obs["uv"].values)
    obs["uv"].values[:] = np.where(seen, true_uv + noise_px * rng.normal(size=true_uv.shape),
                                   np.nan)
    return seq, obs


def _track(seq, obs, frames):
    tracker = Tracker(model="bat52", rig=seq.rig, observations=obs, fps=seq.fps,
                      animal=load("bat52"), config=TrackerConfig(noise_level_frames=frames))
    tracker.initialize()
    tracker.run(progress=False)
    return tracker.ds


def test_the_level_follows_a_step_in_the_noise_and_holds_the_nis_near_one(noise_step):
    seq, obs = noise_step
    followed, fixed = _track(seq, obs, 30), _track(seq, obs, 0)
    late = slice(STEP + 60, N_FRAMES)      # 60 frames after the step: the level has followed
    per = {name: (ds["nis"] / ds["n_measurements"]).values for name, ds in
           (("followed", followed), ("fixed", fixed))}
    assert np.all(fixed["noise_scale"].values[1:] == 1.0)
    scale = followed["noise_scale"].values
    # calibrated on the 0.5 px frames: the level is ~1 there and ~2 (1.0 / 0.5 px) after
    assert np.median(scale[10:STEP]) < 1.25, np.median(scale[10:STEP])
    assert 1.6 < np.median(scale[late]) < 2.5, np.median(scale[late])
    assert 0.7 < np.nanmean(per["followed"][late]) < 1.4
    assert np.nanmean(per["fixed"][late]) > 2.5          # the data's noise is twice the filter's
    assert followed["diverged"].values[late].mean() <= 0.05
    assert fixed["diverged"].values[late].mean() > followed["diverged"].values[late].mean()
    # the data's sigmas carry the factor; the estimate is no worse for it
    np.testing.assert_allclose(
        np.nanmedian(followed["observed_sigma"].values[late], axis=(1, 2)) /
        np.nanmedian(fixed["observed_sigma"].values[late], axis=(1, 2)), scale[late])
    truth = seq.truth.marker_xyz.values[:N_FRAMES][late]
    err = {name: np.nanmedian(np.linalg.norm(ds["marker_xyz"].values[late] - truth, axis=-1))
           for name, ds in (("followed", followed), ("fixed", fixed))}
    assert err["followed"] <= 1.1 * err["fixed"], err


def test_the_level_is_off_without_learnt_noise_and_checked():
    seq = batbench.io.open_sequence(SAMPLE)
    tracker = Tracker(seq)                       # the data's own sigma: nothing is learnt
    tracker.initialize()
    tracker.run(stop=10, progress=False)
    assert np.all(tracker.ds["noise_scale"].values[1:10] == 1.0)   # frame 0: the fit
    with pytest.raises(InputError, match="noise_level_frames must be a whole number"):
        TrackerConfig(noise_level_frames=-1)
