"""Sweeps on a Dask cluster (smc.app.cluster, `smc evaluate --scheduler`): a scheduler and
two workers as their own processes on loopback give the same CSV as the local pool, row
for row; a scheduler that does not answer, or a worker of another version, is one line."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from importlib.metadata import PackageNotFoundError, version

import pytest

from smc.app import cli, cluster
from smc.app.errors import UsageError

SWEEP = ["evaluate", "search", "--seeds", "2", "--settings", "nominal", "--strategies",
         "smc,lawnmower", "--vehicles", "1"]


@pytest.fixture
def dask_cluster(tmp_path):
    """tcp://127.0.0.1:PORT of a scheduler with two one-thread workers, each its own process
    group, all ended however the test ends."""
    from distributed import Client

    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = []

    def spawn(name: str, *argv: str) -> None:
        with open(tmp_path / f"{name}.log", "wb") as log:
            procs.append(subprocess.Popen([sys.executable, "-m", "dask", *argv], stdout=log,
                                          stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                          start_new_session=True))

    try:
        spawn("scheduler", "scheduler", "--host", "127.0.0.1", "--port", str(port),
              "--no-dashboard")
        for i in range(2):
            spawn(f"worker-{i}", "worker", address, "--nthreads", "1", "--nworkers", "1",
                  "--no-dashboard", "--name", f"w{i}")
        with Client(address, timeout=60, set_as_default=False) as client:
            client.wait_for_workers(2, timeout=90)
        yield address
    finally:
        for p in procs:
            _signal_group(p, signal.SIGTERM)
        deadline = time.monotonic() + 10
        for p in procs:
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                _signal_group(p, signal.SIGKILL)
                p.wait()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_sweep_on_two_workers_writes_the_pools_csv_row_for_row(dask_cluster, tmp_path):
    remote = smc(*SWEEP, "--scheduler", dask_cluster, "--out", str(tmp_path / "a"))
    assert remote.returncode == 0, remote.stderr
    pool = smc(*SWEEP, "--scheduler", "pool", "--workers", "2", "--quiet",
               "--out", str(tmp_path / "b"))
    assert pool.returncode == 0, pool.stderr
    a, b = ((tmp_path / d / "search.csv").read_bytes() for d in "ab")
    assert a == b and len(a.splitlines()) == 1 + 4
    # both workers ran missions (from where each result lay; not a column of the CSV)
    (line,) = re.findall(r"missions per worker: (.*)", remote.stderr)
    ran = dict(w.rsplit(" ", 1) for w in line.split(", "))
    assert len(ran) == 2 and sum(int(n) for n in ran.values()) == 4, line


@pytest.mark.timeout(120)
def test_a_scheduler_that_does_not_answer_is_one_line_and_exit_2(tmp_path):
    address = f"tcp://127.0.0.1:{_free_port()}"  # nothing listens there
    t0 = time.monotonic()
    p = smc(*SWEEP, "--scheduler", address, "--out", str(tmp_path / "o"))
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip() == (f"smc: error: --scheduler {address}: no Dask scheduler "
                                f"answered within {cluster.TIMEOUT:.0f} s")
    assert time.monotonic() - t0 < cluster.TIMEOUT + 30
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("flags, words", [
    (["--scheduler", "somehost"], "--scheduler 'somehost': expected local, pool or "
                                  "tcp://HOST:PORT (missing port"),
    (["--scheduler", "http://127.0.0.1:8786"], "unknown address scheme 'http'"),
    (["--scheduler", "tcp://127.0.0.1:8786", "--workers", "2"],
     "--workers 2: only with --scheduler local or pool"),
])
def test_bad_scheduler_flags_are_one_line(tmp_path, capsys, flags, words):
    for what in ("search", "coverage"):
        assert cli.main(["bench", what, *flags, "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0], err
    assert not (tmp_path / "o").exists()


def test_a_worker_of_another_version_is_refused():
    ours = version("smc-search")

    class Client:  # what _check_workers asks of a distributed.Client
        def wait_for_workers(self, n, timeout):
            pass

        def run(self, fn, *args, on_error):
            return {"tcp://127.0.0.1:1": ours, "tcp://127.0.0.2:1": "0.0.1",
                    "tcp://127.0.0.3:1": PackageNotFoundError("smc-search")}

    with pytest.raises(UsageError) as e:
        cluster._check_workers(Client(), "tcp://h:8786")
    assert str(e.value) == (f"--scheduler tcp://h:8786: worker tcp://127.0.0.2:1 has "
                            f"smc-search 0.0.1 (2 of 3 workers differ); this is smc-search "
                            f"{ours}: install smc-search=={ours} on every worker")


def smc(*args):
    return subprocess.run([sys.executable, "-m", "smc.app.cli", *args], capture_output=True,
                          text=True, timeout=240, stdin=subprocess.DEVNULL)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _signal_group(p: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(p.pid, sig)
    except ProcessLookupError:
        pass
