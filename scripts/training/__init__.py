"""The training scripts as every tool sees them: loader (a script as a module, a saved model, the policy's action) and
code_hash (the code fingerprint the store records). Imports nothing of the other packages."""
