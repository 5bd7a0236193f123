"""Metrics and their tuning: what NUTS's mass matrix is, and how it is found (the
Laplace approximation at the mode, shrinkage of the warm-up's covariance, Adam)."""
