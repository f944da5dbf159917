"""Uncertainty sources: stiffness, measurement error, start-pose error."""
