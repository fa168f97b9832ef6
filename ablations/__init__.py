"""The ablation sweep: grid files, the runner, the command line (python -m ablations)."""
