"""smc-search: Spectral Multiscale Coverage (SMC) and adaptive search for UAV teams.

The numerical core (basis, metric, coverage state, control laws, planner) is pure and
free of I/O; services and the command line are thin shells around it. Equation numbers
in docstrings refer to the reference paper (Spectral Multiscale Coverage, sec. II-III).
"""

__version__ = "0.1.0"
