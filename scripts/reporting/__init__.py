"""The report, for scripts/report.py: stats (pure statistics) <- store (the store as read, the paper's constants,
stale runs) <- settings (its flags) <- cells (the store scored) <- figures, sections, verdict <- beyond, humanoid.
Reads sweep/ (the grid and staleness); imported by scripts/report.py, compare_stores.py and summarize_runs.py (stats)."""
