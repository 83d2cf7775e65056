"""Summary statistics of a Monte Carlo run and the paper's tables.

One *run* is the set of trials of one detector at one brightness level (one trial per
trajectory seed). Its statistics are taken over trajectories:

* final position / velocity error: norm of the estimate-minus-truth error at the last frame,
  mean, standard deviation, RMS, median and maximum over trajectories;
* ``mean_track_length``: per trajectory, the mean number of frames a used crater was tracked
  (:attr:`TrialResult.mean_track_length`; tracks of one frame count), then the mean over the
  trajectories that used a crater (the paper's "average length of detection"; ``None`` when
  none did, ``trajectories_without_track`` counts those left out);
  ``mean_track_length_pooled``: the mean over all the run's tracks pooled, which weighs each
  trajectory by its number of tracks (the mean of the track-length histogram;
  :func:`track_length_means` gives both);
* ``craters_per_trajectory``: distinct catalog craters used in a trajectory, mean over
  trajectories (the paper's "average number of craters detected");
* ``craters_per_frame``: matched craters per frame, mean over frames and trajectories;
* ``false_match_rate``: false matches over all matches, pooled over the run.

References
----------
Downes, L. M., Steiner, T. J., How, J. P., "Lunar Terrain Relative Navigation Using a
Convolutional Neural Network for Visual Crater Detection", American Control Conference, 2020.
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from lunanet.sim.results import TrialResult
from lunanet.sim.scenario import ScenarioConfig

__all__ = [
    "PAPER",
    "SUMMARY_FORMAT",
    "Table",
    "build_summary",
    "craters_table",
    "final_error_table",
    "fmt_brightness",
    "paper_comparison_table",
    "runs_table",
    "standard_brightness",
    "summarize_runs",
    "track_length_means",
    "track_length_table",
]

SUMMARY_FORMAT = 1

PAPER: dict[str, dict[str, Any]] = {
    "lunanet": {
        "final_position_error_m": 0.53,
        "final_velocity_error_m_s": 0.09,
        "mean_track_length": [13.0, 13.0],
        "craters_per_trajectory": [16.0, 19.0],
    },
    "trinary": {
        "final_position_error_m": 1.33,
        "final_velocity_error_m_s": 0.12,
        "mean_track_length": [5.0, 7.0],
        "craters_per_trajectory": [16.0, 29.0],
    },
}
"""The paper's reported numbers: final errors at standard brightness (mean over trajectories);
track length and crater counts as the range over its brightness levels."""

PAPER_RATIOS = {"final_position_error": 0.40, "final_velocity_error": 0.75}
"""LunaNet over trinary final errors in the paper (0.53/1.33 rounded up, 0.09/0.12)."""


def _f(x: float) -> float | None:
    """A JSON-safe float: ``None`` for NaN and infinities."""
    x = float(x)
    return x if math.isfinite(x) else None


def _stats(values: Sequence[float], name: str) -> dict[str, float | None]:
    v = np.asarray(values, dtype=float)
    return {
        f"{name}_mean": _f(np.mean(v)),
        f"{name}_std": _f(np.std(v)),
        f"{name}_rms": _f(np.sqrt(np.mean(v**2))),
        f"{name}_median": _f(np.median(v)),
        f"{name}_max": _f(np.max(v)),
    }


def fmt_brightness(b: float) -> str:
    """A brightness level for people: ``0.7``, ``1.0``, ``1.25``."""
    b = float(b)
    return f"{b:.1f}" if round(b, 1) == b else f"{b:g}"


def standard_brightness(levels: Sequence[float]) -> float:
    """The standard brightness of a run: 1.0 when present, else the level closest to it."""
    return float(min(levels, key=lambda b: (abs(float(b) - 1.0), float(b))))


def _groups(trials: Sequence[TrialResult]) -> dict[tuple[str, float], list[TrialResult]]:
    groups: dict[tuple[str, float], list[TrialResult]] = {}
    for t in sorted(trials, key=lambda t: (t.detector, float(t.brightness), int(t.seed))):
        groups.setdefault((t.detector, float(t.brightness)), []).append(t)
    return groups


def track_length_means(trials: Sequence[TrialResult]) -> tuple[float, float]:
    """The two means of the track lengths of a group of trials.

    A track is a catalog crater the filter used, its length the number of frames it was
    matched and accepted (tracks of one frame count). A trajectory that used no crater has
    no track length: it is left out of both means (counting it as 0, as
    :attr:`TrialResult.mean_track_length` does, would mix "no crater" into the length).

    Returns
    -------
    per_trajectory
        Mean over the trajectories with a track of each one's mean track length: the tables'
        ``mean_track_length`` (NaN without any track).
    pooled
        Mean over every track of the group, pooled: the mean of the track-length histogram
        (NaN without any). It weighs each trajectory by its number of tracks, so it differs
        from ``per_trajectory`` when trajectories with more tracks have longer (or shorter)
        ones.
    """
    tracked = [np.asarray(t.track_lengths, dtype=float) for t in trials if len(t.track_lengths)]
    if not tracked:
        return float("nan"), float("nan")
    return (float(np.mean([v.mean() for v in tracked])),
            float(np.mean(np.concatenate(tracked))))


def summarize_runs(trials: Sequence[TrialResult]) -> list[dict[str, Any]]:
    """Statistics per (detector, brightness), sorted by detector then brightness.

    Parameters
    ----------
    trials
        Trials of one Monte Carlo run, any order.

    Returns
    -------
    list of dict
        One entry per run with at least the keys of the command-line contract:
        ``detector, brightness, trajectories, final_position_error_m_mean,
        final_velocity_error_m_s_mean, mean_track_length, craters_per_trajectory,
        craters_per_frame, false_match_rate``.
    """
    runs = []
    for (detector, brightness), group in _groups(trials).items():
        matched = sum(int(np.sum(t.craters_matched)) for t in group)
        false = sum(int(np.sum(t.false_matches)) for t in group)
        wrong = sum(int(np.sum(t.wrong_identity_matches)) for t in group)
        # track lengths over the trajectories that used a crater (track_length_means)
        track = [t.mean_track_length for t in group if len(t.track_lengths)]
        _, pooled_track = track_length_means(group)
        craters = [t.distinct_craters for t in group]
        # A trial without a final estimate (diverged, or a lost start that never identified a
        # frame: NaN errors) makes the error statistics None rather than hiding it; the count
        # says how many, and the means over the others are given apart.
        est = [t for t in group if np.isfinite(t.final_position_error_m)
               and np.isfinite(t.final_velocity_error_m_s)]
        entry: dict[str, Any] = {
            "detector": detector,
            "brightness": brightness,
            "trajectories": len(group),
            "trajectories_without_estimate": len(group) - len(est),
            "frames": int(group[0].frames),
        }
        entry.update(_stats([t.final_position_error_m for t in group], "final_position_error_m"))
        entry.update(_stats([t.final_velocity_error_m_s for t in group],
                            "final_velocity_error_m_s"))
        if est and len(est) < len(group):
            entry["final_position_error_m_mean_with_estimate"] = _f(np.mean(
                [t.final_position_error_m for t in est]))
            entry["final_velocity_error_m_s_mean_with_estimate"] = _f(np.mean(
                [t.final_velocity_error_m_s for t in est]))
        est = est or group  # sigmas and bounds below: over the trials with an estimate
        entry.update({
            "final_position_sigma_m_mean": _f(np.mean(
                [np.linalg.norm(t.position_sigma_m[-1]) for t in est])),
            "final_velocity_sigma_m_s_mean": _f(np.mean(
                [np.linalg.norm(t.velocity_sigma_m_s[-1]) for t in est])),
            "final_position_bound_m_mean": _f(np.mean(
                [t.bound_position_rms_m[-1] for t in est])),
            "final_velocity_bound_m_s_mean": _f(np.mean(
                [t.bound_velocity_rms_m_s[-1] for t in est])),
            "mean_track_length": _f(np.mean(track)) if track else None,
            "mean_track_length_std": _f(np.std(track)) if track else None,
            "mean_track_length_pooled": _f(pooled_track),
            "trajectories_without_track": len(group) - len(track),
            "craters_per_trajectory": _f(np.mean(craters)),
            "craters_per_trajectory_std": _f(np.std(craters)),
            "craters_per_frame": _f(np.mean([t.craters_per_frame for t in group])),
            "detections_per_frame": _f(np.mean([np.mean(t.craters_detected) for t in group])),
            "false_matches": false,
            "false_match_rate": _f(false / matched) if matched else 0.0,
            "wrong_identity_rate": _f(wrong / matched) if matched else 0.0,
            "nees_mean": _f(np.mean([t.nees_mean for t in est])),
        })
        runs.append(entry)
    return runs


def _comparisons(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """LunaNet / trinary final-error ratios per brightness (the issue's targets)."""
    by = {(r["detector"], r["brightness"]): r for r in runs}
    out = []
    for b in sorted({r["brightness"] for r in runs}):
        ln, tr = by.get(("lunanet", b)), by.get(("trinary", b))
        if ln is None or tr is None:
            continue
        pos = _ratio(ln["final_position_error_m_mean"], tr["final_position_error_m_mean"])
        vel = _ratio(ln["final_velocity_error_m_s_mean"], tr["final_velocity_error_m_s_mean"])
        out.append({
            "brightness": b,
            "position_error_ratio": pos,
            "velocity_error_ratio": vel,
            "paper_position_error_ratio": PAPER_RATIOS["final_position_error"],
            "paper_velocity_error_ratio": PAPER_RATIOS["final_velocity_error"],
            "position_target_met": None if pos is None else pos <= PAPER_RATIOS[
                "final_position_error"],
            "velocity_target_met": None if vel is None else vel <= PAPER_RATIOS[
                "final_velocity_error"],
        })
    return out


def _ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or b == 0:
        return None
    return _f(a / b)


def build_summary(config: ScenarioConfig, trials: Sequence[TrialResult]) -> dict[str, Any]:
    """The content of ``DIR/summary.json``.

    Deterministic: the same trials give the same summary, whatever the number of workers,
    the order of completion, or interruptions (wall times are kept apart under ``timing``,
    and are those recorded with the trials).
    """
    runs = summarize_runs(trials)
    elapsed = [float(t.elapsed_s) for t in trials]
    out = _summary(config, trials, runs, elapsed)
    # a descent and a star tracker's errors (issue 27); absent otherwise (summaries as before)
    if config.trajectory.kind == "descent":
        first = [t.meta["trajectory"]["first_alt_km"] for t in trials if "trajectory" in t.meta]
        out["altitude_km"] = [config.trajectory.periapsis_alt_km,
                              _f(max(first)) if first else None]
        out["trajectory"] = config.trajectory.model_dump(mode="json")
    if config.attitude.star_tracker:
        out["attitude"] = {
            "assumed": config.attitude.model_dump(mode="json"),
            "true_by_seed": {str(t.seed): t.meta["attitude"]["true"] for t in trials
                             if "attitude" in t.meta}}
    return out


def _summary(config, trials, runs, elapsed) -> dict[str, Any]:
    return {
        "format": SUMMARY_FORMAT,
        "config_digest": config.digest(),
        "frames": config.frames,
        "dt_s": config.dt_s,
        "trajectories": config.trajectories,
        "seeds": [config.seed, config.seed + config.trajectories - 1],
        "detectors": list(config.detectors),
        "brightness": [float(b) for b in config.brightness],
        "standard_brightness": standard_brightness(config.brightness),
        "init": config.init,
        # what one pixel is on the ground (the report's reading of the errors)
        "camera": {**config.camera.model_dump(), "focal_px": _f(
            0.5 * config.camera.width / math.tan(math.radians(config.camera.fov_deg) / 2.0))},
        "altitude_km": [config.orbit.alt_km_min, config.orbit.alt_km_max],
        "world": config.world.kind,
        "map": {"source": config.map.source, "data_dir": config.map.data_dir},
        # the noise figures each detector's navigator used, and where each came from
        "noise": {d: config.filter.noise_figures(d, config.world.kind, config.match).to_dict()
                  for d in config.detectors},
        "trials": len(trials),
        "runs": runs,
        "comparisons": _comparisons(runs),
        "paper": PAPER,
        "timing": {
            "trial_s_total": _f(sum(elapsed)),
            "trial_s_mean": _f(np.mean(elapsed)) if elapsed else None,
        },
    }


@dataclass(frozen=True)
class Table:
    """A small table: a title, column headers and rows of cells (strings or numbers)."""

    title: str
    columns: tuple[str, ...]
    rows: tuple[tuple[Any, ...], ...]
    note: str = ""

    def _cells(self) -> list[list[str]]:
        return [[_cell(c) for c in row] for row in self.rows]

    def to_text(self) -> str:
        """Aligned plain text (for the terminal)."""
        cells = self._cells()
        widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h)
                  for i, h in enumerate(self.columns)]
        lines = [self.title,
                 "  ".join(h.ljust(w) for h, w in zip(self.columns, widths, strict=True)),
                 "  ".join("-" * w for w in widths)]
        lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in cells]
        if self.note:
            lines.append(self.note)
        return "\n".join(lines)

    def to_markdown(self) -> str:
        head = "| " + " | ".join(self.columns) + " |"
        sep = "|" + "|".join("---" for _ in self.columns) + "|"
        body = ["| " + " | ".join(r) + " |" for r in self._cells()]
        out = [f"### {self.title}", "", head, sep, *body]
        if self.note:
            out += ["", self.note]
        return "\n".join(out)

    def to_html(self) -> str:
        head = "".join(f"<th>{html.escape(h)}</th>" for h in self.columns)
        body = "".join(
            "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>"
            for r in self._cells()
        )
        note = f"<p class='note'>{html.escape(self.note)}</p>" if self.note else ""
        return (f"<table><caption>{html.escape(self.title)}</caption><thead><tr>{head}</tr>"
                f"</thead><tbody>{body}</tbody></table>{note}")


def _cell(x: Any) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float):
        return f"{x:.3g}" if abs(x) < 1000 else f"{x:.0f}"
    return str(x)


def _pm(mean: float | None, std: float | None, digits: int = 1) -> str:
    if mean is None:
        return "n/a"
    return f"{mean:.{digits}f} ± {std:.{digits}f}" if std is not None else f"{mean:.{digits}f}"


def _range(r: Sequence[float] | None) -> str:
    if r is None:
        return ""
    lo, hi = r
    return f"{lo:g}" if lo == hi else f"{lo:g}-{hi:g}"


def _per_detector_table(runs: list[dict[str, Any]], key: str, title: str, note: str, *,
                        left_out: str | None = None) -> Table:
    levels = sorted({r["brightness"] for r in runs})
    by = {(r["detector"], r["brightness"]): r for r in runs}
    detectors = list(dict.fromkeys(r["detector"] for r in runs))
    rows = []
    for d in detectors:
        cells = []
        for b in levels:
            r = by.get((d, b))
            cell = _pm(r[key], r.get(f"{key}_std")) if r else ""
            if r and left_out and r.get(left_out):  # a mean over fewer trajectories: say so
                cell += f" (N={r['trajectories'] - r[left_out]} of {r['trajectories']})"
            cells.append(cell)
        rows.append((d, *cells, _range(PAPER.get(d, {}).get(key))))
    columns = ("detector", *(f"brightness {fmt_brightness(b)}" for b in levels), "paper")
    return Table(title, columns, tuple(rows), note)


def track_length_table(runs: list[dict[str, Any]]) -> Table:
    """The paper's table of the average length of detection (frames a crater is tracked)."""
    return _per_detector_table(
        runs, "mean_track_length", "Average length of detection (frames)",
        "Mean ± std over trajectories of each trajectory's mean track length (frames a used "
        "crater was matched, tracks of one frame included); a trajectory that used no crater "
        "has no track length and is left out ((N=k of n): over k of the n trajectories). The "
        "craters figure's histogram pools the tracks instead: its mean (dotted) weighs each "
        "trajectory by its number of tracks. Paper: range over its brightness levels.",
        left_out="trajectories_without_track",
    )


def craters_table(runs: list[dict[str, Any]]) -> Table:
    """The paper's table of the average number of craters detected per trajectory."""
    return _per_detector_table(
        runs, "craters_per_trajectory", "Average number of craters detected per trajectory",
        "Distinct catalog craters used by the filter, mean ± std over trajectories; paper: "
        "range over its brightness levels.",
    )


def final_error_table(runs: list[dict[str, Any]], standard: float) -> Table:
    """Final position and velocity errors at every brightness, with the paper's at standard."""
    rows = []
    for r in runs:
        paper = PAPER.get(r["detector"], {}) if r["brightness"] == standard else {}
        rows.append((
            r["detector"], fmt_brightness(r["brightness"]), r["trajectories"],
            _pm(r["final_position_error_m_mean"], r["final_position_error_m_std"], 2),
            paper.get("final_position_error_m", ""),
            _pm(r["final_velocity_error_m_s_mean"], r["final_velocity_error_m_s_std"], 3),
            paper.get("final_velocity_error_m_s", ""),
        ))
    return Table(
        "Final error (norm at the last frame, mean ± std over trajectories)",
        ("detector", "brightness", "trajectories", "position (m)", "paper (m)",
         "velocity (m/s)", "paper (m/s)"),
        tuple(rows),
        "The paper reports final errors at standard brightness only.",
    )


def runs_table(runs: list[dict[str, Any]]) -> Table:
    """Every run's main statistics in one table (the command's terminal output)."""
    rows = tuple(
        (r["detector"], fmt_brightness(r["brightness"]), r["trajectories"],
         r["final_position_error_m_mean"], r["final_velocity_error_m_s_mean"],
         r["final_position_bound_m_mean"], r["mean_track_length"], r["craters_per_trajectory"],
         r["craters_per_frame"], r["false_match_rate"], r["nees_mean"])
        for r in runs
    )
    return Table(
        "Monte Carlo runs (means over trajectories)",
        ("detector", "brightness", "N", "pos err (m)", "vel err (m/s)", "pos bound (m)",
         "track len", "craters", "craters/frame", "false rate", "NEES"),
        rows,
    )


def _span(values: Sequence[float | None], digits: int = 1) -> str:
    v = [x for x in values if x is not None]
    if not v:
        return "n/a"
    lo, hi = min(v), max(v)
    return f"{lo:.{digits}f}" if round(lo, digits) == round(hi, digits) else \
        f"{lo:.{digits}f}-{hi:.{digits}f}"


def _num(x: float | None, digits: int) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


def paper_comparison_table(runs: list[dict[str, Any]], standard: float) -> Table:
    """The paper's headline numbers beside ours, one row per detector.

    Final errors are ours at the standard brightness (mean over trajectories); track length
    and crater counts are the range of the per-brightness means, as the paper reports them.
    """
    rows = []
    for d in dict.fromkeys(r["detector"] for r in runs):
        mine = [r for r in runs if r["detector"] == d]
        std = next((r for r in mine if r["brightness"] == standard), None)
        paper = PAPER.get(d, {})
        rows.append((
            d,
            _num(std and std["final_position_error_m_mean"], 2),
            paper.get("final_position_error_m", ""),
            _num(std and std["final_velocity_error_m_s_mean"], 3),
            paper.get("final_velocity_error_m_s", ""),
            _span([r["mean_track_length"] for r in mine]),
            _range(paper.get("mean_track_length")),
            _span([r["craters_per_trajectory"] for r in mine]),
            _range(paper.get("craters_per_trajectory")),
        ))
    return Table(
        "This run beside the paper",
        ("detector", "final pos. err. (m)", "paper", "final vel. err. (m/s)", "paper",
         "track length (frames)", "paper", "craters per trajectory", "paper"),
        tuple(rows),
        f"Final errors at brightness {fmt_brightness(standard)}; track length and craters: "
        "range over the brightness levels of this run.",
    )
