"""How good is a track: accuracy against truth, calibration of its σ, filter consistency (NIS)."""

from __future__ import annotations

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from scipy import special, stats

from batbench import schema
from batbench.errors import InputError
from batbench.viz._common import (
    DIVERGED_COLOR,
    OKABE_ITO,
    SIDE_COLORS,
    new_figure,
    pretty_angle,
    require,
    side_of,
    time_ms,
    wrap_degrees,
)

__all__ = ["plot_accuracy", "plot_nis", "angle_errors", "coverage"]


def angle_errors(track, truth, angles=None):
    """Errors of the track's angles against the truth, on the frames both have.

    Parameters
    ----------
    track : xarray.Dataset
        ``joint_angle (frame, angle)`` degrees, optional ``joint_angle_std``.
    truth : xarray.Dataset
        ``joint_angle (frame, angle)`` degrees.
    angles : sequence of str, optional
        Default every angle both have.

    Returns
    -------
    names : list of str
        The angles, in track order.
    error : (n_frame, n_angle) ndarray
        ``estimate - truth`` wrapped into [-180, 180) degrees; NaN where either is missing.
    std : (n_frame, n_angle) ndarray
        Reported standard deviation, degrees (NaN where missing or absent).
    """
    require(track, ["joint_angle"], "angle_errors")
    require(truth, ["joint_angle"], "angle_errors(truth)")
    track_names = [str(a) for a in track[schema.ANGLE].values]
    truth_names = {str(a) for a in truth[schema.ANGLE].values}
    if angles is None:
        names = [a for a in track_names if a in truth_names]
    else:
        names = [str(a) for a in angles]
        missing = [a for a in names if a not in track_names or a not in truth_names]
        if missing:
            raise InputError(f"angles {missing} are not in both the track and the truth")
    if not names:
        raise InputError("the track and the truth share no angle names")
    est = track["joint_angle"].sel(angle=names).transpose(schema.FRAME, schema.ANGLE)
    true = (truth["joint_angle"].reindex({schema.FRAME: track[schema.FRAME].values})
            .sel(angle=names).transpose(schema.FRAME, schema.ANGLE))
    error = wrap_degrees(est.values - true.values)
    if "joint_angle_std" in track:
        std = track["joint_angle_std"].sel(angle=names).transpose(schema.FRAME,
                                                                   schema.ANGLE).values
        std = np.where(np.isfinite(error), std, np.nan)
    else:
        std = np.full(error.shape, np.nan)
    return names, error, std


def coverage(error, std, k) -> np.ndarray:
    """Fraction of ``|error| < k std`` over the finite pairs, for each ``k`` ``(n_k,)``."""
    z = np.abs(np.asarray(error, float)) / np.asarray(std, float)
    z = z[np.isfinite(z)]
    k = np.asarray(k, dtype=float)
    if z.size == 0:
        return np.full(k.shape, np.nan)
    return (z[None, :] < k[:, None]).mean(axis=1)


def plot_accuracy(track, truth, *, angles=None, k_max: float = 4.0,
                  fig: Figure | None = None) -> Figure:
    """Per-joint RMS error against truth, and whether the reported σ is calibrated.

    Left: RMS error (degrees) of every angle, the two sides of a joint side by side (left blue,
    right vermillion), with the RMS of the reported σ as a black tick (a calibrated track has
    its bar about as long as its tick). Right: the fraction of errors with ``|error| < k σ``
    against ``k``, pooled over the angles and frames, beside the Gaussian expectation
    ``erf(k / √2)`` (68 % at 1σ, 95 % at 2σ): above the curve the σ are too large
    (conservative), below too small (overconfident).

    Parameters
    ----------
    track : xarray.Dataset
        Track Dataset with ``joint_angle`` and ``joint_angle_std`` (degrees).
    truth : xarray.Dataset
        Truth Dataset with ``joint_angle`` (degrees); matched by frame and angle name.
    angles : sequence of str, optional
        Default every angle in both.
    k_max : float, keyword-only
        Largest k of the calibration panel.
    fig : matplotlib.figure.Figure, optional

    Returns
    -------
    matplotlib.figure.Figure
        ``fig.axes[0]`` the bar chart (BarContainer labelled by side), ``fig.axes[1]`` the
        calibration curve (lines ``"track"`` and ``"Gaussian expectation"``).

    Raises
    ------
    InputError
        When no frame has both an estimate and a truth value.
    """
    names, error, std = angle_errors(track, truth, angles)
    valid = np.isfinite(error)
    if not valid.any():
        raise InputError("no frame has both a finite track estimate and a truth value: track "
                         "some frames first, or check that the frame coordinates overlap")
    n_used = int(valid.any(axis=1).sum())
    with np.errstate(invalid="ignore"):
        rms = np.sqrt(np.nanmean(np.where(valid, error**2, np.nan), axis=0))
        rms_std = np.sqrt(np.nanmean(np.where(valid, std**2, np.nan), axis=0))

    # one row per joint, the sides side by side
    def joint(name):
        side = side_of(name)
        return name[len(side) + 1:] if side else name

    rows = list(dict.fromkeys(joint(n) for n in names))
    fig = new_figure((11.0, max(4.0, 0.3 * len(rows) + 1.6)), fig=fig)
    ax_bar, ax_cal = fig.subplots(1, 2, width_ratios=[1.5, 1.0])
    height = 0.38
    sigma_label = "reported σ (RMS)"
    for side in ("left", "right", None):
        pick = [i for i, n in enumerate(names) if side_of(n) == side]
        if not pick:
            continue
        shift = {"left": -height / 2, "right": height / 2, None: 0.0}[side]
        y = np.array([rows.index(joint(names[i])) for i in pick]) + shift
        ax_bar.barh(y, rms[pick], height=height, color=SIDE_COLORS[side],
                    label=side or "body", zorder=2)
        if np.any(np.isfinite(rms_std[pick])):
            ax_bar.scatter(rms_std[pick], y, marker="|", s=60, color="black", zorder=3,
                           label=sigma_label)
            sigma_label = None                         # one legend entry for all sides
    ax_bar.set_yticks(np.arange(len(rows)), [pretty_angle(r) for r in rows], fontsize=8)
    ax_bar.set_ylim(len(rows) - 0.5, -0.5)
    ax_bar.set_xlabel("RMS error (°)")
    ax_bar.set_title(f"Angle error against truth ({n_used} frames)", fontsize=10, pad=22)
    ax_bar.grid(True, axis="x", linewidth=0.4, alpha=0.5)
    ax_bar.legend(fontsize=8, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncols=4,
                  frameon=False)

    k = np.linspace(0.0, k_max, 161)
    expected = special.erf(k / np.sqrt(2.0))
    ax_cal.plot(k, expected, color="0.5", linestyle="--", linewidth=1.2,
                label="Gaussian expectation")
    observed = coverage(error, std, k)
    if np.all(np.isnan(observed)):
        ax_cal.text(0.5, 0.5, "no joint_angle_std in the track", transform=ax_cal.transAxes,
                    ha="center", va="center", color="0.4")
    else:
        ax_cal.plot(k, observed, color=OKABE_ITO["blue"], linewidth=1.8, label="track")
        for kk in (1.0, 2.0):
            got = float(coverage(error, std, [kk])[0])
            ax_cal.plot([kk], [got], "o", color=OKABE_ITO["blue"], markersize=4)
            ax_cal.annotate(f"{100 * got:.0f} % within {kk:g}σ\n"
                            f"(expected {100 * special.erf(kk / np.sqrt(2)):.0f} %)",
                            (kk, got), xytext=(8, -22), textcoords="offset points", fontsize=8)
    ax_cal.set_xlim(0, k_max)
    ax_cal.set_ylim(0, 1.02)
    ax_cal.set_xlabel("k (number of reported σ)")
    ax_cal.set_ylabel("fraction of errors with |error| < kσ")
    ax_cal.set_title("Calibration of the reported σ", fontsize=10)
    ax_cal.set_box_aspect(1.0)
    ax_cal.set_anchor("N")
    ax_cal.grid(True, linewidth=0.4, alpha=0.5)
    ax_cal.legend(fontsize=8, loc="lower right")
    return fig


def plot_nis(track, *, confidence: float = 0.95, log: bool | None = None,
             ax: Axes | None = None) -> Axes:
    """Normalised innovation squared per frame with its chi-square acceptance band.

    For a consistent filter the NIS of a frame follows a chi-square distribution with as many
    degrees of freedom as the frame has scalar measurements (``n_measurements``, two per
    observed marker and camera); about ``confidence`` of the frames should fall in the band.
    Persistently high NIS means the filter is overconfident (or the measurements are wrong),
    persistently low means it is too cautious.

    Parameters
    ----------
    track : xarray.Dataset
        Track Dataset with ``nis (frame)`` and ``n_measurements (frame)``; ``diverged`` frames
        are marked with red crosses. Untracked frames (NaN) are gaps.
    confidence : float, keyword-only
        Probability mass of the central band (0.95: the 2.5 % and 97.5 % quantiles).
    log : bool, optional
        Logarithmic NIS axis; default when the NIS spans more than a factor 30.
    ax : matplotlib.axes.Axes, optional

    Returns
    -------
    matplotlib.axes.Axes
        Artists by label: ``"NIS"`` (line), ``"95 % band"`` (fill_between), ``"expected
        (dof)"`` (line) and, if any, ``"diverged"``.
    """
    require(track, ["nis", "n_measurements"], "plot_nis")
    if not 0.0 < confidence < 1.0:
        raise InputError(f"confidence must be in (0, 1); got {confidence}")
    t = time_ms(track)
    nis = np.asarray(track["nis"].values, dtype=float)
    dof = np.asarray(track["n_measurements"].values, dtype=float)
    dof = np.where(dof > 0, dof, np.nan)
    alpha = 1.0 - confidence
    lo = stats.chi2.ppf(alpha / 2, dof)
    hi = stats.chi2.ppf(1 - alpha / 2, dof)
    if ax is None:
        ax = new_figure((9.0, 3.6)).add_subplot()
    band_label = f"{100 * confidence:g} % band"
    ax.fill_between(t, lo, hi, step="mid", color=OKABE_ITO["green"], alpha=0.22, linewidth=0,
                    label=band_label)
    ax.step(t, dof, where="mid", color=OKABE_ITO["green"], linewidth=0.9, linestyle="--",
            label="expected (dof)")
    ax.plot(t, nis, color="0.1", linewidth=1.0, marker=".", markersize=3, label="NIS")
    if "diverged" in track:
        div = np.nan_to_num(np.asarray(track["diverged"].values, float), nan=0.0) > 0.5
        if div.any():
            ax.plot(t[div], nis[div], "x", color=DIVERGED_COLOR, markersize=6, mew=1.5,
                    linestyle="none", label="diverged")
    tracked = np.isfinite(nis) & np.isfinite(lo)
    if tracked.any():
        inside = np.mean((nis[tracked] >= lo[tracked]) & (nis[tracked] <= hi[tracked]))
        ax.text(0.01, 0.97, f"{100 * inside:.0f} % of {int(tracked.sum())} tracked frames "
                f"inside the band (expected {100 * confidence:g} %)", transform=ax.transAxes,
                va="top", fontsize=8, bbox=dict(facecolor="white", alpha=0.8, edgecolor="none"))
        values = np.concatenate([nis[tracked], lo[tracked], hi[tracked]])
        values = values[values > 0]
        if log is None:
            log = values.size > 0 and values.max() / values.min() > 30
    else:
        ax.text(0.5, 0.5, "no tracked frame", transform=ax.transAxes, ha="center", va="center",
                color="0.4")
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("time (ms)")
    ax.set_ylabel("NIS (dimensionless)")
    ax.set_title("Filter consistency: normalised innovation squared", fontsize=10)
    ax.grid(True, linewidth=0.4, alpha=0.5)
    ax.legend(fontsize=8, loc="upper right", ncols=2)
    return ax
