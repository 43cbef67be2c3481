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


@pytest.mark.zenoh
def test_a_flood_on_a_state_key_is_cut_at_the_router_and_the_real_states_all_pass(tmp_path):
    sc = scenarios.load("bimodal")  # states at 10 Hz: the router lets 100 Hz per peer through
    limit = sc.vehicle_sim.state_rate * rate_limits.HEADROOM
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = zb.router_config(endpoint,
                           downsampling=rate_limits.downsampling(sc, KEYS, 1, speed=1.0))
    (tmp_path / "router.json5").write_text(json.dumps(cfg))
    key, n_real = KEYS.state(0), 20
    got = {"real": 0, "junk": 0}
    sent = [0]
    with ExitStack() as stack:
        log = tmp_path / "router.log"
        with open(log, "wb") as f:
            popen = subprocess.Popen([sys.executable, "-m", "smc.launch.router", "--config",
                                      str(tmp_path / "router.json5")], stdout=f,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        stack.callback(popen.wait, 10)
        stack.callback(popen.terminate)
        wait_port(int(endpoint.rsplit(":", 1)[1]), Proc("router", "router", 0, popen, log))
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
