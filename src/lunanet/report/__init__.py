"""Reports of Monte Carlo runs: ``summary.json``, the paper's tables, figures, ``report.html``.

:func:`write_report` reads a finished run folder (or takes its trials) and writes::

    DIR/summary.json      runs list and comparisons (lunanet.report.tables.build_summary)
    DIR/tables.md         the tables in Markdown
    DIR/figures/*.png     errors_<detector>.png (paper Figs. 3, 4), brightness.png (Fig. 5),
                          final_errors.png, craters.png
    DIR/report.html       one self-contained page: tables, figures, config, paper's numbers
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lunanet.files import atomic_write_bytes
from lunanet.report import plots
from lunanet.report.html import Figure, render_html
from lunanet.report.tables import (
    PAPER,
    Table,
    build_summary,
    craters_table,
    final_error_table,
    fmt_brightness,
    paper_comparison_table,
    runs_table,
    summarize_runs,
    track_length_table,
)
from lunanet.sim.persistence import RunStore
from lunanet.sim.results import TrialResult
from lunanet.sim.scenario import ScenarioConfig

__all__ = [
    "PAPER",
    "Report",
    "Table",
    "build_summary",
    "craters_table",
    "final_error_table",
    "paper_comparison_table",
    "runs_table",
    "summarize_runs",
    "track_length_table",
    "write_report",
]


@dataclass(frozen=True)
class Report:
    """Where a report was written, and its summary."""

    out_dir: Path
    summary_path: Path
    html_path: Path
    tables_path: Path
    figures: tuple[Path, ...]
    summary: dict[str, Any]
    tables: tuple[Table, ...]


def write_report(out_dir: str | Path, *, config: ScenarioConfig | None = None,
                 trials: Sequence[TrialResult] | None = None,
                 world: dict | None = None) -> Report:
    """Write the summary, tables, figures and HTML page of a Monte Carlo run.

    Parameters
    ----------
    out_dir
        The run folder.
    config, trials
        The run's config and trials; read (and verified) from ``out_dir`` when not given.
    world : dict, optional
        The run's world record (:func:`lunanet.sim.trial.trial_world_info`: the map's files,
        checksums and coverage; the DEM's), added to the summary's ``map`` and ``terrain``.

    Returns
    -------
    Report
        Paths written and the summary.

    Raises
    ------
    ConfigError
        ``out_dir`` is not a complete run folder (when trials are read from it).
    """
    out_dir = Path(out_dir)
    if config is None or trials is None:
        store = RunStore.open_existing(out_dir) if config is None else RunStore(out_dir, config)
        config = store.config
        trials = store.load_all() if trials is None else trials
    trials = sorted(trials, key=lambda t: (t.detector, float(t.brightness), int(t.seed)))
    if not trials:
        raise ValueError("a report needs at least one trial")
    summary = build_summary(config, trials)
    if world:
        summary.update({k: world[k] for k in ("map", "terrain", "imagery") if k in world})
    runs = summary["runs"]
    standard = summary["standard_brightness"]
    tables = (
        paper_comparison_table(runs, standard),
        track_length_table(runs),
        craters_table(runs),
        final_error_table(runs, standard),
        runs_table(runs),
    )
    fig_dir = out_dir / "figures"
    figures: list[Figure] = []
    std_trials = [t for t in trials if float(t.brightness) == standard]
    for number, d in enumerate(dict.fromkeys(t.detector for t in trials)):
        group = [t for t in std_trials if t.detector == d]
        path = plots.plot_error_norms(group, fig_dir / f"errors_{d}.png")
        figures.append(Figure(path, (
            f"Position (top) and velocity (bottom) error norm of every trajectory with the "
            f"{plots.DETECTOR_LABELS.get(d, d)} detector at brightness {fmt_brightness(standard)} "
            f"(paper Fig. {3 + number}), with the filter's 3σ and the Cramér-Rao bound.")))
    if len({float(t.brightness) for t in trials}) > 1:
        path = plots.plot_brightness(trials, fig_dir / "brightness.png")
        figures.append(Figure(path, (
            "Mean ± 1σ (over trajectories) of the position and velocity error norms at each "
            "brightness level, per detector (paper Fig. 5).")))
    path = plots.plot_final_errors(runs, fig_dir / "final_errors.png", paper=PAPER,
                                   standard=standard)
    figures.append(Figure(path, (
        "Final errors per detector and brightness (mean ± std over trajectories); diamonds, "
        "labelled with their values: the paper's numbers at standard brightness. An axis "
        "spanning more than a decade is logarithmic, so that the paper's errors stay readable "
        "beside ours.")))
    path = plots.plot_craters(trials, fig_dir / "craters.png", standard=standard)
    figures.append(Figure(path, (
        "Matched craters per frame (mean over trajectories) and the distribution of track "
        "lengths at standard brightness (frames a used crater was matched; every track of the "
        "trajectories pooled, tracks of one frame included). Two means per detector: dashed, "
        "the mean over trajectories of each trajectory's mean track length, the number in the "
        "tables; dotted, the mean of the pooled tracks, the histogram's own mean. They differ "
        "when trajectories with more tracks have longer ones (the pooled mean weighs each "
        "trajectory by its number of tracks); a trajectory that used no crater is in neither.")))
    summary_path = out_dir / "summary.json"
    atomic_write_bytes(summary_path, (json.dumps(summary, indent=2, allow_nan=False)
                                      + "\n").encode())
    tables_path = out_dir / "tables.md"
    atomic_write_bytes(tables_path, ("\n\n".join(t.to_markdown() for t in tables)
                                     + "\n").encode())
    synthetic = all(bool(t.meta.get("synthetic")) for t in trials)
    page = render_html(summary, tables, figures, config.to_toml(), synthetic=synthetic)
    html_path = out_dir / "report.html"
    atomic_write_bytes(html_path, page.encode())
    return Report(out_dir, summary_path, html_path, tables_path,
                  tuple(f.path for f in figures), summary, tables)
