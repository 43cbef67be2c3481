"""State reports counted as coverage in time order whatever order they arrive in."""

import numpy as np

from smc_services.coordinator.report_order import ReportOrder


def _reports(n=50, period=0.1):
    t = period * np.arange(n)
    return [(float(ti), float(10 + ti), float(20 - ti)) for ti in t]


def _all(buf, now):
    x, y, dt = buf.take(now)
    return sorted(zip(x.tolist(), y.tolist(), dt.tolist(), strict=True))


def test_shuffled_reports_count_as_the_ordered_ones():
    rng = np.random.default_rng(0)
    reps = _reports()
    ordered, shuffled = ReportOrder(1.0, 0.5), ReportOrder(1.0, 0.5)
    for r in reps:
        ordered.add(0, *r)
    for k in rng.permutation(len(reps)):
        assert shuffled.add(0, *reps[k])
    a, b = _all(ordered, 100.0), _all(shuffled, 100.0)
    assert a == b and len(a) == len(reps) - 1
    assert np.allclose([s[2] for s in a], 0.1)


def test_only_reports_older_than_the_window_are_counted_the_rest_provisional():
    buf = ReportOrder(1.0, 0.5)
    for r in _reports(30):  # t = 0 .. 2.9
        buf.add(3, *r)
    x, y, dt = buf.take(2.0)  # reports up to t = 1.0 final: samples from t = 0 .. 0.9
    assert len(dt) == 10
    px, py, pdt = buf.provisional()  # 1.0 -> 1.1 ... 2.8 -> 2.9
    assert len(pdt) == 19 and px[0] == 10 + 1.0
    assert np.isclose(dt.sum() + pdt.sum(), 2.9)


def test_late_duplicate_and_gap():
    buf = ReportOrder(0.5, 0.3)
    assert buf.add(1, 0.0, 0.0, 0.0) and buf.add(1, 1.0, 1.0, 0.0)
    assert not buf.add(1, 1.0, 1.0, 0.0) and buf.duplicates == 1
    x, y, dt = buf.take(5.0)
    assert dt.tolist() == [0.3]  # a silence of 1 s counts only max_gap where it was seen
    assert not buf.add(1, 0.5, 0.5, 0.0) and buf.too_late == 1  # older than one counted
    assert buf.add(1, 1.2, 1.2, 0.0)
    x, y, dt = buf.drop(1)
    assert np.allclose(dt, [0.2]) and x.tolist() == [1.0]
    assert len(buf.provisional()[2]) == 0


def test_a_late_report_is_carried_to_now_along_the_command():
    from smc.messages import TrajectoryCommand, VehicleState
    from smc_services.coordinator.prediction import predict

    w, v, r = 0.3, 9.0, 30.0  # a turn of radius v / w
    t = np.linspace(0.0, 5.0, 51)
    th = w * t
    cmd = TrajectoryCommand(vehicle=0, seq=1, issued=0.0, t=t.tolist(),
                            x=(r * np.sin(th)).tolist(), y=(r * (1 - np.cos(th))).tolist(),
                            heading=th.tolist(), speed=[v] * 51, turn_rate=[w] * 51, z=50.0)
    st = VehicleState(vehicle=0, t=1.0, x=r * np.sin(0.3) + 0.5, y=r * (1 - np.cos(0.3)),
                      z=50.0, heading=0.3, speed=v, turn_rate=w, mode="tracking")
    x, y, h, s, tr = predict(st, cmd, 2.0, tolerance=10.0)  # a report 1 s old
    true = (r * np.sin(0.6) + 0.5, r * (1 - np.cos(0.6)))
    assert np.hypot(x - true[0], y - true[1]) < 1e-6 and abs(h - 0.6) < 1e-9
    straight = predict(st, None, 2.0, tolerance=10.0)
    assert np.hypot(straight[0] - true[0], straight[1] - true[1]) > 1.0
    off = VehicleState(vehicle=0, t=1.0, x=100.0, y=100.0, z=50.0, heading=0.0, speed=v,
                       turn_rate=0.0, mode="tracking")  # not flying the command
    assert predict(off, cmd, 2.0, tolerance=10.0)[:2] == (100.0 + v, 100.0)


def _one_by_one(st, cmd, now, tolerance):
    """The oracle: one vehicle at a time with np.interp (predict as it was written first)."""
    import math

    from smc.dynamics import wrap

    lag = now - st.t
    if lag <= 0:
        return st.x, st.y, st.heading, st.speed, st.turn_rate
    if cmd is not None and len(cmd.t) >= 2 and cmd.t[0] <= st.t and now <= cmd.t[-1]:
        t = np.asarray(cmd.t)
        (x0, x1), (y0, y1) = np.interp([st.t, now], t, cmd.x), np.interp([st.t, now], t, cmd.y)
        if math.hypot(st.x - x0, st.y - y0) <= tolerance:
            h0, h1 = np.interp([st.t, now], t, np.unwrap(cmd.heading))
            return (st.x + x1 - x0, st.y + y1 - y0, wrap(st.heading + h1 - h0),
                    float(np.interp(now, t, cmd.speed)), float(np.interp(now, t, cmd.turn_rate)))
    return (st.x + st.speed * math.cos(st.heading) * lag,
            st.y + st.speed * math.sin(st.heading) * lag, st.heading, st.speed, st.turn_rate)


def test_a_team_is_predicted_as_each_vehicle_alone_to_the_last_bit():
    """predict_team against np.interp one vehicle at a time: commands of different lengths
    and starts, reports on and off them, on a knot, at the command's end, past it, none."""
    from smc.messages import TrajectoryCommand, VehicleState
    from smc_services.coordinator.prediction import predict_team

    rng = np.random.default_rng(7)
    now, sts, cmds = 20.0, [], []
    for i in range(300):
        n = 2 if i % 11 == 0 else int(rng.integers(12, 40))
        t0 = now - rng.uniform(0.0, 1.5)
        t = t0 + np.concatenate(([0.0], np.cumsum(rng.uniform(0.15, 0.3, n - 1))))
        if i % 4 == 1:
            t += now - t[-1]  # it ends now
        cmd = TrajectoryCommand(vehicle=i, seq=1, issued=float(t[0]), t=t.tolist(),
                                x=rng.uniform(0, 200, n).tolist(),
                                y=rng.uniform(0, 200, n).tolist(),
                                heading=np.cumsum(rng.uniform(-2, 2, n)).tolist(),
                                speed=rng.uniform(0, 10, n).tolist(),
                                turn_rate=rng.uniform(-0.3, 0.3, n).tolist(), z=50.0)
        k = int(rng.integers(0, max(1, np.searchsorted(t, now))))  # a knot before now
        t_st = [float(t[k]), float(rng.uniform(t0, now)), now, now + 1.0, t0 - 1.0][i % 5]
        x0 = float(np.interp(t_st, t, cmd.x)) + [0.0, 3.0, 50.0][i % 3]
        y0 = float(np.interp(t_st, t, cmd.y))
        sts.append(VehicleState(vehicle=i, t=max(t_st, 0.0), x=x0, y=y0, z=50.0,
                                heading=float(rng.uniform(-3, 3)), speed=5.0, turn_rate=0.1))
        cmds.append(None if i % 7 == 0 else cmd)
    team = np.column_stack(predict_team(sts, cmds, now, tolerance=10.0))
    alone = np.array([_one_by_one(s, c, now, 10.0) for s, c in zip(sts, cmds, strict=True)])
    assert np.array_equal(team, alone)
    on = sum(c is not None and c.t[0] <= s.t < now <= c.t[-1] and i % 3 != 2
             for i, (s, c) in enumerate(zip(sts, cmds, strict=True)))
    assert on > 50  # along the commands, not only straight ahead
