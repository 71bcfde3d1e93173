"""Saved predictors (no pickle), Rerun recordings and report formatting."""
