"""Workflows built on fit: simulation-based calibration, posterior predictive checks,
active querying of the demonstrator, and the social-learning weights fitted to behaviour."""
