"""WorldConfig: every knob of the synthetic world, in one validated dataclass.

A config is hashed (with the seed, the split and the scene count) into the dataset cache key, so
two ablation rows with the same world train and test on the very same scenes.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass

LAYOUTS = ("straight", "curve", "intersection", "t_junction", "merge")
SPLITS = ("stage1", "stage2")


class ConfigError(ValueError):
    """A configuration value that cannot work; the message names the field."""


@dataclass(frozen=True)
class WorldConfig:
    # --- scene content -------------------------------------------------------------------------
    layout_mix: tuple = (0.2, 0.15, 0.3, 0.15, 0.2)  # weights of LAYOUTS: straight, curve, intersection, t_junction, merge
    event_rate: float = 0.45         # share of scenes with an event (cut-in, hard braking, pedestrian, light change) that makes the expert depart from its history
    vehicle_density: float = 3.0     # vehicles spawned per 100 m of lane (cars, trucks, cyclists)
    pedestrian_rate: float = 0.5     # expected pedestrians per crossing / sidewalk strip
    max_static_obstacles: int = 3    # parked obstacles beside the road, 0..this many per scene
    lane_change_rate: float = 0.15   # probability that an agent changes lane during the scene
    # --- sensor (aleatoric noise; the Laplace scale of every rendered vertex is stored) ----------
    noise_mult: float = 1.0          # multiplies every Laplace scale b (0: the sensor renders the truth)
    noise_correlation: float = 0.0   # correlation of the noise of an element's vertices (map: neighbours along a line;
                                     # agents: a box's vertices), each still Laplace(0, b); 0: independent draws
    noise_base: float = 0.12         # Laplace scale (m) of a vertex at the ego, fully visible
    noise_range_gain: float = 0.04   # scale grows by this fraction per metre of range
    radial_anisotropy: float = 0.5   # extra scale along the viewing ray (range error > bearing error)
    occlusion: bool = True           # ray-cast occlusion from the ego; occluded vertices get noisier
    occlusion_noise_gain: float = 2.0  # scale multiplier is 1 + this at full occlusion
    hidden_side_gain: float = 1.5    # scale multiplier is 1 + this for vehicle corners on sides facing away
    worn_paint: float = 0.15         # share of lane-divider and crossing vertices on worn paint (faint evidence)
    worn_noise_gain: float = 2.0     # scale multiplier is 1 + this on worn paint
    element_noise_spread: float = 0.0  # s.d. of log of a per-element factor on b (mean 1): an agent's or map element's
                                       # return quality (reflectivity, paint), which its geometry does not tell; 0: none
    velocity_noise: float = 0.4      # (1/s) an agent's measured (Doppler-like) velocity has Laplace scale (m/s) this times its centre's b (m)
    # --- stage2 ("hard") split: renderer-like artefacts -------------------------------------------
    stage2_noise_mult: float = 2.0   # all scales multiplied by this in stage2
    artefact_rate: float = 0.3       # per agent: probability of a smeared or duplicated rendering in stage2
    max_phantoms: int = 3            # stage2 scenes get 1..this many phantom objects with no label
    ego_perturbation: float = 0.4    # stage2: std (m) of the ego's lateral start offset (heading scales with it)
    # --- BEV grid and padding (fixed array shapes) ------------------------------------------------
    bev_x: tuple = (-12.0, 36.0)     # longitudinal range (m) of the BEV, ego at 0, x forward
    bev_y: tuple = (-24.0, 24.0)     # lateral range (m), y to the left
    resolution: float = 0.75         # metres per raster pixel
    max_agents: int = 32             # agent slots per scene (padded, with a validity mask)
    max_map_elements: int = 32       # map element slots per scene
    max_lanes: int = 32              # lane centre line slots per scene

    def __post_init__(self):
        validate_fields(self)

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(rows along x, columns along y) of the BEV raster."""
        return (round((self.bev_x[1] - self.bev_x[0]) / self.resolution),
                round((self.bev_y[1] - self.bev_y[0]) / self.resolution))

    def to_dict(self) -> dict:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
                for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, values: dict) -> "WorldConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(f"WorldConfig: unknown field {unknown[0]!r} (known: {', '.join(sorted(known))})")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})

    def cache_key(self, seed: int, split: str, n_scenes: int) -> str:
        blob = json.dumps({"world": self.to_dict(), "seed": seed, "split": split, "n": n_scenes,
                           "format": DATASET_FORMAT}, sort_keys=True)
        return hashlib.sha1(blob.encode()).hexdigest()[:16]


DATASET_FORMAT = 5  # bump when the generator changes what a given config and seed produce


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check(ok: bool, name: str, message: str):
    if not ok:
        raise ConfigError(f"WorldConfig.{name}: {message}")


def validate_fields(cfg: WorldConfig) -> None:
    """Refuse impossible values with a message naming the field."""
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if f.type == "float":
            _check(_is_number(v), f.name, f"expected a number, got {v!r}")
            _check(v == v and abs(v) != float("inf"), f.name, f"must be finite, got {v!r}")
            _check(v >= 0, f.name, f"must be >= 0, got {v!r}")
        elif f.type == "int":
            _check(isinstance(v, int) and not isinstance(v, bool), f.name, f"expected an integer, got {v!r}")
            _check(v >= 0, f.name, f"must be >= 0, got {v!r}")
        elif f.type == "bool":
            _check(isinstance(v, bool), f.name, f"expected True or False, got {v!r}")
        elif f.type == "tuple":
            _check(isinstance(v, tuple) and all(_is_number(x) for x in v), f.name,
                   f"expected a tuple of numbers, got {v!r}")
    _check(len(cfg.layout_mix) == len(LAYOUTS), "layout_mix", f"needs {len(LAYOUTS)} weights {LAYOUTS}, got {len(cfg.layout_mix)}")
    _check(all(w >= 0 for w in cfg.layout_mix) and sum(cfg.layout_mix) > 0, "layout_mix",
           "weights must be >= 0 and not all zero")
    for name in ("event_rate", "lane_change_rate", "worn_paint", "artefact_rate"):
        _check(getattr(cfg, name) <= 1, name, f"is a probability, got {getattr(cfg, name)!r}")
    _check(cfg.noise_correlation <= 1, "noise_correlation", f"is a correlation in [0, 1], got {cfg.noise_correlation!r}")
    _check(cfg.element_noise_spread >= 0, "element_noise_spread", f"is a standard deviation, >= 0, got {cfg.element_noise_spread!r}")
    _check(cfg.noise_base > 0, "noise_base", "must be > 0 (a Laplace scale)")
    _check(cfg.stage2_noise_mult >= 1, "stage2_noise_mult", "must be >= 1 (stage2 is the harder split)")
    _check(cfg.ego_perturbation <= 1.0, "ego_perturbation", "more than 1 m would start the ego outside its lane")
    for name in ("bev_x", "bev_y"):
        lo_hi = getattr(cfg, name)
        _check(len(lo_hi) == 2 and lo_hi[0] < 0 < lo_hi[1], name, f"must be (low < 0 < high), got {lo_hi!r}")
    _check(0.1 <= cfg.resolution <= 4, "resolution", f"must be in [0.1, 4] m per pixel, got {cfg.resolution!r}")
    for name in ("bev_x", "bev_y"):
        span = getattr(cfg, name)[1] - getattr(cfg, name)[0]
        _check(abs(span / cfg.resolution - round(span / cfg.resolution)) < 1e-6, name,
               f"span {span} m is not a whole number of {cfg.resolution} m pixels")
    for name, low in (("max_agents", 1), ("max_map_elements", 1), ("max_lanes", 1)):
        _check(getattr(cfg, name) >= low, name, f"must be >= {low}")
    _check(cfg.vehicle_density <= 10, "vehicle_density", "more than 10 vehicles per 100 m of lane cannot be placed")
