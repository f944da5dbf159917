"""Robust design: objectives, tuning with optax, sensitivity analysis."""
