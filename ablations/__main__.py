"""The ablation workbench's command line.

    python -m ablations run GRID --preset P --seeds 0 1 2 --workers N --out results/NAME
    python -m ablations run GRID ... --scheduler tcp://HOST:8786   (on a Dask cluster instead)
    python -m ablations tables results/NAME
    python -m ablations compare results/A results/B      (or: compare results/A paper)
    python -m ablations pair results/A ROW_A ROW_B [--of-b results/B]   (one row against another)
    python -m ablations hard-split results/NAME          (score runs made before the hard split on it)
    python -m ablations grids                            (list the grids)

Bad arguments (unknown grid, preset or flag, a malformed grid file) give one message and exit
code 2 before anything is written; a sweep with failed runs exits 1 after the others finished.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import sys
from pathlib import Path

from uniuncer_mini.experiment.runconfig import PRESETS
from uniuncer_mini.world.config import ConfigError

from . import cluster
from .grid import available, load_grid
from .runner import SweepLocked, plan_runs, run_sweep, runs_without_hard_split, score_hard_splits


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m ablations", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a grid (resumable) and compile its tables")
    r.add_argument("grid", help=f"a grid name ({', '.join(available())}) or a path to a .toml grid file")
    r.add_argument("--preset", choices=sorted(PRESETS), default="quick")
    r.add_argument("--seeds", type=int, nargs="+", default=[0], help="seeds, e.g. --seeds 0 1 2")
    r.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help="parallel runs on this machine (default: one per core)")
    r.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on the Dask cluster of this scheduler (e.g. tcp://10.0.0.5:8786) instead of local workers; "
                        "the workers must share the results folder and the world cache")
    r.add_argument("--out", type=Path, help="sweep folder (default results/<grid>_<preset>)")
    t = sub.add_parser("tables", help="compile the tables of a sweep folder")
    t.add_argument("sweep", type=Path)
    c = sub.add_parser("compare", help="compare two sweeps, or a sweep with the paper")
    c.add_argument("a", type=Path)
    c.add_argument("b", help="a second sweep folder, or 'paper'")
    c.add_argument("--out", type=Path, help="where to write the comparison (default: A/tables/)")
    pr = sub.add_parser("pair", help="one row against another (of this sweep or of --of-b), paired over test scenes")
    pr.add_argument("sweep", type=Path)
    pr.add_argument("row_a")
    pr.add_argument("row_b")
    pr.add_argument("--of-b", type=Path, help="the sweep of row_b, made on the same test scenes (default: the same sweep)")
    h = sub.add_parser("hard-split", help="score the finished runs of a sweep on the hard split where they were "
                                          "not (made before it existed), then compile its tables")
    h.add_argument("sweep", type=Path)
    sub.add_parser("grids", help="list the grids")
    return p


def _hard_split(args, parser) -> int:
    if not (args.sweep / "sweep.json").is_file():
        parser.error(f"{args.sweep}: not a sweep folder (no sweep.json)")
    try:
        folders = runs_without_hard_split(args.sweep)
    except ConfigError as err:
        parser.error(str(err))
    try:
        score_hard_splits(args.sweep, folders)
    except SweepLocked as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    from uniuncer_mini.evaluation.tables import compile_tables
    written = compile_tables(args.sweep)
    print(f"{len(folders)} run(s) scored on the hard split")
    if "tab4_hard" in written:
        print(written["tab4_hard"]["markdown"])
    return 0


def _run(args, parser) -> int:
    if args.workers < 1:
        parser.error(f"--workers must be >= 1, got {args.workers}")
    if len(set(args.seeds)) != len(args.seeds) or min(args.seeds) < 0:
        parser.error(f"--seeds must be distinct non-negative integers, got {args.seeds}")
    try:
        grid = load_grid(args.grid)
        out = args.out or Path("results") / f"{grid.name}_{args.preset}"
        runs = plan_runs(grid, args.preset, args.seeds, out)
    except (ConfigError, OSError, UnicodeDecodeError) as err:
        parser.error(str(err))
    if out.exists() and not out.is_dir():
        parser.error(f"--out {out}: exists and is not a folder")
    try:
        with contextlib.ExitStack() as stack:
            client = stack.enter_context(cluster.connect(args.scheduler)) if args.scheduler else None
            failures = run_sweep(grid, runs, out, min(args.workers, len(runs)),
                                 {"preset": args.preset, "seeds": args.seeds}, client)
    except (cluster.SchedulerUnreachable, cluster.WorkerSetupError) as err:
        parser.error(str(err))
    except SweepLocked as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    from uniuncer_mini.evaluation.tables import compile_tables
    try:
        written = compile_tables(out)
        main_table = ("navhard" if "navhard" in written else
                      "tab1" if (grid.paper or "").startswith("tab1") else "tab4")
        print(written[main_table]["markdown"])
        for extra in (main_table + "_hard", "ladder", "pairs"):
            if extra in written:
                print(written[extra]["markdown"])
        print(f"tables in {out / 'tables'}")
    except Exception as err:  # the runs are safe on disk; say why the tables are missing
        print(f"error: could not compile the tables of {out}: {type(err).__name__}: {err}", file=sys.stderr)
        _report(failures)
        return 1
    _report(failures)
    return 1 if failures else 0


def _report(failures: list[dict]):
    """The failed runs, last, so the cause is what the user reads at the end."""
    if failures:
        print(f"\n{len(failures)} run(s) failed:", file=sys.stderr)
        for f in failures:
            print(f"  {f['run_id']}: {f['error']}\n    notebook: {f['notebook']}", file=sys.stderr)
        print(f"error: {len(failures)} run(s) failed; the first: {failures[0]['run_id']}: {failures[0]['error']}",
              file=sys.stderr)


def main(argv=None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command == "grids":
        for name in available():
            try:
                g = load_grid(name)
            except ConfigError as err:
                parser.error(str(err))
            print(f"{name:20s} {len(g.rows)} rows  {g.title}")
        return 0
    if args.command == "run":
        return _run(args, parser)
    if args.command == "hard-split":
        return _hard_split(args, parser)
    from uniuncer_mini.evaluation.tables import TableError, compare, compile_tables
    if args.command == "pair":
        from uniuncer_mini.evaluation.pair import pair_rows
        try:
            table = pair_rows(args.sweep, args.row_a, args.row_b, args.of_b)
        except TableError as err:
            parser.error(str(err))
        print(f"A = {args.row_a} ({args.sweep}), B = {args.row_b} ({args.of_b or args.sweep})\n")
        print(table.to_markdown(index=False, floatfmt=".3f"))
        return 0
    if getattr(args, "out", None) is not None and args.out.exists() and not args.out.is_dir():
        parser.error(f"--out {args.out}: exists and is not a folder")
    try:
        if args.command == "tables":
            written = compile_tables(args.sweep)
            for name, files in written.items():
                print(f"## {name}\n{files['markdown']}\n")
        else:
            print(compare(args.a, args.b, args.out))
    except TableError as err:
        parser.error(str(err))
    return 0


if __name__ == "__main__":
    sys.exit(main())
