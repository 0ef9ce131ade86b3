"""Inference: fit human models to logs by NUTS or SVI, compare them, calibrate them."""
