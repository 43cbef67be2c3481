"""`smc evaluate search|coverage` (alias `smc bench`): the seeded Monte-Carlo runs of
smc.app.experiments, their tables and figures written to --out (docs/results.md)."""

from __future__ import annotations

import time

from smc.app import experiments as ex
from smc.app.errors import UsageError


def search(args) -> int:
    """Every (setting, strategy, team size) cell over seeds 0 .. --seeds - 1: search.csv,
    summary.md (the table per cell, then SMC's median time over lawnmower's), search_cdf.png."""
    strategies = choices(args.strategies, ex.STRATEGIES, "--strategies")
    settings = choices(args.settings, ex.SETTINGS + tuple(ex.FAULTS), "--settings")
    jobs = [ex.Job(se, st, n, seed) for se in settings for n in args.vehicles
            for st in strategies for seed in range(args.seeds)]
    args.out.mkdir(parents=True, exist_ok=True)
    wall = time.perf_counter()
    rows = ex.run_all(jobs, workers=args.workers, progress=not args.quiet)
    ex.write_csv(args.out / "search.csv", rows)
    cells = ex.summary(rows)
    table = ex.summary_markdown(cells)
    if ratio := ex.ratio_markdown(cells):
        table += "\n" + ratio
    (args.out / "summary.md").write_text(table)
    ex.cdf_figure(args.out / "search_cdf.png", rows)
    print(table)
    print(f"{len(jobs)} missions in {time.perf_counter() - wall:.0f} s; wrote "
          f"{args.out}/search.csv, summary.md, search_cdf.png")
    return 0


def coverage(args) -> int:
    """phi(t) of every (scenario, strategy, team size): coverage.md, coverage.png."""
    strategies = choices(args.strategies, ex.STRATEGIES, "--strategies")
    vehicles = [int(v) for v in choices(args.vehicles, [str(i) for i in range(1, 65)],
                                        "--vehicles")]
    args.out.mkdir(parents=True, exist_ok=True)
    results = ex.run_coverage(vehicles, strategies, args.duration, workers=args.workers,
                              progress=not args.quiet)
    table = ex.coverage_markdown(results)
    (args.out / "coverage.md").write_text(table)
    ex.coverage_figure(args.out / "coverage.png", results)
    print(table)
    print(f"wrote {args.out}/coverage.md, coverage.png")
    return 0


def choices(text: str, allowed, what: str) -> list[str]:
    """The comma-separated items of a flag, each one of `allowed` (else a UsageError)."""
    items = [x.strip() for x in text.split(",") if x.strip()]
    bad = [x for x in items if x not in allowed]
    if bad or not items:
        raise UsageError(f"{what}: {', '.join(bad) or 'none given'}; expected some of "
                         f"{', '.join(allowed)}")
    return items
