"""A user's edits of a track: corrections of any frame, their undo, the clicks.

:class:`UserEdits` is the part of :class:`~batbench.tracker.Tracker` the notebook workbench
drives after (and before) the fit: ``correct`` (the current frame), ``correct_at`` (any
frame), ``undo``, ``corrections`` and ``record_clicks``. It is a mixin of ``Tracker`` (the
methods are the Tracker's, DESIGN.md's stepwise API); it keeps the corrections in a
:class:`~batbench.tracker.corrections.Corrections` store and re-runs frames only through
the Tracker's stepwise methods (``rewind``, ``predict``, ``measure``, ``update``,
``initialize``), in the order ``run()`` and ``correct()`` do, so an edited track equals the
plain API's bit for bit.
"""

from __future__ import annotations

import numpy as np

from batbench.errors import InputError
from batbench.tracker import validate
from batbench.tracker.calls import TrackerStateError, on_blas_threads
from batbench.tracker.context import frame_context
from batbench.tracker.corrections import Correction, write_clicks

__all__ = ["UserEdits"]


class UserEdits:
    """Corrections with undo and the initialisation clicks (a mixin of ``Tracker``)."""

    @on_blas_threads
    def correct(self, camera, marker, uv, sigma=None, *, snap=True, frame=None):
        """A user's correction of one marker in one camera at the current frame (§3.6).

        The correction is recorded (and saved with the track), replaces that marker's
        measurement, and the frame's update is re-run from its prediction. In marker mode
        without images there is nothing to snap to: ``snap`` is recorded as not applied.

        Parameters
        ----------
        camera : str or int
        marker : str or int
        uv : (2,) array_like
            OpenCV pixels.
        sigma : float, optional
            Pixels; default ``config.correction_sigma_px``.
        snap : bool
            Move the click to the nearest image corner (image mode only).
        frame : int, optional
            Frame number to correct instead of the current one: see :meth:`correct_at`.
        """
        if frame is not None:
            return self.correct_at(frame, camera, marker, uv, sigma, snap=snap)
        if self._stage == "new":
            raise TrackerStateError("initialize() before correcting")
        c, m, uv, sigma = self._checked_correction(camera, marker, uv, sigma)
        uv, snapped = self._snap(int(c), uv, snap)
        target = self._index + 1 if self._stage in ("predicted", "measured") else self._index
        self._corrections.add(Correction(target, int(c), int(m), tuple(uv), sigma, snapped))
        if target == self._init_index and self._stage == "updated":
            index, clicks, sig = self._init_clicks
            return self.initialize(frame=int(self._obs[0][index]), clicks=clicks, sigma=sig)
        if self._stage == "updated":               # redo the frame from its prediction
            self._index = target - 1
            self._stage = "predicted"
        self.measure()
        return self.update()

    def _checked_correction(self, camera, marker, uv, sigma):
        """Camera and marker indices, the point and its sigma of a correction, validated."""
        return validate.check_correction(self.rig, self.model.marker_names, camera, marker, uv,
                                         sigma, default_sigma=self.config.correction_sigma_px)

    def _snap(self, camera, uv, snap):
        if not snap:
            return uv, False
        target = self._index + 1 if self._stage in ("predicted", "measured") else self._index
        return self.evidence.snap(frame_context(self, target), camera, uv)

    @on_blas_threads
    def correct_at(self, frame, camera, marker, uv, sigma=None, *, snap=True):
        """A correction of any frame: the current, an earlier tracked one, or a later one.

        An earlier frame is re-run from the posterior before it (:meth:`rewind`): the tracker
        then stands at ``frame`` and the later frames are NaN until tracked again (the
        correction stays). A later frame, not tracked yet, only records the correction: it is
        used when tracking gets there. A correction at the initial frame re-fits the clicks.

        Returns
        -------
        UpdateResult, InitialFit or None
            As :meth:`correct`; None for a frame not tracked yet.
        """
        if self._stage == "new":
            raise TrackerStateError("initialize() before correcting")
        i = self._frame_index(frame)
        current = self._index + 1 if self._stage in ("predicted", "measured") else self._index
        if i == current:
            return self.correct(camera, marker, uv, sigma, snap=snap)
        if i > current:
            c, m, uv, sigma = self._checked_correction(camera, marker, uv, sigma)
            uv, snapped = (self.evidence.snap(frame_context(self, i), int(c), uv) if snap
                           else (uv, False))
            self._corrections.add(Correction(i, int(c), int(m), tuple(uv), sigma, snapped))
            return None
        if i == self._init_index:
            self.rewind(frame)
            return self.correct(camera, marker, uv, sigma, snap=snap)
        if i < self._init_index:
            raise TrackerStateError(f"frame {frame} is before the initial frame "
                                    f"{self._obs[0][self._init_index]}")
        self.rewind(int(self._obs[0][i - 1]))
        self.predict()
        return self.correct(camera, marker, uv, sigma, snap=snap)

    @property
    def corrections(self) -> tuple:
        """The corrections made so far, oldest first: frame number, camera, marker, uv, sigma,
        snapped (as saved in the track's ``correction_*`` variables)."""
        return self._corrections.describe(self._obs[0], self.rig.names,
                                          self.model.marker_names)

    @on_blas_threads
    def undo(self):
        """Take back the latest correction and re-run its frame without it.

        Returns
        -------
        tuple
            The correction removed (as in :attr:`corrections`).

        Raises
        ------
        TrackerStateError
            When there is no correction to undo.
        """
        if not self._corrections:
            raise TrackerStateError("there is no correction to undo")
        removed = self.corrections[-1]
        c = self._corrections.pop()
        current = self._index + 1 if self._stage in ("predicted", "measured") else self._index
        if c.frame == self._init_index:
            # the fit's clicks hold the corrections of that frame: start again from the
            # clicks as given to initialize(); the remaining corrections apply on top
            index, clicks, sig = self._given_clicks
            self.initialize(frame=int(self._obs[0][index]), clicks=clicks.copy(),
                            sigma=sig.copy())
        elif c.frame <= current and self._has_posterior(c.frame):
            self.rewind(int(self._obs[0][c.frame - 1]))
            self.step()
        return removed

    def record_clicks(self, frame, uv, sigma) -> None:
        """Keep the clicks entered so far (before or after the fit) in :attr:`ds`.

        They are written as ``click_uv(camera, marker, uv_axis)`` and ``click_sigma(camera,
        marker)`` with the attribute ``click_frame`` (the observations file's names), so they
        are saved with the track. Nothing is fitted: :meth:`initialize` does that.

        Parameters
        ----------
        frame : int
            Frame number clicked.
        uv : (n_camera, n_marker, 2) array_like
            OpenCV pixels in model marker order, NaN = not clicked.
        sigma : (n_camera, n_marker) array_like
            Pixels.
        """
        C, M = len(self.rig), self.model.n_marker
        uv = np.asarray(uv, dtype=float)
        sigma = np.broadcast_to(np.asarray(sigma, dtype=float), (C, M))
        if uv.shape != (C, M, 2):
            raise InputError(f"clicks must be (n_camera={C}, n_marker={M}, 2); got {uv.shape}")
        self._frame_index(frame)
        write_clicks(self._ds, frame, uv, sigma)
