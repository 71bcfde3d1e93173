"""General building blocks: samples, normalisation, the estimator contract, rollouts, metrics,
interval arithmetic, atomic files and the one BLAS-thread limit."""
