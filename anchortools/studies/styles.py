"""How the reproduction figures and tables name and draw each predictor (one place for every study)."""

from __future__ import annotations

__all__ = ["COLORS", "LABELS", "LINESTYLES", "MARKERS"]

#: The paper's names of the predictors.
LABELS = {
    "equilibrium_prior": "EQUILIBRIUM PRIOR",
    "neural_prior": "NEURAL PRIOR",
    "residual": "RESIDUAL",
    "hybrid": "HYBRID",
    "neural_hybrid": "NEURAL HYBRID",
}
MARKERS = {"equilibrium_prior": "o", "neural_prior": "s", "residual": "^", "hybrid": "D", "neural_hybrid": "v"}
LINESTYLES = {"equilibrium_prior": "-", "neural_prior": "--", "residual": "-", "hybrid": "-", "neural_hybrid": ":"}
COLORS = {"truth": "0.45", "equilibrium_prior": "tab:blue", "neural_prior": "tab:purple", "residual": "tab:orange",
          "hybrid": "tab:green", "neural_hybrid": "tab:olive"}
