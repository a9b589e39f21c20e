"""Parsers of the strings given on the command line (lists, id ranges, horizons, delays, shards, episodes).

Suite specs need the benchmark registry: libero.suites.parse_suites reads them.

Each turns a spec into values or raises a one-line UserError that quotes the spec and an example.
"""

from __future__ import annotations

import re

from .errors import UserError, param


def csv_list(value: str | None, cast=str) -> list | None:
    """'a,b,c' -> [a, b, c]; None stays None (no filter)."""
    if value is None:
        return None
    try:
        items = [cast(v.strip()) for v in value.split(",") if v.strip()]
    except ValueError:
        raise UserError(f"malformed list {value!r}") from None
    if not items:
        raise UserError(f"empty list {value!r}")
    return items


def parse_ids(spec: str | None, what: str) -> list[int] | None:
    """'0-9', '0,3,5-7' -> sorted unique ids; None or 'all' -> None (everything). `what` names them in errors."""
    if spec is None or spec.strip() == "all":
        return None
    ids: set[int] = set()
    try:
        for part in (p.strip() for p in spec.split(",")):
            lo, sep, hi = part.partition("-")
            first, last = int(lo), int(hi) if sep else int(lo)
            if first < 0 or last < first:
                raise ValueError
            ids.update(range(first, last + 1))
    except ValueError:
        raise UserError(f"malformed {what} list {spec!r} (expected e.g. 0-9 or 0,3,5-7)") from None
    return sorted(ids)


def parse_horizons(spec: str) -> list[int]:
    """'1,25,50' -> [1, 25, 50]; a horizon given twice is an error."""
    try:
        horizons = [int(h) for h in spec.split(",")]
    except ValueError:
        raise UserError(f"malformed horizons {spec!r} (expected e.g. 1,25,50)") from None
    if len(set(horizons)) != len(horizons):
        raise UserError(f"repeated horizon in {spec!r}")
    return horizons


def parse_delays(spec: str) -> list[int]:
    """'0,2,4,8' -> [0, 2, 4, 8]: inference delays in control steps, each >= 0, none given twice."""
    try:
        delays = [int(d) for d in spec.split(",")]
    except ValueError:
        raise UserError(f"malformed delays {spec!r} (expected control steps, e.g. 0,2,4,8)") from None
    if min(delays) < 0 or len(set(delays)) != len(delays):
        raise UserError(f"delays {spec!r} must be steps >= 0, each once (e.g. 0,2,4,8)")
    return delays


def parse_shard(spec: str | None, index: int | None = None, count: int | None = None) -> tuple[int, int]:
    """The part of the grid to run as (I, N), I counting from 1: from 'I/N' (1 <= I <= N), or from a
    0-based `index` of `count` parts (a job array's task id: SLURM's --array=0-15 with count 16);
    neither -> (1, 1)."""
    if index is not None or count is not None:
        if spec is not None:
            raise UserError(f"give {param('shard')} I/N or {param('shard_index')} with {param('shards')}, not both")
        if index is None or count is None:
            raise UserError(f"{param('shard_index')} and {param('shards')} go together")
        if not 0 <= index < count:
            raise UserError(f"shard index {index} of {count}: need 0 <= index < {param('shards')}")
        return index + 1, count
    if spec is None:
        return 1, 1
    try:
        index, count = (int(x) for x in spec.split("/"))
    except ValueError:
        raise UserError(f"malformed shard {spec!r} (expected I/N, e.g. 2/4)") from None
    if not 1 <= index <= count:
        raise UserError(f"shard {spec!r}: need 1 <= I <= N (or {param('shard_index')} from 0)")
    return index, count


def parse_episodes(spec: str | None, total: int) -> list[int]:
    """Episode indices from "all" / None, "40-49", "3,7,10-12" or "last:10" (of `total` episodes)."""
    if spec is None or spec.strip() == "all":
        return list(range(total))
    spec = spec.strip()
    m = re.fullmatch(r"last:(\d+)", spec)
    if m:
        n = int(m.group(1))
        if not 0 < n <= total:
            raise UserError(f"episodes {spec}: the dataset has {total} episodes")
        return list(range(total - n, total))
    chosen: set[int] = set()
    for part in spec.split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if not m:
            raise UserError(f"malformed episodes {spec!r} (e.g. 40-49, 3,7,10-12 or last:10)")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        if lo > hi or hi >= total:
            raise UserError(f"episodes {spec}: range {part.strip()} is not within 0-{total - 1}")
        chosen.update(range(lo, hi + 1))
    return sorted(chosen)
