"""The ω study, for scripts/omega_mc.py: settings (its flags and defaults), sim (environments copied exactly),
estimator (the batch, the Monte Carlo truth, the continuations), measures, aligned (a sample's own ω against ω
permuted), bias (bias and variance apart), sections, words and report (OMEGA.md and its figure). Reads machinery.py
(omega_mc.py itself reads training/); nothing imports it but scripts/omega_mc.py."""
