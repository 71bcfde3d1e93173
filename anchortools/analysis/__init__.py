"""Analyses of fitted models: Lyapunov certificates, hyper-parameter selection, the study runner."""
