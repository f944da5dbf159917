"""The simulation engine: one control period, a single simulation, the Monte-Carlo driver
and its chunk program, metrics and reductions, host statistics.
"""
