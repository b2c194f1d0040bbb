"""The Tracker's smoother: unscented RTS over the frames tracked, piece by piece.

:func:`smooth_pieces` runs the backward pass of :meth:`batbench.Tracker.smooth` over the
filtered posteriors, one frame at a time, from callables the tracker binds (its posteriors,
the records of its predictions, where the smoothed frames go), so the pass itself holds no
tracker state. :func:`smoothed_dataset` makes the track Dataset of its result.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import xarray as xr

from batbench.filtering import Gaussian, PredictionRecord, smooth_step

__all__ = ["smooth_pieces", "smoothed_dataset"]


def smooth_pieces(pieces, posterior: Callable[[int], Gaussian],
                  filtered_mean: Callable[[int], np.ndarray],
                  record: Callable[[int], PredictionRecord], constraint,
                  write: Callable[[int, Gaussian], None], *,
                  cross: np.ndarray | None = None) -> None:
    """Unscented RTS smoothing of each piece of a filtered track.

    Parameters
    ----------
    pieces : sequence of (int, int)
        ``(start, end)`` frame positions of the pieces smoothed one by one (``end``
        exclusive): a restart after a divergence breaks the chain of predictions. A piece of
        fewer than two frames is left as it is.
    posterior : callable
        ``posterior(k) -> Gaussian``: the filtered state of frame position ``k`` (asked for
        the last frame of each piece).
    filtered_mean : callable
        ``filtered_mean(k) -> (n_state,) ndarray``: its mean (asked for the other frames).
    record : callable
        ``record(k) -> PredictionRecord``: the prediction from frame position ``k`` to the next
        with the smoother's gain and backward factor, made when the pass reaches it (its
        prediction equals the forward pass's bit for bit) and dropped after.
    constraint : callable
        The pose constraint (unit quaternion, joint limits), applied to every smoothed state.
    write : callable
        ``write(k, g)``: where the smoothed state ``g`` of frame position ``k`` goes.
    cross : (n_frame, n_state, n_state) ndarray, optional
        Filled in place with the lag-one cross-covariances ``Cov(x_k, x_{k+1} | all frames)
        = G_k P_{k+1}^s`` (state units) of the frames smoothed but the last of each piece
        (see :meth:`batbench.Tracker.smooth`).
    """
    for start, end in pieces:
        if end - start < 2:
            continue
        last = constraint(posterior(end - 1))
        following = Gaussian(np.ascontiguousarray(last.mean),
                             np.ascontiguousarray(last.chol_cov))
        write(end - 1, following)
        for k in range(end - 2, start - 1, -1):
            rec = record(k)
            if cross is not None:
                lower = following.chol_cov
                cross[k] = rec.smoother_gain @ (lower @ lower.T)
            following = smooth_step(
                filtered_mean(k), rec.smoother_gain, rec.predicted.mean,
                rec.chol_backward_cov, following, constraint=constraint, step=k - start)
            write(k, following)


def smoothed_dataset(track: xr.Dataset, variables: dict, *, title: str,
                     cross=None) -> xr.Dataset:
    """The smoothed track: ``track`` (shallow copy) with the smoothed ``variables``.

    Parameters
    ----------
    track : xarray.Dataset
        The filtered track Dataset; its variables' attributes are kept.
    variables : dict of str to xarray.Variable
        The smoothed store's variables (:meth:`FrameStore.variable`), by name.
    title : str
        The filtered track's title (" (RTS smoothed)" is added).
    cross : (n_frame, n_state, n_state) ndarray, optional
        The lag-one cross-covariances (:func:`smooth_pieces`), stored as ``cross_cov``.

    Returns
    -------
    xarray.Dataset
        With ``smoothed = 1``.
    """
    out = track.copy(deep=False)
    if cross is not None:
        out["cross_cov"] = (("frame", "state", "state_col"), cross,
                            {"long_name": "lag-one cross-covariance of the smoothed "
                                          "states, Cov(x[frame], x[frame + 1])",
                             "comment": "units of the state entries (row: this frame, "
                                        "column: the next)"})
    for name, var in variables.items():
        out[name] = var.copy(deep=False)
        out[name].attrs.update(track[name].attrs)
    out.attrs["smoothed"] = 1
    out.attrs["title"] = title + " (RTS smoothed)"
    return out
