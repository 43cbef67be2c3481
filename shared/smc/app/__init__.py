"""The applications: the `smc` command, export of logs to files and figures, the in-process
simulated mission, the evaluation (experiments) and `make bench`."""
