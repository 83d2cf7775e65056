"""Simulation: scenarios, trials, Monte Carlo runs and matcher evaluation.

Names are imported lazily (PEP 562) so that ``import lunanet.sim`` (and the light modules under
it, such as :mod:`lunanet.sim.persistence`) do not pull in the camera, matcher or detectors.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "DEMO_SETTINGS",
    "MonteCarloRun",
    "RunStore",
    "ScenarioConfig",
    "TrialResult",
    "demo_config",
    "evaluate_matcher",
    "load_config",
    "run_montecarlo",
    "run_trajectory_group",
    "run_trial",
    "trials_equal",
]

_SOURCES = {
    "DEMO_SETTINGS": "lunanet.sim.montecarlo",
    "MonteCarloRun": "lunanet.sim.montecarlo",
    "RunStore": "lunanet.sim.persistence",
    "ScenarioConfig": "lunanet.sim.scenario",
    "TrialResult": "lunanet.sim.results",
    "demo_config": "lunanet.sim.montecarlo",
    "evaluate_matcher": "lunanet.sim.evaluate_matcher",
    "load_config": "lunanet.sim.scenario",
    "run_montecarlo": "lunanet.sim.montecarlo",
    "run_trajectory_group": "lunanet.sim.trial",
    "run_trial": "lunanet.sim.trial",
    "trials_equal": "lunanet.sim.persistence",
}


def __getattr__(name: str) -> Any:
    module = _SOURCES.get(name)
    if module is None:
        raise AttributeError(f"module 'lunanet.sim' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
