"""`make bench`'s start-up lines (issue 17): `smc --help`, and `smc sim`'s start-up (from
the process's start to the simulation loop's, as `smc sim --timings` says it), loop and
outputs, with its figures and with `--no-figures`. Each a median of several runs, the runs
of the two interleaved: the machine is shared, and its load moves."""

from __future__ import annotations

import re
import statistics
import subprocess
import sys
import time
from pathlib import Path
from tempfile import TemporaryDirectory

HELP_GOAL, START_GOAL = 0.3, 1.0  # seconds: `smc --help`, `smc sim` to its loop (issue 17)
SIM = ["sim", "bimodal", "--vehicles", "4", "--duration", "300", "--quiet", "--timings"]
TIMINGS = re.compile(r"smc: timings: start-up ([\d.]+|\?) s .*, loop ([\d.]+) s, "
                     r"(?:files and figures|files) ([\d.]+) s")


def report(runs: int = 7, sim_runs: int = 5) -> None:
    """Print the start-up section of `make bench`."""
    r = startup(runs, sim_runs)
    print(f"== start-up (medians: --help of {runs} runs, sim of {sim_runs} each) ==")
    print(f"smc --help: {r['help']:.3f} s wall; goal <= {HELP_GOAL:g} s: "
          f"{'met' if r['help'] <= HELP_GOAL else 'not met'}")
    f, nf = r["figures"], r["no-figures"]
    print(f"smc {' '.join(SIM[:6])}: start-up (process start to the loop) "
          f"{f['start-up']:.2f} s, goal <= {START_GOAL:g} s: "
          f"{'met' if f['start-up'] <= START_GOAL else 'not met'}; loop {f['loop']:.2f} s; "
          f"files and figures {f['outputs']:.2f} s, {f['wall']:.2f} s wall; with "
          f"--no-figures: start-up {nf['start-up']:.2f} s, files {nf['outputs']:.2f} s, "
          f"{nf['wall']:.2f} s wall")


def startup(runs: int = 7, sim_runs: int = 5) -> dict:
    """Medians [s]: `help` (the wall time of `smc --help`); for `smc sim` with its figures
    (`figures`) and without (`no-figures`): start-up, loop, outputs and wall."""
    smc = _smc()
    helps = [_wall(smc + ["--help"])[0] for _ in range(runs)]
    sims: dict[str, list[dict]] = {"figures": [], "no-figures": []}
    with TemporaryDirectory() as d:
        for _ in range(sim_runs):
            for how, extra in (("figures", []), ("no-figures", ["--no-figures"])):
                wall, err = _wall(smc + SIM + extra + ["--out", f"{d}/{how}", "--force"])
                m = TIMINGS.search(err)
                if m is None:
                    raise RuntimeError(f"smc sim --timings said no timings:\n{err}")
                start = float("nan") if m[1] == "?" else float(m[1])
                sims[how].append({"start-up": start, "loop": float(m[2]),
                                  "outputs": float(m[3]), "wall": wall})
    med = {how: {k: statistics.median(r[k] for r in rows) for k in rows[0]}
           for how, rows in sims.items()}
    return {"help": statistics.median(helps), **med}


def _smc() -> list[str]:
    """The `smc` command as people run it: the console script beside this interpreter."""
    script = Path(sys.executable).with_name("smc")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "smc.app.cli"]


def _wall(cmd: list[str]) -> tuple[float, str]:
    """Wall time of a command, and its stderr; a failure is an error naming it."""
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, stdin=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}: exit {p.returncode}\n{p.stderr}")
    return wall, p.stderr


if __name__ == "__main__":
    report(*(int(a) for a in sys.argv[1:3]))
