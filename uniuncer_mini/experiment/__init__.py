"""One experiment: its configuration `runconfig`, the training loop `train`, the run `run` (the
sweeps over many runs are the `ablations` package beside this one)."""
