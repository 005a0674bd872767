"""Estimation: initial alignment, and the error-state filter and smoother built on it."""
