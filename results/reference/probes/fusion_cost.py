"""Instrument rows with the fusion module against the sensor row, one planner, seed 0, on the first
1 000 test scenes (what probe_bstep's 1 000-scene runs and a 3 000-scene run share):

    python results/reference/probes/fusion_cost.py SENSOR_RUN NAME=RUN [NAME=RUN ...]

The two runs of the closing note (b alone, the agent branch alone) were made with
    python -m uniuncer_mini.experiment.run --preset paper --seed 0 --threads 1 --perception sensor \
        --s-uncer --d-uncer --fusion-input scale --out RUN        (b alone)
    python -m uniuncer_mini.experiment.run --preset paper --seed 0 --threads 1 --perception sensor \
        --d-uncer --out RUN                                       (the agent branch alone)
"""
import sys
from pathlib import Path

import numpy as np

from uniuncer_mini.evaluation.tables import format_change, paired_bootstrap, per_scene_averages

SCENES = 1000
sensor = per_scene_averages(Path(sys.argv[1]))
for arg in sys.argv[2:]:
    name, folder = arg.split("=", 1)
    run = per_scene_averages(Path(folder))
    cells = [format_change(*paired_bootstrap(run[m][None, :SCENES], sensor[m][None, :SCENES])) for m in ("l2_avg", "col_avg")]
    print(f"{name:14s} L2 {run['l2_avg'][:SCENES].mean():.3f} col {run['col_avg'][:SCENES].mean():.3f}  vs sensor: L2 {cells[0]}, col {cells[1]}")
