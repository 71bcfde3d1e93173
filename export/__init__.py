"""Export of fitted predictors as CasADi Functions, and MPC built on them."""

__all__: list[str] = []
