"""nashnet: attack-resilient distributed Nash equilibrium seeking (Feng & Hu) as networked
software. The pure core is ``nashnet.core``; processes, Zenoh, MCAP and Rerun live at the edges."""
from .api import (SimulationResult, bundled_scenario, load_scenario, run, scenario_from_dict,
                  schedule, simulate, theory)
from .core.errors import ConvergenceError, ScenarioError
from .core.scenario import Scenario


def _version() -> str:
    """The version is pyproject.toml's, read from the installed package's metadata (one place)."""
    from importlib import metadata

    try:
        return metadata.version("nashnet")
    except metadata.PackageNotFoundError:  # a source tree on sys.path that was never installed
        return "0+unknown"


__version__ = _version()
__all__ = ["__version__", "Scenario", "ScenarioError", "ConvergenceError", "SimulationResult", "bundled_scenario",
           "load_scenario", "run", "scenario_from_dict", "schedule", "simulate", "theory"]
