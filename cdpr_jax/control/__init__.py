"""The controller: command schedule (high-level loop), inner-loop laws, actuator model,
trajectories.
"""
