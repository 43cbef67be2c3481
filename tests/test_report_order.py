"""State reports counted as coverage in time order whatever order they arrive in."""

import numpy as np

from smc.report_order import ReportOrder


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
