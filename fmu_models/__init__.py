"""Plant models written once in CasADi (simulators, and later their FMU packaging)."""

from .base import EquilibriumResult, Plant, SimulationResult

__all__ = ["EquilibriumResult", "Plant", "SimulationResult"]
