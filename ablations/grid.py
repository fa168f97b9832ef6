"""Grid files: `ablations/grids/<name>.toml`, rows in the paper's order.

A grid has a `title`, optionally the `paper` table it mirrors (a csv in results/paper/), the
`benchmark` every row is scored on (RunConfig.benchmark, default "open_loop"), optionally
`[defaults]`, RunConfig fields every row starts from (a row's own value wins), and
`[[rows]]`, each with a `name` (the run folder's prefix), a `label`, optionally the `paper_row` it
stands for, `context = true` for reference rows, optionally `versus = "<row name>"` (the tables
add this row's change against that one), and the RunConfig fields it sets. The first non-context
row is the baseline that the others are compared with. A malformed grid is refused
with a message naming the file, the row and the key.
"""
from __future__ import annotations

import dataclasses
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

from uniuncer_mini.experiment.runconfig import BENCHMARKS, RunConfig
from uniuncer_mini.world.config import ConfigError

GRIDS = Path(__file__).resolve().parent / "grids"
ROW_KEYS = {"name", "label", "paper_row", "context", "versus"}
SWEEP_FIELDS = {"seed", "preset", "out", "threads"}  # set by the runner, not by a row
GRID_KEYS = {"title", "paper", "benchmark", "defaults", "rows"}


class GridError(ConfigError):
    """A grid file that cannot be used; the message names the file, row and key."""


@dataclass(frozen=True)
class Row:
    name: str
    label: str
    config: dict                # RunConfig fields the row sets
    paper_row: str | None = None
    context: bool = False       # a reference row, not part of the ablation
    versus: str | None = None   # another row this one is compared with (tables: pairs)


@dataclass(frozen=True)
class Grid:
    name: str
    path: Path
    title: str
    rows: tuple
    paper: str | None = None

    @property
    def baseline(self) -> Row:
        return next(r for r in self.rows if not r.context)

    def to_dict(self) -> dict:
        return {"name": self.name, "title": self.title, "paper": self.paper,
                "rows": [dataclasses.asdict(r) for r in self.rows]}


def available() -> list[str]:
    return sorted(p.stem for p in GRIDS.glob("*.toml"))


def grid_path(name_or_path: str) -> Path:
    path = Path(name_or_path)
    if path.suffix == ".toml":
        if not path.exists():
            raise GridError(f"grid file {path} does not exist")
        return path
    path = GRIDS / f"{name_or_path}.toml"
    if not path.exists():
        raise GridError(f"unknown grid {name_or_path!r}; grids: {', '.join(available())} (or a path to a .toml file)")
    return path


def load_grid(name_or_path: str) -> Grid:
    path = grid_path(name_or_path)
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise GridError(f"{path}: not valid TOML: {err}") from None
    unknown = sorted(set(raw) - GRID_KEYS)
    if unknown:
        raise GridError(f"{path}: unknown key {unknown[0]!r} (a grid has {sorted(GRID_KEYS)})")
    if not isinstance(raw.get("title"), str):
        raise GridError(f"{path}: needs a title = \"...\"")
    rows = raw.get("rows")
    if not isinstance(rows, list) or not rows:
        raise GridError(f"{path}: needs at least one [[rows]] table")
    fields = {f.name for f in dataclasses.fields(RunConfig)} - SWEEP_FIELDS
    benchmark = {"benchmark": raw["benchmark"]} if "benchmark" in raw else {}
    if benchmark and raw["benchmark"] not in BENCHMARKS:
        raise GridError(f"{path}: key 'benchmark' must be one of {BENCHMARKS}, got {raw['benchmark']!r}")
    defaults = raw.get("defaults", {})
    if not isinstance(defaults, dict):
        raise GridError(f"{path}: key 'defaults' must be a table of RunConfig fields ([defaults])")
    for key in sorted(defaults):
        if key in SWEEP_FIELDS | {"benchmark"}:
            raise GridError(f"{path}: [defaults]: key {key!r} is not a row's to set (the runner's, or the grid's own)")
        if key not in fields:
            raise GridError(f"{path}: [defaults]: unknown key {key!r} (it holds RunConfig fields)")
    parsed, names = [], set()
    for i, row in enumerate(rows, 1):
        where = f"{path}: row {i}" + (f" ({row.get('name')!r})" if isinstance(row.get("name"), str) else "")
        name = row.get("name")
        if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_+\-]+", name):
            raise GridError(f"{where}: key 'name' must be a string of letters, digits, _ + - (it names run folders)")
        if name in names:
            raise GridError(f"{where}: key 'name' repeats {name!r}")
        names.add(name)
        for key in sorted(set(row) - ROW_KEYS):
            if key in SWEEP_FIELDS:
                raise GridError(f"{where}: key {key!r} is set by the runner (--seeds, --preset, --out), not by a row")
            if key not in fields:
                raise GridError(f"{where}: unknown key {key!r} (a row has {sorted(ROW_KEYS)} and RunConfig fields)")
        if "benchmark" in row:
            raise GridError(f"{where}: key 'benchmark' is the grid's (one for every row), not a row's")
        config = defaults | {k: v for k, v in row.items() if k not in ROW_KEYS} | benchmark
        try:
            RunConfig.from_dict(config)
        except ConfigError as err:
            raise GridError(f"{where}: {err}") from None
        for key, kind in (("label", str), ("paper_row", str), ("context", bool), ("versus", str)):
            if key in row and not isinstance(row[key], kind):
                raise GridError(f"{where}: key {key!r} must be a {kind.__name__}, got {row[key]!r}")
        parsed.append(Row(name, row.get("label", name), config, row.get("paper_row"), row.get("context", False),
                          row.get("versus")))
    for r in parsed:
        if r.versus is not None and r.versus not in names:
            raise GridError(f"{path}: row {r.name!r}: key 'versus' names no row of this grid ({r.versus!r})")
    if all(r.context for r in parsed):
        raise GridError(f"{path}: every row is a context row; the first non-context row is the baseline")
    paper = raw.get("paper")
    if paper is not None and not isinstance(paper, str):
        raise GridError(f"{path}: key 'paper' must name a csv in results/paper/")
    return Grid(path.stem, path, raw["title"], tuple(parsed), paper)
