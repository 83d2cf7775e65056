"""Figures of a Monte Carlo run (matplotlib, Agg backend, PNG files).

* :func:`plot_error_norms`: position and velocity error norm of every trajectory of one
  detector, with the filter's mean 3-sigma and the posterior Cramér-Rao bound (the paper's
  Figs. 3 and 4);
* :func:`plot_brightness`: mean ± 1 sigma error curves for each brightness level, one column
  per detector (the paper's Fig. 5);
* :func:`plot_final_errors`: final errors per detector and brightness, the paper's beside;
* :func:`plot_craters`: matched craters per frame over time and the track-length histogram;
* :func:`plot_trial`: one trajectory (``lunanet navigate --plot``): error per MCMF axis with the
  filter's 3-sigma, the error norm against the bound, and the craters used per frame.

Every function takes trials (or run summaries), writes one PNG and returns its path. Figures
are made with :class:`matplotlib.figure.Figure` directly (Agg canvas, no pyplot): no global
state, no display needed, safe in worker threads.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure

from lunanet.report.tables import fmt_brightness
from lunanet.sim.results import TrialResult

__all__ = [
    "DETECTOR_COLORS",
    "DETECTOR_LABELS",
    "plot_brightness",
    "plot_craters",
    "plot_error_norms",
    "plot_final_errors",
    "plot_trial",
]

DETECTOR_COLORS = {"lunanet": "#1f5fa8", "trinary": "#c8412b", "truth": "#3a8d3f"}
DETECTOR_LABELS = {"lunanet": "LunaNet", "trinary": "Trinary", "truth": "Truth detector"}
_DPI = 110


def _label(detector: str) -> str:
    return DETECTOR_LABELS.get(detector, detector)


def _color(detector: str) -> str:
    return DETECTOR_COLORS.get(detector, "#555555")


def _brightness_colors(levels: Sequence[float]) -> dict[float, Any]:
    """Dark levels in deep blue, standard in near black, bright levels in orange."""
    out: dict[float, Any] = {}
    for b in levels:
        if abs(b - 1.0) < 1e-9:
            out[b] = "#222222"
        elif b < 1.0:
            out[b] = colormaps["Blues"](0.55 + 0.4 * min(1.0, (1.0 - b) / 0.5))
        else:
            out[b] = colormaps["Oranges"](0.45 + 0.4 * min(1.0, (b - 1.0) / 0.5))
    return out


def _use_log(curves: Sequence[np.ndarray]) -> bool:
    """Log scale when the positive values span more than ~1.5 decades."""
    v = np.concatenate([np.ravel(c) for c in curves]) if curves else np.array([])
    v = v[np.isfinite(v) & (v > 0)]
    if v.size < 2:
        return False
    lo, hi = np.percentile(v, [2, 98])
    return bool(hi / max(lo, 1e-300) > 30.0)


def _finish(fig, path: str | Path) -> Path:
    from lunanet.files import atomic_write

    path = Path(path)
    fmt = path.suffix.lower().lstrip(".") or "png"
    # checked and atomic like every output (lunanet.outputs): never over a link or an input
    return atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=_DPI, format=fmt),
                        suffix=path.suffix)


def _style(ax) -> None:
    ax.grid(True, which="major", alpha=0.3)
    ax.grid(True, which="minor", alpha=0.1)
    ax.spines[["top", "right"]].set_visible(False)


_QUANTITIES = (
    ("position", "position_error_norm_m", "position_sigma_m", "bound_position_rms_m",
     "position error (m)"),
    ("velocity", "velocity_error_norm_m_s", "velocity_sigma_m_s", "bound_velocity_rms_m_s",
     "velocity error (m/s)"),
)


def plot_error_norms(trials: Sequence[TrialResult], path: str | Path, *,
                     title: str | None = None) -> Path:
    """Error norms of every trajectory of one detector at one brightness (paper Figs. 3, 4).

    Parameters
    ----------
    trials
        Trials of one detector and one brightness level (one per trajectory).
    path
        PNG file to write.
    title
        Figure title; default names the detector, brightness and count.

    Notes
    -----
    Thin lines: ``|r_est - r_true|`` per trajectory. Black: the RMS of the error norm over
    trajectories, to compare with the posterior Cramér-Rao bound on the RMS error (yellow,
    mean over trajectories). Grey dashed: the filter's 3-sigma of the error norm (3 x
    root-sum-square of the per-axis sigmas), mean over trajectories.
    """
    if not trials:
        raise ValueError("no trials to plot")
    detector, brightness = trials[0].detector, float(trials[0].brightness)
    color = _color(detector)
    fig = Figure(figsize=(8.0, 6.6), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    for ax, (_, norm_attr, sigma_attr, bound_attr, ylabel) in zip(axes, _QUANTITIES,
                                                                   strict=True):
        curves = [getattr(t, norm_attr) for t in trials]
        for i, (t, c) in enumerate(zip(trials, curves, strict=True)):
            ax.plot(t.t, c, color=color, lw=0.9, alpha=0.55,
                    label=f"trajectories ({len(trials)})" if i == 0 else None)
        t0 = trials[0].t
        same_t = all(len(t.t) == len(t0) for t in trials)
        extra = []
        if same_t:
            three_sigma = 3.0 * np.mean(
                [np.linalg.norm(getattr(t, sigma_attr), axis=1) for t in trials], axis=0)
            bound = np.mean([getattr(t, bound_attr) for t in trials], axis=0)
            rms = np.sqrt(np.mean(np.stack(curves) ** 2, axis=0))
            ax.plot(t0, rms, color="k", lw=1.8, label="RMS over trajectories", zorder=4)
            ax.plot(t0, bound, color="#e6a700", lw=2.2, ls=(0, (4, 2)),
                    label="PCRB on RMS (mean)", zorder=5)
            ax.plot(t0, three_sigma, color="#555555", lw=1.3, ls="--",
                    label="filter 3σ (mean)", zorder=3)
            extra = [three_sigma, bound, rms]
        if _use_log(curves + extra):
            ax.set_yscale("log")
        else:
            ax.set_ylim(bottom=0)
        ax.set_ylabel(ylabel)
        _style(ax)
    axes[0].legend(loc="upper right", fontsize=8, framealpha=0.9)
    axes[-1].set_xlabel("time (s)")
    axes[-1].set_xlim(trials[0].t[0], max(t.t[-1] for t in trials))
    fig.suptitle(title or f"{_label(detector)}: error norm of every trajectory "
                          f"(brightness {fmt_brightness(brightness)})")
    return _finish(fig, path)


def _mean_std(trials: Sequence[TrialResult], attr: str) -> tuple[np.ndarray, np.ndarray,
                                                                   np.ndarray]:
    n = min(len(t.t) for t in trials)
    x = np.stack([getattr(t, attr)[:n] for t in trials])
    return trials[0].t[:n], x.mean(axis=0), x.std(axis=0)


def plot_brightness(trials: Sequence[TrialResult], path: str | Path) -> Path:
    """Mean ± 1 sigma error norms for each brightness level, per detector (paper Fig. 5).

    Only the trajectories flown at every brightness level are used, so the curves compare the
    levels on the same trajectories (a run may fly the off-standard levels on fewer seeds).

    Parameters
    ----------
    trials
        Trials of a run: any detectors and brightness levels.
    path
        PNG file to write.
    """
    if not trials:
        raise ValueError("no trials to plot")
    levels_all = {float(t.brightness) for t in trials}
    seeds_at = {b: {t.seed for t in trials if float(t.brightness) == b} for b in levels_all}
    common = set.intersection(*seeds_at.values())
    trials = [t for t in trials if t.seed in common] or list(trials)
    detectors = list(dict.fromkeys(t.detector for t in trials))
    levels = sorted({float(t.brightness) for t in trials})
    colors = _brightness_colors(levels)
    ncol = len(detectors)
    fig = Figure(figsize=(4.6 * ncol + 0.8, 6.6), layout="constrained")
    axes = fig.subplots(2, ncol, sharex=True, sharey="row", squeeze=False)
    for row, (_, norm_attr, _, _, ylabel) in enumerate(_QUANTITIES):
        row_curves = []
        for col, d in enumerate(detectors):
            ax = axes[row, col]
            for b in levels:
                group = [t for t in trials if t.detector == d and float(t.brightness) == b]
                if not group:
                    continue
                tt, mean, std = _mean_std(group, norm_attr)
                ax.fill_between(tt, np.maximum(mean - std, 0), mean + std, color=colors[b],
                                alpha=0.16, lw=0)
                ax.plot(tt, mean, color=colors[b], lw=1.7,
                        label=f"brightness {fmt_brightness(b)} (N={len(group)})")
                row_curves += [mean, mean + std]
            if row == 0:
                ax.set_title(_label(d), color=_color(d), fontweight="bold")
            if col == 0:
                ax.set_ylabel(ylabel + "\nmean ± 1σ")
            _style(ax)
        log = _use_log(row_curves)
        for ax in axes[row]:
            if log:
                ax.set_yscale("log")
            else:
                ax.set_ylim(bottom=0)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    axes[0, 0].legend(loc="upper right", fontsize=8, framealpha=0.9)
    fig.suptitle("Error norm over trajectories at each brightness level")
    return _finish(fig, path)


def plot_final_errors(runs: Sequence[dict[str, Any]], path: str | Path, *,
                      paper: dict[str, dict[str, Any]] | None = None,
                      standard: float = 1.0) -> Path:
    """Final position and velocity errors (mean ± std over trajectories) per run.

    Parameters
    ----------
    runs
        Run summaries (:func:`lunanet.report.tables.summarize_runs`).
    path
        PNG file to write.
    paper
        The paper's numbers per detector (``final_position_error_m``,
        ``final_velocity_error_m_s``), drawn as diamonds at the standard brightness.
    standard
        The standard brightness level.
    """
    if not runs:
        raise ValueError("no runs to plot")
    detectors = list(dict.fromkeys(r["detector"] for r in runs))
    levels = sorted({r["brightness"] for r in runs})
    by = {(r["detector"], r["brightness"]): r for r in runs}
    width = 0.8 / len(detectors)
    x = np.arange(len(levels))
    fig = Figure(figsize=(9.5, 3.9), layout="constrained")
    axes = fig.subplots(1, 2)
    specs = (("final_position_error_m", "final position error (m)"),
             ("final_velocity_error_m_s", "final velocity error (m/s)"))
    for ax, (key, ylabel) in zip(axes, specs, strict=True):
        for i, d in enumerate(detectors):
            xs = x - 0.4 + width * (i + 0.5)
            mean = [by[(d, b)][f"{key}_mean"] if (d, b) in by else np.nan for b in levels]
            std = [by[(d, b)][f"{key}_std"] if (d, b) in by else np.nan for b in levels]
            mean = np.array([np.nan if m is None else m for m in mean], dtype=float)
            std = np.array([np.nan if s is None else s for s in std], dtype=float)
            ax.bar(xs, mean, width * 0.9, yerr=std, color=_color(d), alpha=0.85,
                   capsize=3, error_kw={"lw": 1}, label=_label(d))
            ref = (paper or {}).get(d, {}).get(key)
            if ref is not None and standard in levels:
                j = levels.index(standard)
                ax.plot(xs[j], ref, marker="D", ms=8, mfc="white", mec="k", mew=1.5, ls="none",
                        label="paper" if i == 0 else None)
        ax.set_xticks(x, [f"{fmt_brightness(b)}" for b in levels])
        ax.set_xlabel("brightness")
        ax.set_ylabel(ylabel)
        ax.set_ylim(bottom=0)
        _style(ax)
        ax.grid(False, axis="x")
    axes[0].legend(fontsize=8, framealpha=0.9)
    fig.suptitle("Final errors (mean ± std over trajectories); ◇ the paper's, standard "
                 "brightness")
    return _finish(fig, path)


def plot_craters(trials: Sequence[TrialResult], path: str | Path, *,
                 standard: float = 1.0) -> Path:
    """Matched craters per frame over time, and the distribution of track lengths.

    Parameters
    ----------
    trials
        Trials of a run.
    path
        PNG file to write.
    standard
        Brightness level whose track lengths are histogrammed.
    """
    if not trials:
        raise ValueError("no trials to plot")
    detectors = list(dict.fromkeys(t.detector for t in trials))
    levels = sorted({float(t.brightness) for t in trials})
    styles = dict(zip(levels, ["-", "--", ":", "-."] * (len(levels) // 4 + 1), strict=False))
    if standard in styles:
        # Standard brightness always solid; the others dashed or dotted.
        others = [b for b in levels if b != standard]
        styles = {standard: "-", **dict(zip(others, ["--", ":", "-."] * len(levels),
                                            strict=False))}
    fig = Figure(figsize=(10.5, 3.9), layout="constrained")
    axes = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.6, 1.0]})
    ax = axes[0]
    for d in detectors:
        for b in levels:
            group = [t for t in trials if t.detector == d and float(t.brightness) == b]
            if not group:
                continue
            tt, mean, _ = _mean_std(group, "craters_matched")
            ax.plot(tt, mean, color=_color(d), ls=styles[b], lw=1.5,
                    label=f"{_label(d)}, brightness {fmt_brightness(b)}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("matched craters per frame\n(mean over trajectories)")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7, ncol=len(detectors), frameon=False, loc="upper center",
              bbox_to_anchor=(0.5, -0.2))
    _style(ax)
    ax = axes[1]
    std_trials = [t for t in trials if float(t.brightness) == standard] or list(trials)
    lengths = {d: np.concatenate([t.track_lengths for t in std_trials if t.detector == d]
                                 or [np.zeros(0)]) for d in detectors}
    top = max([int(v.max()) for v in lengths.values() if v.size] or [1])
    bins = np.arange(0.5, top + 1.5, max(1, int(np.ceil(top / 30))))
    for d in detectors:
        if lengths[d].size:
            ax.hist(lengths[d], bins=bins, color=_color(d), alpha=0.5, label=_label(d),
                    weights=np.full(lengths[d].size, 1.0 / lengths[d].size))
            ax.axvline(np.mean(lengths[d]), color=_color(d), lw=1.5, ls="--")
    ax.set_xlabel("track length (frames)")
    ax.set_ylabel("share of tracks")
    ax.set_title(f"track lengths, brightness {fmt_brightness(standard)} (dashed: mean)", fontsize=9)
    ax.legend(fontsize=8, framealpha=0.9)
    _style(ax)
    fig.suptitle("Craters used by the filter")
    return _finish(fig, path)


def plot_trial(trial: TrialResult, path: str | Path) -> Path:
    """Errors of one trajectory with the filter's ±3-sigma and the Cramér-Rao bound."""
    fig = Figure(figsize=(12, 8.2), layout="constrained")
    axes = fig.subplots(3, 3, sharex=True)
    t = trial.t
    rows = (
        ("position", trial.position_error_m, trial.position_sigma_m, "m"),
        ("velocity", trial.velocity_error_m_s, trial.velocity_sigma_m_s, "m/s"),
    )
    color = _color(trial.detector)
    for r, (name, err, sig, unit) in enumerate(rows):
        for i, axis in enumerate("xyz"):
            ax = axes[r, i]
            ax.fill_between(t, -3 * sig[:, i], 3 * sig[:, i], color=color, alpha=0.15,
                            lw=0, label="filter ±3σ")
            ax.plot(t, err[:, i], color=color, lw=1.2, label="error")
            ax.axhline(0.0, color="k", lw=0.6)
            ax.set_title(f"{name} error, MCMF {axis}")
            ax.set_ylabel(unit)
            _style(ax)
    axes[0, 0].legend(loc="upper right", fontsize=8, frameon=False)
    norms = (
        (trial.position_error_norm_m, trial.bound_position_rms_m, "position error norm (m)"),
        (trial.velocity_error_norm_m_s, trial.bound_velocity_rms_m_s, "velocity error norm (m/s)"),
    )
    for i, (norm, bound, label) in enumerate(norms):
        ax = axes[2, i]
        ax.plot(t, norm, color=color, lw=1.2, label="error")
        ax.plot(t, bound, color="k", ls="--", lw=1.0, label="Cramér-Rao bound (RMS)")
        if _use_log([norm, bound]):
            ax.set_yscale("log")
        ax.set_title(label)
        ax.set_xlabel("time (s)")
        ax.legend(loc="upper right", fontsize=8, frameon=False)
        _style(ax)
    ax = axes[2, 2]
    ax.step(t, trial.craters_detected, where="mid", color="0.5", lw=1.0, label="detected")
    ax.step(t, trial.craters_matched, where="mid", color=color, lw=1.2, label="used by filter")
    if np.any(trial.false_matches):
        ax.step(t, trial.false_matches, where="mid", color="#c8412b", lw=1.0,
                label="false matches")
    ax.set_title("craters per frame")
    ax.set_xlabel("time (s)")
    ax.legend(loc="upper right", fontsize=8, frameon=False)
    _style(ax)
    s = trial.summary()
    fig.suptitle(
        f"{_label(trial.detector)}, brightness {fmt_brightness(trial.brightness)}, seed "
        f"{trial.seed}, start {trial.init}: final error {s['final_position_error_m']:.1f} m, "
        f"{s['final_velocity_error_m_s']:.3f} m/s (bound {s['final_position_bound_m']:.1f} m, "
        f"{s['final_velocity_bound_m_s']:.3f} m/s), mean NEES {s['nees_mean']:.2f}"
    )
    return _finish(fig, path)
