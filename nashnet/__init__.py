"""nashnet: attack-resilient distributed Nash equilibrium seeking (Feng & Hu) as networked
software. The pure core is ``nashnet.core``; processes, Zenoh, MCAP and Rerun live at the edges."""
from .api import (SimulationResult, bundled_scenario, load_scenario, run, scenario_from_dict,
                  schedule, simulate, theory)
from .core.errors import ConvergenceError, ScenarioError
from .core.scenario import Scenario


__version__ = "0.1.0"  # the one place the version is written: pyproject.toml reads it
__all__ = ["__version__", "Scenario", "ScenarioError", "ConvergenceError", "SimulationResult", "bundled_scenario",
           "load_scenario", "run", "scenario_from_dict", "schedule", "simulate", "theory"]
