"""The router's per-(peer, key) rate limits (smc.runtime.rate_limits) in a real router
process: a plain Zenoh client floods vehicle 0's state key while another sends the real
states at their nominal rate; a third counts what the router lets through."""

import json
import subprocess
import sys
import threading
import time
from contextlib import ExitStack
from pathlib import Path

import pytest
import zenoh

from smc import scenario as scenarios
from smc.launch.launcher import Proc, free_port, wait_port
from smc.runtime import rate_limits, roles
from smc.runtime import zenoh_bus as zb
from smc.runtime.bus import Keys

KEYS = Keys("limits")
ROOT = Path(__file__).resolve().parents[1]


def test_every_periodic_key_of_every_process_is_limited_at_its_rate():
    sc = scenarios.load("bimodal")
    (block,) = rate_limits.downsampling(sc, KEYS, 3, speed=20.0)
    freq = {r["key_expr"]: r["freq"] for r in block["rules"]}
    hz = sc.vehicle_sim.state_rate * 20.0 * rate_limits.HEADROOM
    for i in range(3):
        assert freq[KEYS.state(i)] == freq[KEYS.truth(i)] == pytest.approx(hz)
        assert freq[KEYS.command(i)] == pytest.approx(
            20.0 * rate_limits.HEADROOM / sc.mission.replan_period)
    assert {KEYS.health(r, i) for r, i in roles.services(3)} <= set(freq)
    assert block["flows"] == ["ingress"] and block["messages"] == ["put"]
    with pytest.raises(ValueError, match="speed"):
        rate_limits.downsampling(sc, KEYS, 1, speed=0.0)


def limited_router(stack: ExitStack, tmp_path: Path, sc) -> str:
    """A router process with the per-key limits of a one-vehicle mission at x1, stopped by
    `stack`; its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = zb.router_config(endpoint,
                           downsampling=rate_limits.downsampling(sc, KEYS, 1, speed=1.0))
    (tmp_path / "router.json5").write_text(json.dumps(cfg))
    log = tmp_path / "router.log"
    with open(log, "wb") as f:
        popen = subprocess.Popen([sys.executable, "-m", "smc.launch.router", "--config",
                                  str(tmp_path / "router.json5")], stdout=f,
                                 stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    stack.callback(popen.wait, 10)
    stack.callback(popen.terminate)
    wait_port(int(endpoint.rsplit(":", 1)[1]), Proc("router", "router", 0, popen, log))
    return endpoint


@pytest.mark.zenoh
def test_a_flood_on_a_state_key_is_cut_at_the_router_and_the_real_states_all_pass(tmp_path):
    sc = scenarios.load("bimodal")  # states at 10 Hz: the router lets 100 Hz per peer through
    limit = sc.vehicle_sim.state_rate * rate_limits.HEADROOM
    key, n_real = KEYS.state(0), 20
    got = {"real": 0, "junk": 0}
    sent = [0]
    with ExitStack() as stack:
        endpoint = limited_router(stack, tmp_path, sc)
        sessions = [stack.enter_context(zenoh.open(zenoh.Config.from_json5(json.dumps(
            zb.client_config(endpoint))))) for _ in range(3)]
        listener, real, flooder = sessions

        def count(sample):
            got["real" if sample.payload.to_bytes().startswith(b"real") else "junk"] += 1

        stack.callback(listener.declare_subscriber(key, count).undeclare)
        time.sleep(0.5)  # routes
        done = threading.Event()

        def flood():
            pub = flooder.declare_publisher(key, express=False)  # batched: the most per s
            while not done.is_set():
                for _ in range(1000):
                    pub.put(b"junk")
                sent[0] += 1000
            pub.undeclare()

        thread = threading.Thread(target=flood)
        t0 = time.monotonic()
        thread.start()
        try:
            pub = real.declare_publisher(key)
            for i in range(n_real):
                pub.put(f"real {i}".encode())
                time.sleep(1.0 / sc.vehicle_sim.state_rate)
            pub.undeclare()
        finally:
            done.set()
            thread.join()
        elapsed = time.monotonic() - t0
        time.sleep(0.5)  # what is in flight arrives
    assert got["real"] == n_real  # the real publisher's link keeps its full rate
    assert got["junk"] <= limit * (elapsed + 0.5) + 1  # the flood's link: at most the limit
    assert sent[0] > 20 * max(1, got["junk"])  # and it did send far more than that


@pytest.mark.parametrize("name", ["router", "router-tls", "router-secure"])
def test_the_shipped_router_configs_carry_the_generated_limits(name):
    shipped = zenoh.Config.from_file(str(ROOT / "deploy" / "zenoh" / f"{name}.json5"))
    want = rate_limits.downsampling(scenarios.Scenario(name="field-test"), Keys("field-test"),
                                    2, speed=1.0)  # SMC_MISSION in deploy/smc.env, real time
    got = [{k: v for k, v in item.items() if v is not None}
           for item in json.loads(shipped.get_json("downsampling"))]
    assert got == want


@pytest.mark.zenoh
def test_states_the_limit_drops_from_a_burst_are_recovered_by_a_subscriber_that_recovers(
        tmp_path):
    """Two states that reach the router closer than its limit (a busy sender's or router's
    threads send or read them together) lose the second. The simulator keeps its states
    with history (roles: vehicle-sim's kept keys); the recorder's subscription recovers
    (Bus.subscribe(recover=True), batched as the recorder's or not), and so does a plain
    zenoh-ext advanced subscriber: each gets every state of a burst once, in order, while a
    plain subscriber gets what the limit let through."""
    import zenoh.ext

    from smc.messages import Codec, VehicleState
    from smc.runtime.event_loop import EventLoop
    from smc_services.vehicle_sim import STATE_HISTORY

    sc = scenarios.load("bimodal")
    assert KEYS.state(0) in roles.role("vehicle-sim").kept(KEYS, 0)
    history = round(STATE_HISTORY * sc.vehicle_sim.state_rate)
    key, n = KEYS.state(0), history
    plain, adv, ours, batched = [], [], [], []
    with ExitStack() as stack:
        endpoint = limited_router(stack, tmp_path, sc)
        sender, listener = (stack.enter_context(zb.open_session(zb.client_config(endpoint)))
                            for _ in range(2))
        codec = Codec()
        times = {"plain": plain, "adv": adv}

        def put(into):
            return lambda s: times[into].append(codec.decode(s.payload.to_bytes()).t)

        stack.callback(listener.declare_subscriber(key, put("plain")).undeclare)
        stack.callback(zenoh.ext.declare_advanced_subscriber(
            listener, key, put("adv"), history=zenoh.ext.HistoryConfig(),
            recovery=zenoh.ext.RecoveryConfig(heartbeat=True)).undeclare)
        loop, stop = EventLoop(), threading.Event()
        bus = zb.ZenohBus(listener, loop)
        bus.subscribe(key, VehicleState, lambda k, m: ours.append(m.t), recover=True)
        bus.subscribe(key, VehicleState, lambda k, m: batched.append(m.t), recover=True,
                      batched=True)
        runner = threading.Thread(target=loop.run, args=(stop,))
        runner.start()
        stack.callback(runner.join, 5)
        stack.callback(stop.set)
        stack.callback(bus.close)
        pub = zb.ZenohBus(sender, EventLoop())
        stack.callback(pub.close)
        pub.declare_publisher(key, history=history)
        time.sleep(1.0)  # routes, and each subscriber's view of the publisher
        for i in range(n):  # back to back: far closer than the limit's 10 ms
            pub.publish(key, VehicleState(vehicle=0, t=0.1 * i, x=1.0, y=2.0, z=75.0,
                                          heading=0.0, speed=10.0, turn_rate=0.0))
        deadline = time.monotonic() + 10
        while min(len(adv), len(ours), len(batched)) < n and time.monotonic() < deadline:
            time.sleep(0.1)  # the heartbeat (1 s) tells them of the last ones
        time.sleep(0.5)  # and nothing more comes
    want = [0.1 * i for i in range(n)]
    assert len(plain) < n / 2  # the limit dropped most of the burst
    assert adv == pytest.approx(want)  # each once, in order
    assert ours == pytest.approx(want)
    assert batched == pytest.approx(want)
