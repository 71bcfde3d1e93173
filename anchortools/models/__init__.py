"""Fitted models: feature lifts, ridge, anchors, residuals, the anchored predictor, its
certificate, and the baselines."""
