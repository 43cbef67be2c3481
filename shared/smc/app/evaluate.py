"""`smc evaluate search|coverage` (alias `smc bench`): the seeded Monte-Carlo runs of
smc.app.experiments, their tables and figures written to --out (docs/results.md)."""

from __future__ import annotations

import time
from contextlib import contextmanager
from pathlib import Path

from smc import scenario as scenarios
from smc.app import cluster
from smc.app import experiments as ex
from smc.app.errors import UsageError


def search(args) -> int:
    """Every (setting, strategy, team size) cell over seeds 0 .. --seeds - 1, each mission
    flying --duration (default the scenario's T_f): search.csv, summary.md (the table per
    cell, then SMC's median time over lawnmower's), search_cdf.png."""
    strategies = choices(args.strategies, ex.STRATEGIES, "--strategies")
    settings = choices(args.settings, ex.SETTINGS + tuple(ex.FAULTS), "--settings")
    cluster.check_scheduler(args.scheduler, args.workers)
    t_f = args.duration or scenarios.load("search").mission.duration
    jobs = [ex.Job(se, st, n, seed, duration=args.duration) for se in settings
            for n in args.vehicles for st in strategies for seed in range(args.seeds)]
    wall = time.perf_counter()
    with made(args.out):
        rows = ex.run_all(jobs, workers=args.workers, progress=not args.quiet,
                          scheduler=args.scheduler)
    ex.write_csv(args.out / "search.csv", rows)
    cells = ex.summary(rows)
    table = f"Every mission flies T_f = {t_f:g} s.\n\n" + ex.summary_markdown(cells)
    if ratio := ex.ratio_markdown(cells, t_f):
        table += "\n" + ratio
    (args.out / "summary.md").write_text(table)
    ex.cdf_figure(args.out / "search_cdf.png", rows, t_f)
    print(table)
    print(f"{len(jobs)} missions in {time.perf_counter() - wall:.0f} s; wrote "
          f"{args.out}/search.csv, summary.md, search_cdf.png")
    return 0


def coverage(args) -> int:
    """phi(t) of every (scenario, strategy, team size): coverage.md, coverage.png."""
    strategies = choices(args.strategies, ex.STRATEGIES, "--strategies")
    vehicles = [int(v) for v in choices(args.vehicles, [str(i) for i in range(1, 65)],
                                        "--vehicles")]
    cluster.check_scheduler(args.scheduler, args.workers)
    with made(args.out):
        results = ex.run_coverage(vehicles, strategies, args.duration, workers=args.workers,
                                  progress=not args.quiet, scheduler=args.scheduler)
    table = ex.coverage_markdown(results)
    (args.out / "coverage.md").write_text(table)
    ex.coverage_figure(args.out / "coverage.png", results)
    print(table)
    print(f"wrote {args.out}/coverage.md, coverage.png")
    return 0


@contextmanager
def made(out: Path):
    """--out made before the missions run (a folder that cannot be made fails first), and
    removed again if it was new and a UsageError (a cluster that cannot be had) stops them:
    bad input writes nothing."""
    new = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    try:
        yield
    except UsageError:
        if new and not any(out.iterdir()):
            out.rmdir()
        raise


def choices(text: str, allowed, what: str) -> list[str]:
    """The comma-separated items of a flag, each one of `allowed` (else a UsageError)."""
    items = [x.strip() for x in text.split(",") if x.strip()]
    bad = [x for x in items if x not in allowed]
    if bad or not items:
        raise UsageError(f"{what}: {', '.join(bad) or 'none given'}; expected some of "
                         f"{', '.join(allowed)}")
    return items
