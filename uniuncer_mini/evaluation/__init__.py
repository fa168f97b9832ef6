"""Scoring. Open loop (nuScenes style): `metrics`, `evaluate`, the sweep's tables `tables`, the
uncertainty analysis `analysis`. The two-stage benchmark (NAVSIM style): the LQR tracker and bicycle
`simulation`, the EPDMS sub-metrics `scorer` and their aggregation `epdms`, its scenes `navhard`,
the benchmark itself `two_stage`."""
