"""What a Tracker tells without changing its track: the Dataset, frames, stage, posteriors.

:class:`TrackReadout` is the part of :class:`~batbench.tracker.Tracker` that reads its state:
the track Dataset (:attr:`ds`) and one frame of it (:meth:`frame_values`), where the stepwise
cycle stands (:attr:`frame`, :attr:`stage`, :attr:`initial_frame`), the dynamics it filters
with, and the posteriors and predictions it keeps (filtered posteriors in the track's store;
a prediction, or the smoother's record of it, made again from its posterior when it is not
kept: the same computation on the same numbers). A mixin of ``Tracker``: the methods are the
Tracker's.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from batbench.errors import InputError
from batbench.filtering import Gaussian, LinearTransition, PredictionRecord, predict_with_record
from batbench.filtering import predict as ukf_predict
from batbench.tracker.calls import TrackerStateError, on_blas_threads
from batbench.tracker.dynamics import PoseConstraint

__all__ = ["TrackReadout"]


class TrackReadout:
    """The track, its frames and posteriors, read (a mixin of ``Tracker``)."""

    @property
    def ds(self) -> xr.Dataset:
        """The track Dataset (DESIGN.md contract), filled as tracking goes on."""
        self._corrections.write(self._ds, self._obs[0], self.rig.names,
                                self.model.marker_names)
        return self._ds

    def frame_values(self, name: str, frame) -> np.ndarray:
        """One frame of a per-frame track variable as a new array, without building a Dataset.

        Parameters
        ----------
        name : str
            A variable of :attr:`ds` with a leading ``frame`` axis, e.g. ``"predicted_uv"``.
        frame : int
            Frame number.

        Returns
        -------
        ndarray
            The frame's value, e.g. ``(n_camera, n_marker, 2)`` px for ``predicted_uv`` (NaN or
            0 for a frame not tracked), equal to ``ds[name].sel(frame=frame).values``.
        """
        if name not in self._arrays:
            raise InputError(f"{name!r} is not a per-frame track variable; they are "
                             f"{', '.join(self._arrays)}")
        return self._arrays.read(name, self._frame_index(frame))

    @property
    def frame(self) -> int | None:
        """Frame number of the latest posterior (None before initialisation)."""
        return None if self._index is None else int(self._obs[0][self._index])

    @property
    def data_points(self) -> np.ndarray:
        """``(n_frame,)`` int: the 2D points the data has in each frame (all cameras)."""
        return np.isfinite(self._obs[1]).all(-1).sum((1, 2))

    @property
    def n_frames(self) -> int:
        return int(self._obs[0].size)

    def _frame_index(self, frame) -> int:
        hits = np.flatnonzero(self._obs[0] == frame)
        if hits.size == 0:
            raise InputError(f"frame {frame} is not in this sequence (frames "
                             f"{self._obs[0][0]}..{self._obs[0][-1]})")
        return int(hits[0])

    def _has_posterior(self, i) -> bool:
        return self._index is not None and self._init_index <= i <= self._index

    def _posterior(self, i) -> Gaussian:
        """The filtered posterior of frame position ``i`` (a tracked frame), from the store."""
        if not self._has_posterior(i):
            raise TrackerStateError(f"frame {int(self._obs[0][i])} has not been tracked")
        return Gaussian(self._arrays["state_mean"][i], self._arrays["chol_cov"][i])

    def _prior(self, i) -> Gaussian:
        """The prediction of frame position ``i`` from the posterior before it (remade when it
        is not among the latest kept: the same computation on the same posterior)."""
        prior = self._priors.get(i)
        if prior is None:
            prior = self._priors[i] = ukf_predict(self._posterior(i - 1), self._F, self._chol_q,
                                                  scheme=self.scheme)
        return prior

    @property
    def stage(self) -> str:
        """Where the stepwise cycle stands: "new", "predicted", "measured" or "updated"."""
        return self._stage

    @property
    def initial_frame(self) -> int | None:
        """Frame number of the initialisation (None before it)."""
        return None if self._init_index is None else int(self._obs[0][self._init_index])

    @property
    def transition(self) -> LinearTransition:
        """The dynamics of one frame step, ``x_{k+1} = F x_k (+ offset)`` (the motion prior's
        reversion towards the typical posture is the offset; ``None`` without a pose prior)."""
        return self._F

    @property
    def chol_process_noise(self) -> np.ndarray:
        """Lower Cholesky factor ``(n_state, n_state)`` of the process noise of one frame step
        (state units: m, quaternion, rad, and their rates per second)."""
        return self._chol_q

    @property
    def pose_constraint(self) -> PoseConstraint:
        """The constraint applied to every posterior: unit quaternion, joint limits if
        ``config.enforce_limits``."""
        return self._constraint

    @on_blas_threads
    def prediction_record(self, frame) -> PredictionRecord:
        """What the smoother needs of the prediction from ``frame`` to the next: made again from
        the frame's posterior, equal bit for bit to the forward pass's prediction.

        Raises
        ------
        InputError
            ``frame`` is not a frame of this sequence.
        TrackerStateError
            ``frame`` has not been tracked.
        """
        return self._record(self._frame_index(frame))

    def _record(self, k):
        """What the smoother needs of the prediction from frame position ``k``: made from the
        posterior when the smoother reaches it, and dropped after (its prediction equals the
        forward pass's bit for bit: the joint factorisation starts with the same QR as
        :func:`predict`)."""
        return predict_with_record(self._posterior(k), self._F, self._chol_q, scheme=self.scheme)
