"""Datasets of the synthetic world: generation (parallel, deterministic), the cache, the CLI.

    python -m uniuncer_mini.world.dataset --scenes 1000 --seed 0 --split stage1 --out data.npz --plot data.png

Scene i of a dataset is generated from the random stream (seed, split, i), so a dataset does not
depend on how many workers made it, and the first k scenes of a larger dataset are the k scenes
of the smaller one.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import mmap
import multiprocessing
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..allocator import keep_freed_memory
from ..files import atomic_write
from .config import SPLITS, ConfigError, WorldConfig
from .observe import observe
from .scenario import build_scenes

# name: (shape per scene, unit / meaning). A = max_agents, M = max_map_elements, L = max_lanes.
ARRAYS = {
    "raster": ("(14, H, W) uint8", "BEV raster, channels sensor.CHANNELS, 0..255 evidence; rows along x, columns along y"),
    "ego_status": ("(4, 8)", "history t-1.5 s..t: command one-hot (left, straight, right, unknown), vx, vy (m/s), ax, ay (m/s^2), own frame"),
    "ego_past": ("(4, 3)", "ego poses x, y (m), yaw (rad) at t-1.5..t in the current ego frame (last = 0)"),
    "ego_future": ("(6, 3)", "expert poses at t+0.5..t+3 s"),
    "command": ("()", "driving command 0 left, 1 straight, 2 right (nuScenes rule on ego_future)"),
    "agent_box": ("(A, 5)", "x, y, w, l (m), yaw (rad) at t; padding rows are 0"),
    "agent_class": ("(A,)", "0 car, 1 truck, 2 cyclist, 3 pedestrian, 4 obstacle; -1 padding"),
    "agent_velocity": ("(A, 2)", "vx, vy (m/s) at t"),
    "agent_velocity_measured": ("(A, 2)", "vx, vy (m/s) as the velocity sensor measured them (the velocity_x_t0, velocity_y_t0 channels)"),
    "agent_size": ("(A, 2)", "w, l (m)"),
    "agent_track_id": ("(A,)", "id of the agent across the history frames (-1 padding)"),
    "agent_vertices": ("(A, 5, 2)", "true BEV vertices: 4 corners (front-left, front-right, rear-right, rear-left) + centre"),
    "agent_noisy": ("(A, 5, 2)", "vertices as the sensor rendered them at t"),
    "agent_scale": ("(A, 5, 2)", "Laplace scale b (m) per vertex and axis of that rendering"),
    "agent_seen": ("(A, 5)", "vertex on a side facing the ego, or of a body under 2 pixels wide (False: far corner, faint return, larger b)"),
    "agent_occluded": ("(A, 5)", "ray from the ego to the vertex blocked by another agent"),
    "agent_past": ("(A, 4, 3)", "x, y, yaw at t-1.5..t (track history)"),
    "agent_future": ("(A, 6, 3)", "x, y, yaw at t+0.5..t+3 s"),
    "agent_artefact": ("(A,)", "stage2 rendering artefact: 0 none, 1 smeared, 2 duplicated"),
    "phantom_box": ("(8, 5)", "stage2 rendered objects with no label: x, y, w, l, yaw"),
    "phantom_kind": ("(8,)", "0 phantom, 1 duplicate of a real agent, -1 padding"),
    "map_points": ("(M, 20, 2)", "true map element polylines (m), clipped to the BEV"),
    "map_class": ("(M,)", "0 lane divider, 1 road boundary, 2 pedestrian crossing, 3 stop line with a red or yellow light; -1 padding"),
    "map_noisy": ("(M, 20, 2)", "map vertices as rendered"),
    "map_scale": ("(M, 20, 2)", "Laplace scale b (m) per vertex and axis"),
    "map_evidence": ("(M, 20)", "False on worn paint (faint evidence, larger b)"),
    "map_occluded": ("(M, 20)", "ray to the vertex blocked by an agent"),
    "lane_points": ("(L, 20, 2)", "lane centre lines in the direction of travel"),
    "lane_valid": ("(L,)", "lane slot used"),
    "stop_lines": ("(8, 2, 2)", "stop line segments (m)"),
    "light_state": ("(8, 10)", "light of each stop line at t-1.5..t+3 s: 0 green, 1 yellow, 2 red, -1 none"),
    "drivable": ("(8, 128, 2)", "drivable-area polygons (m), near the ego"),
    "drivable_count": ("(8,)", "vertices used in each polygon (0: unused slot)"),
    "layout": ("()", "index into config.LAYOUTS"),
    "event": ("()", "index into scenario.EVENTS"),
}


def generate_scenes(cfg: WorldConfig, seed: int, split: str, indices) -> list[dict]:
    """The samples of scenes `indices`, each from its own random stream (seed, split, index)."""
    rngs = [np.random.default_rng([seed, SPLITS.index(split), i]) for i in indices]
    raws = build_scenes(cfg, rngs, split)  # their traffic simulated together
    return [observe(raw, cfg, rng, split == "stage2") for raw, rng in zip(raws, rngs)]


_TARGET: dict = {}  # the dataset's arrays that _write_chunk fills: generate's, inherited by forked workers


def _write_chunk(args) -> int:
    """Generate scenes `indices` straight into _TARGET's rows (cast to its dtypes, as stack casts)."""
    cfg, seed, split, indices = args
    for i, sample in zip(indices, generate_scenes(cfg, seed, split, indices)):
        for k, v in sample.items():
            _TARGET[k][i] = v
    return len(indices)


def stack(samples: list[dict]) -> dict:
    return {k: np.stack([s[k] for s in samples]).astype(_dtype(samples[0][k])) for k in samples[0]}


def _dtype(x):
    x = np.asarray(x)
    return np.float32 if x.dtype == np.float64 else x.dtype


def _shared_empty(shape: tuple, dtype) -> np.ndarray:
    """An uninitialised array in anonymous shared memory: what a forked worker writes, the parent reads."""
    size = int(np.prod(shape))
    return np.frombuffer(mmap.mmap(-1, max(1, size * np.dtype(dtype).itemsize)), dtype, count=size).reshape(shape)


def generate(cfg: WorldConfig, n_scenes: int, seed: int, split: str = "stage1", workers: int | None = None,
             progress: bool = True) -> dict:
    """Dataset dict of stacked arrays (see ARRAYS) for scenes 0..n_scenes-1."""
    if split not in SPLITS:
        raise ConfigError(f"split must be one of {SPLITS}, got {split!r}")
    if n_scenes < 1:
        raise ConfigError(f"n_scenes must be >= 1, got {n_scenes}")
    workers = workers or min(os.cpu_count() or 1, 2 if n_scenes >= 64 else 1)
    chunk = 50
    jobs = [(cfg, seed, split, range(a, min(n_scenes, a + chunk))) for a in range(0, n_scenes, chunk)]
    # the arrays' shapes and dtypes from one scene made for the purpose; with workers, the arrays lie
    # in shared memory, so each worker writes its scenes in place: no chunk is pickled, sent and
    # copied again (at 10 000 scenes a tenth of the time: 1 GB through the pool's pipes)
    template = generate_scenes(cfg, seed, split, [0])[0]
    empty = np.empty if workers == 1 else _shared_empty
    data = {k: empty((n_scenes,) + np.shape(v), _dtype(v)) for k, v in template.items()}
    bar = tqdm(total=n_scenes, desc=f"world {split}", unit="scene", disable=not progress, mininterval=1.0)
    _TARGET.update(data)
    try:
        with (ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork")) if workers > 1
              else contextlib.nullcontext()) as pool:
            for count in (pool.map if pool else map)(_write_chunk, jobs):
                bar.update(count)
    finally:
        _TARGET.clear()
    bar.close()
    data["scene_index"] = np.arange(n_scenes)
    return data


def save(data: dict, path: Path, meta: dict, compress: bool = True):
    """Write atomically (files.atomic_write)."""
    writer = np.savez_compressed if compress else np.savez
    atomic_write(path, lambda tmp: writer(tmp, meta=np.array(json.dumps(meta)), **data), suffix=".tmp.npz")


def load(path) -> tuple[dict, dict]:
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files if k != "meta"}
        meta = json.loads(str(z["meta"]))
    return data, meta


def cache_dir() -> Path:
    return Path(os.environ.get("UNIUNCER_CACHE", Path(__file__).resolve().parents[2] / ".cache" / "worlds"))


def dataset(cfg: WorldConfig, n_scenes: int, seed: int, split: str = "stage1", progress: bool = True) -> dict:
    """The dataset for (config, seed, split, n), from the cache when it was made before."""
    return cached(cfg, n_scenes, seed, split, lambda: generate(cfg, n_scenes, seed, split, progress=progress))


def cached(cfg: WorldConfig, n_scenes: int, seed: int, kind: str, make) -> dict:
    """make() (a dataset dict of arrays) for (config, seed, kind, n), from the cache when it was made
    before; kind names what make builds (a split, or another benchmark's frames)."""
    path = cache_dir() / f"{kind}_{n_scenes}_s{seed}_{cfg.cache_key(seed, kind, n_scenes)}.npz"
    if path.exists():
        try:
            return load(path)[0]
        except Exception as err:  # truncated, not a zip, missing arrays...: regenerate it
            print(f"warning: the world cache entry {path} is unreadable ({type(err).__name__}); regenerating it",
                  file=sys.stderr)
            path.unlink(missing_ok=True)
    data = make()
    save(data, path, {"world": cfg.to_dict(), "seed": seed, "split": kind, "n_scenes": n_scenes})
    return data


def first_scenes(data: dict, k: int) -> list[dict]:
    return [{name: arr[i] for name, arr in data.items()} for i in range(min(k, len(data["raster"])))]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m uniuncer_mini.world.dataset", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, required=True, help="number of scenes to generate (>= 1)")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the dataset (default 0)")
    parser.add_argument("--split", choices=SPLITS, default="stage1",
                        help="stage1: normal scenes; stage2: hard split with renderer artefacts")
    parser.add_argument("--out", type=Path, required=True, help="output .npz file (written atomically)")
    parser.add_argument("--plot", type=Path, help="also write a PNG of the first 8 scenes")
    parser.add_argument("--workers", type=int, default=None, help="parallel processes (default: cores, at most 2)")
    parser.add_argument("--config", type=Path, help="JSON file with WorldConfig fields to override")
    parser.add_argument("--no-compress", action="store_true", help="store uncompressed (faster, larger)")
    args = parser.parse_args(argv)
    if args.scenes < 1:
        parser.error(f"--scenes must be >= 1, got {args.scenes}")
    if args.workers is not None and args.workers < 1:
        parser.error(f"--workers must be >= 1, got {args.workers}")
    if args.out.suffix != ".npz":
        parser.error(f"--out must end in .npz, got {args.out}")
    for flag, path in (("--out", args.out), ("--plot", args.plot)):
        if path is not None and (path.is_dir() or not path.resolve().parent.is_dir()):
            parser.error(f"{flag} {path}: " + ("is a folder" if path.is_dir() else "its folder does not exist"))
    if args.plot is not None and args.plot.suffix != ".png":
        parser.error(f"--plot must end in .png, got {args.plot}")
    try:
        cfg = WorldConfig.from_dict(json.loads(args.config.read_text())) if args.config else WorldConfig()
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, TypeError, AttributeError) as err:
        parser.error(f"--config {args.config}: {err}")
    except ConfigError as err:
        parser.error(str(err))
    keep_freed_memory()  # the workers are forked from here and inherit it (allocator.py)
    data = generate(cfg, args.scenes, args.seed, args.split, workers=args.workers)
    save(data, args.out, {"world": cfg.to_dict(), "seed": args.seed, "split": args.split, "n_scenes": args.scenes},
         compress=not args.no_compress)
    print(f"wrote {args.scenes} {args.split} scenes to {args.out} ({args.out.stat().st_size / 1e6:.1f} MB)")
    if args.plot:
        from .plotting import overview
        overview(first_scenes(data, 8), cfg, args.plot)
        print(f"wrote {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
