"""The `smc` command.

    smc sim SCENARIO [--vehicles N] [--duration S] [--seed N] [--model M] --out DIR [--ideal]
    smc run SCENARIO [--vehicles N] [--speed X] [--duration S] [--seed N] --out DIR [--secure]
    smc sim|run ... --live [PORT]     (the mission live in Foxglove; sim paced to --speed)
    smc sim|run ... --no-figures      (the data files only: no PNG figures, for sweeps)
    smc run ... --hosts [--cut VEHICLE:T:S]   (hosts in network namespaces, a datalink cut)
    smc run ... --per-host K          (K vehicles per vehicle-sim and atr-sensor process)
    smc export LOG.mcap|DIR [MORE.mcap ...] --out DIR [--animate] [--no-figures]
                                      (hosts' logs merged)
    smc start --scenario FILE --zenoh CONFIG --mission NAME [--speed X] [--duration S]
    smc stop --zenoh CONFIG --mission NAME [--timeout S]
    smc service NAME --scenario FILE --zenoh CONFIG [--id N|A-B|A,B,C] [--mission NAME]
                     [--log PATH] [--state DIR]   (several ids: one fleet host of them)
    smc evaluate search|coverage [--vehicles 1,2,4] [...] --out DIR   (seeded Monte-Carlo,
                 docs/results.md; `smc bench` is the same command)
    smc topic list --zenoh CONFIG [--mission NAME] [--seconds S]
    smc topic echo|hz KEY --zenoh CONFIG [--mission NAME] [--seconds S] [...]
    smc check SCENARIO          (the scenario resolved, every default explicit, as TOML)
    smc scenarios
    smc --version
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from smc.app import errors
from smc.app.arg_types import cut as _cut
from smc.app.arg_types import folder as _folder
from smc.app.arg_types import mission as _mission
from smc.app.arg_types import positive_float as _positive_float
from smc.app.arg_types import positive_int as _positive_int
from smc.app.arg_types import seed as _seed
from smc.app.arg_types import speed as _speed
from smc.app.arg_types import tcp_port as _tcp_port
from smc.app.arg_types import team_sizes as _team_sizes
from smc.app.errors import UsageError

# What a command needs (numpy, the scenario, the services, matplotlib) is imported when it
# is parsed or runs, never here: `smc --help` is Python's start-up and argparse.


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return args.func(args)
    except _input_errors() as e:
        print(f"smc: error: {e}", file=sys.stderr)
        return errors.USAGE
    except KeyboardInterrupt:
        print("smc: interrupted", file=sys.stderr)
        return 130


def _input_errors() -> tuple[type[Exception], ...]:
    """Bad input, said in one line: a UsageError, or a ScenarioError (evaluated once
    something was raised; smc.scenario is imported by then if it raised one)."""
    found = sys.modules.get("smc.scenario")
    return (UsageError,) if found is None else (UsageError, found.ScenarioError)


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (the usage is one --help away), and a command's
    arguments added only when that command is parsed (`fill`), so that what they need is
    imported only then."""

    def __init__(self, *args, fill=None, **kwargs):
        super().__init__(*args, **kwargs)
        self._fill = fill

    def parse_known_args(self, args=None, namespace=None):
        if self._fill is not None:
            fill, self._fill = self._fill, None
            fill(self)
        return super().parse_known_args(args, namespace)

    def error(self, message: str):
        self.exit(errors.USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="smc", description="SMC coverage and search for UAV teams",
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--version", action=_Version)
    sub = p.add_subparsers(dest="command", required=True)

    sub.add_parser("sim", help="the services in one process on a simulated network",
                   fill=_sim_args)
    sub.add_parser("run", help="every service as its own process over Zenoh", fill=_run_args)

    e = sub.add_parser("export", help="the CSV files and figures of an MCAP mission log")
    e.add_argument("log", type=Path, nargs="+", help="the log (LOG.mcap: with its segments "
                   "LOG.1.mcap, ... if the recorder was restarted), or a folder holding "
                   "mission.mcap (and hosts/*/mission.mcap: smc run --hosts); several logs "
                   "of one mission run are merged into one timeline, the first the primary")
    e.add_argument("--out", required=True, type=_folder)
    e.add_argument("--animate", action="store_true",
                   help="also the mission as an animation: OUT/mission.gif (mission.mp4 too "
                   "where ffmpeg is installed), at most 200 frames")
    _no_figures_arg(e)
    e.set_defaults(func=_cmd_export)

    sub.add_parser("start", help="deployed: wait for the services, announce the start",
                   fill=_start_args)

    sp = sub.add_parser("stop", help="deployed: end the running mission, as its end would")
    sp.add_argument("--zenoh", required=True, help="Zenoh client config (JSON5)")
    sp.add_argument("--mission", required=True, type=_mission,
                    help="mission name (key namespace)")
    sp.add_argument("--timeout", type=_positive_float, default=30.0,
                    help="wall seconds for every service to end it (default 30)")
    sp.set_defaults(func=_cmd_stop)

    b = sub.add_parser("evaluate", aliases=["bench"],
                       help="seeded Monte-Carlo evaluation of search strategies")
    bsub = b.add_subparsers(dest="evaluation", required=True)
    bs = bsub.add_parser("search", help="time to find every target, per setting and strategy")
    bs.add_argument("--seeds", type=_positive_int, default=20)
    bs.add_argument("--strategies", default="smc,lawnmower,random")
    bs.add_argument("--settings", default="perfect,nominal,radius,foliage")
    bs.add_argument("--vehicles", type=_team_sizes, default=[1], help="team sizes, comma-"
                    "separated (1,2,4): every cell for each, with the same seeds (default 1)")
    bs.add_argument("--duration", type=_positive_float, help="flight time T_f [s] of every "
                    "mission (default the scenario's, 600)")
    _cluster_args(bs)
    bs.add_argument("--out", required=True, type=_folder)
    bs.add_argument("--quiet", action="store_true")
    bs.set_defaults(func=_lazy("search", "evaluate"))
    bc = bsub.add_parser("coverage", help="phi(t) and its decay for each strategy")
    bc.add_argument("--vehicles", default="1,4,8")
    bc.add_argument("--strategies", default="smc,lawnmower,random")
    bc.add_argument("--duration", type=_positive_float, default=600.0)
    _cluster_args(bc)
    bc.add_argument("--out", required=True, type=_folder)
    bc.add_argument("--quiet", action="store_true")
    bc.set_defaults(func=_lazy("coverage", "evaluate"))

    sub.add_parser("service", help="run one service over Zenoh (or mavlink-sim, a simulated "
                   "PX4 on a MAVLink link)", fill=_service_args)

    _topic_args(sub.add_parser("topic", help="what a live mission says on its keys: list, "
                               "echo, hz (as ros2 topic)"))

    sub.add_parser("deploy", help="a deployment's files: each host's Zenoh configs, the "
                   "systemd units", fill=_deploy_args)

    ck = sub.add_parser("check", help="validate a scenario; print it with its defaults (TOML)")
    ck.add_argument("scenario", help="scenario file, or the name of a shipped one")
    ck.set_defaults(func=_cmd_check)

    ls = sub.add_parser("scenarios", help="list the shipped scenarios")
    ls.set_defaults(func=_cmd_scenarios)
    return p


def _sim_args(s: argparse.ArgumentParser) -> None:
    _mission_args(s)
    s.add_argument("--model", choices=["point", "dubins1", "dubins2"],
                   help="vehicle model of the planner (default: the scenario's)")
    s.add_argument("--ideal", action="store_true",
                   help="fly the planner's own model instead of the vehicle simulator")
    s.add_argument("--speed", type=_speed, default=None,
                   help="pace the simulation to this many mission seconds per wall second "
                   "(default: as fast as it runs; with --live: 1)")
    s.add_argument("--timings", action="store_true",
                   help="say on stderr where the wall time went: start-up (from the "
                   "process's start to the loop's), the loop, the files and figures")
    _live_arg(s)
    s.set_defaults(func=_lazy('sim'))


def _run_args(r: argparse.ArgumentParser) -> None:
    from smc.runtime.roles import AUTOPILOTS

    _mission_args(r)
    r.add_argument("--speed", type=_speed, default=1.0,
                   help="mission seconds per wall second (default 1)")
    r.add_argument("--mission", default=None, type=_mission,
                   help="mission name (key namespace)")
    r.add_argument("--secure", action="store_true",
                   help="TLS links, a user per service and access control on the router, "
                   "with certificates made for this run (in OUT/secure)")
    r.add_argument("--autopilot", choices=AUTOPILOTS, default="sim",
                   help="what flies the vehicles: the vehicle simulator (sim), or a "
                   "simulated PX4 per vehicle flown by an autopilot-bridge over MAVLink")
    _live_arg(r)
    r.add_argument("--hosts", action="store_true",
                   help="each host (the ground station, every vehicle) in a network "
                   "namespace of its own with its own Zenoh router, linked as on a field "
                   "(root only)")
    r.add_argument("--cut", action="append", default=[], type=_cut, metavar="VEHICLE:T:S",
                   help="with --hosts: take that vehicle's datalink down at mission time T "
                   "for S seconds (repeatable)")
    r.add_argument("--per-host", type=_positive_int, default=1, metavar="K",
                   help="each vehicle-sim and atr-sensor process hosts K vehicles (ids 0 to "
                   "K-1, K to 2K-1, ...): ceil(N/K) of each instead of N; every vehicle's "
                   "keys and liveliness as with a process each (default 1)")
    r.set_defaults(func=_lazy('run'))


def _start_args(st: argparse.ArgumentParser) -> None:
    from smc.runtime.roles import AUTOPILOTS

    st.add_argument("--scenario", required=True, help="scenario file or shipped name")
    st.add_argument("--zenoh", required=True, help="Zenoh client config (JSON5)")
    st.add_argument("--mission", required=True, type=_mission,
                    help="mission name (key namespace)")
    st.add_argument("--speed", type=_speed, default=1.0)
    st.add_argument("--duration", type=_positive_float, help="mission time [s] (default T_f)")
    st.add_argument("--timeout", type=_positive_float, default=300.0,
                    help="wall seconds to wait for every service (default 300)")
    st.add_argument("--autopilot", choices=AUTOPILOTS, default="sim",
                    help="what flies the vehicles: vehicle-sim, or autopilot-bridge "
                    "(real autopilots over MAVLink); start waits for those")
    st.set_defaults(func=_lazy('start'))


def _service_args(sv: argparse.ArgumentParser) -> None:
    from smc.launch.node import add_arguments
    from smc.runtime import roles
    from smc_services.mavlink_sim import __main__ as mavlink_sim

    svs = sv.add_subparsers(dest="name", required=True, metavar="NAME")
    for name in roles.SERVICES:
        add_arguments(svs.add_parser(name, help=f"the {name} service"))
    svs.add_parser("mavlink-sim", help="a simulated PX4 vehicle behind MAVLink 2 (no "
                   "Zenoh)").set_defaults(func=mavlink_sim.run)
    mavlink_sim.add_arguments(svs.choices["mavlink-sim"])
    sv.set_defaults(func=_cmd_service)


def _deploy_args(dp: argparse.ArgumentParser) -> None:
    from smc.app import deploy_hosts, deploy_units

    dps = dp.add_subparsers(dest="deploy", required=True)
    deploy_hosts.add_arguments(dps)
    deploy_units.add_arguments(dps)


def _topic_args(t: argparse.ArgumentParser) -> None:
    tsub = t.add_subparsers(dest="topic", required=True)
    li = tsub.add_parser("list", help="the keys heard, their message types and rates")
    ec = tsub.add_parser("echo", help="one JSON line per message on KEY")
    hz = tsub.add_parser("hz", help="the rate of each key matching KEY (every second)")
    for q in (ec, hz):
        q.add_argument("key", metavar="KEY", help="key expression (wildcards * and **): "
                       "smc/<mission>/..., or with --mission the part under it")
    for q in (li, ec, hz):
        q.add_argument("--zenoh", required=True, help="Zenoh client config (JSON5)")
        q.add_argument("--mission", type=_mission, help="mission name (key namespace; "
                       "default for list: every mission)")
        q.add_argument("--seconds", type=_positive_float, help="wall seconds to listen "
                       "(list: default 2; echo, hz: until Ctrl-C)")
        q.set_defaults(func=_cmd_topic)
    ec.add_argument("--count", type=_positive_int, help="stop after N messages")
    ec.add_argument("--key", action="store_true", dest="with_key",
                    help='print {"key": ..., "message": ...} per line')
    hz.add_argument("--window", type=_positive_int,
                    help="periods per key the statistics cover (default 10000)")


class _Version(argparse.Action):
    """`smc --version`: the installed package's version, looked up only when asked."""

    def __init__(self, option_strings, dest, **kwargs):
        super().__init__(option_strings, dest, nargs=0, help="print the version and exit")

    def __call__(self, parser, namespace, values, option_string=None):
        from importlib.metadata import version

        print(f"smc {version('smc-search')}")
        parser.exit(0)


def _cluster_args(p: argparse.ArgumentParser) -> None:
    """Where `smc evaluate` runs its missions (smc.app.cluster)."""
    p.add_argument("--scheduler", default="local", metavar="local|pool|tcp://HOST:PORT",
                   help="a Dask LocalCluster of --workers processes (default), this "
                   "machine's process pool, or the workers of the Dask scheduler at this "
                   "address (README \"Evaluation\")")
    p.add_argument("--workers", type=_positive_int,
                   help="processes of the LocalCluster or pool, one thread each "
                   "(default: all cores)")


def _mission_args(p: argparse.ArgumentParser) -> None:
    from smc import scenario as scenarios

    p.add_argument("scenario", help="scenario file, or the name of a shipped one")
    p.add_argument("--vehicles", type=_positive_int, help="number of vehicles")
    p.add_argument("--duration", type=_positive_float, help="mission time [s] (default T_f)")
    p.add_argument("--seed", type=_seed, help="seed (default: the scenario's)")
    p.add_argument("--out", required=True, type=_folder, help="output folder")
    p.add_argument("--force", action="store_true",
                   help="replace an earlier run in the output folder")
    p.add_argument("--strategy", choices=scenarios.STRATEGIES,
                   help="how the coordinator steers (default: the scenario's)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _no_figures_arg(p)


def _no_figures_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-figures", action="store_false", dest="figures",
                   help="write the data files only (CSV, NPZ; the log), no PNG figures: "
                   "quicker, for sweeps")


def _live_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--live", nargs="?", type=_tcp_port, const=LIVE_PORT, default=None,
                   metavar="PORT", help="serve the mission live to Foxglove (a viewer, "
                   f"WebSocket on 127.0.0.1:PORT, default {LIVE_PORT}; 0: a free port)")


LIVE_PORT = 8765  # Foxglove's own default


def _lazy(name: str, module: str = "missions"):
    """A command of smc.app.<module>, imported only when it runs (`smc --help` stays fast)."""
    def command(args) -> int:
        from importlib import import_module

        return getattr(import_module(f"smc.app.{module}"), name)(args)

    return command


def _cmd_stop(args) -> int:
    from smc.app import lifecycle

    return lifecycle.stop(args)


def _cmd_topic(args) -> int:
    from smc.app import topic

    return topic.run(args)


def _cmd_check(args) -> int:
    from smc import scenario as scenarios

    sys.stdout.write(scenarios.dumps(scenarios.load(args.scenario)).decode())
    return 0


def _cmd_scenarios(args) -> int:
    from smc import scenario as scenarios

    for name in scenarios.shipped():
        print(f"{name:12s} {scenarios.load(name).description}")
    return 0


def _cmd_service(args) -> int:
    from smc.launch import node
    from smc_services import service_class

    return node.run(service_class(args.name), args)


def _cmd_export(args) -> int:
    from smc.app.export import export_logs

    print(export_logs(args.log, args.out, animate=args.animate, figures=args.figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
