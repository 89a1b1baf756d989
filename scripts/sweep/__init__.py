"""The sweep and its store, for scripts/benchmark.py: settings (its flags and the environment lists), plan (arms,
presets, the grid packed into processes), store (a run's record, fingerprint and staleness), estimate (a dry run's
wall time), slurm (the array job). Imports go one way: settings <- plan <- store, estimate, slurm; the package reads
training/ and nothing above it."""
