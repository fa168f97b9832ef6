"""Fingerprint of what the world generator makes: a hash of every array of the first scenes of each split.

    python benchmarks/world_hashes.py                 # compare with benchmarks/world_hashes.json
    python benchmarks/world_hashes.py --write FILE    # record the fingerprint of the code as it is

A change meant to make the world faster must leave it bit for bit the same: run this before and
after (exit 1 and the differing arrays when it changed). A change meant to change the world bumps
config.DATASET_FORMAT and records a new fingerprint. The hashes were recorded with the numpy of
environment.txt on an x86-64 CPU; another numpy or CPU may round a transcendental differently.
"""
import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

from uniuncer_mini.world.config import DATASET_FORMAT, SPLITS, WorldConfig
from uniuncer_mini.world.dataset import generate

REFERENCE = Path(__file__).with_name("world_hashes.json")


def fingerprint(scenes: int, seed: int) -> dict:
    """{"split/array": hash of its bytes, dtype and shape} over scenes 0..scenes-1 of every split."""
    out = {}
    for split in SPLITS:
        data = generate(WorldConfig(), scenes, seed, split, workers=1, progress=False)
        for name in sorted(data):
            a = np.ascontiguousarray(data[name])
            out[f"{split}/{name}"] = hashlib.sha1(a.tobytes() + f"{a.dtype}{a.shape}".encode()).hexdigest()[:16]
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=300, help="scenes per split (default 300)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--write", type=Path, help="write the fingerprint here instead of comparing")
    args = parser.parse_args()
    if args.scenes < 1:
        parser.error(f"--scenes must be >= 1, got {args.scenes}")
    meta = {"scenes": args.scenes, "seed": args.seed, "dataset_format": DATASET_FORMAT}
    if args.write is None:
        if not REFERENCE.exists():
            parser.error(f"no reference fingerprint at {REFERENCE}; record one with --write")
        reference = json.loads(REFERENCE.read_text())
        if reference["meta"] != meta:
            parser.error(f"the reference was recorded for {reference['meta']}, not {meta}")
    hashes = fingerprint(args.scenes, args.seed)
    if args.write is not None:
        args.write.write_text(json.dumps({"meta": meta, "hashes": hashes}, indent=1) + "\n")
        print(f"wrote the fingerprint of {len(hashes)} arrays to {args.write}")
        return 0
    changed = sorted(k for k in set(hashes) | set(reference["hashes"]) if hashes.get(k) != reference["hashes"].get(k))
    print(json.dumps({"identical": not changed, "arrays": len(hashes), "changed": changed, **meta}, indent=1))
    return 1 if changed else 0


if __name__ == "__main__":
    sys.exit(main())
