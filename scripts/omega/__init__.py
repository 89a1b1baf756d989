"""The ω study, for scripts/omega_mc.py: settings (its flags and defaults), estimator (state copies, the batch, the
Monte Carlo truth, the continuations), measures, bias (bias and variance apart), sections and report (OMEGA.md and its
figure). Reads training/ and machinery.py; nothing imports it but scripts/omega_mc.py."""
