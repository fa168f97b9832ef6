"""uniuncer-mini: a CPU workbench reproducing the UniUncer ablation study on a synthetic BEV world."""

__version__ = "0.1.0"
