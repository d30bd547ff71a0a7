"""Head Injury Criterion of the arms (thesis Section 2.1.4, eq. 2.4-2.12)."""

import json
import math

import numpy as np
import pytest

from cocoa_db.control.hic import (
    ALPHA_STAR,
    COCOA_ARM,
    G,
    PUB_COEFFICIENT,
    PUMA_560,
    SHORT_IMPACT_COEFFICIENT,
    hic_closed_form,
    hic_numeric,
    hic_numeric_impact,
    hic_pub,
    hic_short_impact,
    max_tool_speed,
    short_impact_limit,
    simulate_impact,
)
from cocoa_db.errors import InvalidInput


def test_constants_of_the_closed_form():
    assert ALPHA_STAR == pytest.approx(1.0528, abs=1e-4)  # eq. 2.9
    assert 3 * math.sin(ALPHA_STAR) == pytest.approx(5 * ALPHA_STAR * math.cos(ALPHA_STAR), abs=1e-14)
    assert SHORT_IMPACT_COEFFICIENT == pytest.approx(1.303, abs=5e-4)  # eq. 2.10
    assert SHORT_IMPACT_COEFFICIENT / G**2.5 == pytest.approx(0.00433, rel=2e-3)  # eq. 2.11
    assert PUB_COEFFICIENT == pytest.approx(1.016, abs=5e-4)  # eq. 2.12 = 2 (pi/2)^-1.5
    assert short_impact_limit(0.015) == pytest.approx(0.02238, abs=1e-5)  # the 22.38 ms switch


def test_cocoa_arm_reproduces_thesis_figures():
    m = COCOA_ARM
    # HIC_15 = 0.0195 s at 1 m/s and 0.1925 s at 2.5 m/s (short-impact form, eq. 2.11)
    assert hic_short_impact(m.m1, m.m2, m.k, 1.0) == pytest.approx(0.0195, rel=5e-3)
    assert hic_short_impact(m.m1, m.m2, m.k, 2.5) == pytest.approx(0.1925, rel=5e-3)
    # HIC_pub = 5 and 45 m^2.5 s^-4 (the thesis rounds 4.57 and 45.1)
    assert hic_pub(m.m1, m.m2, m.k, 1.0) == pytest.approx(4.567, abs=1e-3)
    assert round(hic_pub(m.m1, m.m2, m.k, 1.0)) == 5
    assert round(hic_pub(m.m1, m.m2, m.k, 2.5)) == 45
    r = hic_closed_form(m.m1, m.m2, m.k, 1.0)
    assert r.hic_short == pytest.approx(hic_short_impact(m.m1, m.m2, m.k, 1.0))
    assert r.hic_pub == pytest.approx(hic_pub(m.m1, m.m2, m.k, 1.0))


def test_puma_560_reproduces_thesis_figures():
    m = PUMA_560
    assert hic_short_impact(m.m1, m.m2, m.k, m.v) == pytest.approx(2.345, abs=2e-3)  # "about 2.3"
    assert hic_pub(m.m1, m.m2, m.k, m.v) == pytest.approx(551, rel=2e-3)
    # the window-limited closed form gives the thesis's printed "HIC_15 = 2 s"
    assert round(hic_closed_form(m.m1, m.m2, m.k, m.v).hic) == 2
    # "more than 100 times greater than the values calculated for the arms of CoCoA"
    assert hic_pub(m.m1, m.m2, m.k, 1.0) / hic_pub(COCOA_ARM.m1, COCOA_ARM.m2, COCOA_ARM.k, 1.0) > 100


def test_short_impact_assumption_reported_with_numbers():
    r = hic_closed_form(COCOA_ARM.m1, COCOA_ARM.m2, COCOA_ARM.k, 1.0)
    # CoCoA's impact lasts pi/omega = 29.62 ms > 22.38 ms: the short-impact form does not hold
    assert r.duration == pytest.approx(math.pi / math.sqrt(4.5 * 5000 / 2.0))
    assert 1e3 * r.duration == pytest.approx(29.62, abs=0.01)
    assert not r.short_impact_valid
    assert r.alpha == pytest.approx(r.omega * 0.015 / 2) and r.alpha < ALPHA_STAR
    assert r.hic == pytest.approx(0.018138, rel=1e-4)
    assert r.short_impact_overestimate == pytest.approx(0.072, abs=1e-3)
    assert "does NOT hold" in r.notes and "29.62 ms" in r.notes and "22.38 ms" in r.notes
    p = hic_closed_form(PUMA_560.m1, PUMA_560.m2, PUMA_560.k, 1.0)
    assert not p.short_impact_valid and 1e3 * p.duration == pytest.approx(36.90, abs=0.01)
    assert p.short_impact_overestimate == pytest.approx(0.212, abs=1e-3)
    # a stiffer contact makes the impact short: then eq. 2.7 and eq. 2.11 coincide
    s = hic_closed_form(0.5, 4.0, 50000.0, 1.0)
    assert s.short_impact_valid and s.duration < 0.02238
    assert s.hic == pytest.approx(s.hic_short, rel=1e-14) and s.short_impact_overestimate == pytest.approx(0, abs=1e-14)
    assert "holds" in s.notes
    # HIC_36: CoCoA's impact fits the window
    assert hic_closed_form(0.5, 4.0, 5000.0, 1.0, dt_max=0.036).short_impact_valid


@pytest.mark.parametrize(
    "m1, m2, k, v, dt_max",
    [
        (0.5, 4.0, 5000.0, 1.0, 0.015),    # CoCoA, window-limited
        (0.5, 4.0, 5000.0, 2.5, 0.036),    # CoCoA at top speed, HIC_36
        (25.0, 4.0, 25000.0, 1.0, 0.015),  # PUMA 560
        (0.5, 4.0, 50000.0, 1.0, 0.015),   # short impact
        (3.0, 4.0, 1e5, 0.7, 0.015),
    ],
)
def test_numeric_hic_agrees_with_closed_form(m1, m2, k, v, dt_max):
    r = hic_closed_form(m1, m2, k, v, dt_max)
    n = hic_numeric_impact(m1, m2, k, v, dt_max)
    assert n["hic"] == pytest.approx(r.hic, rel=1e-2)  # the bar: 1%
    assert n["hic"] == pytest.approx(r.hic, rel=1e-4)  # measured: ~1e-6
    assert n["hic_pub"] == pytest.approx(r.hic_pub, rel=1e-4)
    assert n["contact_end"] == pytest.approx(r.duration, rel=1e-8)
    # the maximising window is symmetric about the peak pi / (2 omega)
    assert (n["t1"] + n["t2"]) / 2 == pytest.approx(r.duration / 2, abs=r.duration / 500)
    assert n["t2"] - n["t1"] <= dt_max + 1e-12


def test_simulated_impact_is_the_half_sine():
    m = COCOA_ARM
    tr = simulate_impact(m.m1, m.m2, m.k, m.v)
    w = math.sqrt((m.m1 + m.m2) * m.k / (m.m1 * m.m2))
    inside = tr.t <= tr.contact_end
    A = m.m1 * m.v * w / (m.m1 + m.m2)  # m/s^2
    np.testing.assert_allclose(tr.head_acceleration[inside], A * np.sin(w * tr.t[inside]), atol=1e-8 * A)
    assert np.all(tr.head_acceleration[~inside] == 0)
    # momentum conserved, elastic: head leaves at 2 m1 v / (m1 + m2)
    assert tr.v2[-1] == pytest.approx(2 * m.m1 * m.v / (m.m1 + m.m2), rel=1e-9)
    assert m.m1 * tr.v1[-1] + m.m2 * tr.v2[-1] == pytest.approx(m.m1 * m.v, rel=1e-10)


def test_numeric_hic_of_a_square_pulse():
    t = np.linspace(0, 0.05, 5001)
    a = np.where((t >= 0.01) & (t <= 0.03), 50 * G, 0.0)  # 50 g for 20 ms
    r15 = hic_numeric(t, a, 0.015)
    assert r15.hic == pytest.approx(50**2.5 * 0.015, rel=1e-6)
    r36 = hic_numeric(t, a, 0.036)
    assert r36.hic == pytest.approx(50**2.5 * 0.020, rel=1e-3)
    with pytest.raises(InvalidInput, match="magnitude"):
        hic_numeric(t, -a, 0.015)


def test_max_tool_speed_inverts_the_closed_form():
    m = COCOA_ARM
    for bound in (0.01, 0.0195, 1.0, 100.0):
        v = max_tool_speed(bound, m.m1, m.m2, m.k)
        assert hic_closed_form(m.m1, m.m2, m.k, v).hic == pytest.approx(bound, rel=1e-12)
        vs = max_tool_speed(bound, m.m1, m.m2, m.k, short_impact=True)
        assert hic_short_impact(m.m1, m.m2, m.k, vs) == pytest.approx(bound, rel=1e-12)
        assert vs <= v  # the short-impact form overestimates HIC here, so it is conservative
    speeds = [max_tool_speed(b, 25.0, 4.0, 25000.0) for b in (0.1, 1.0, 10.0)]
    assert speeds == sorted(speeds)  # monotonic in the bound
    with pytest.raises(InvalidInput, match="hic_bound"):
        max_tool_speed(0.0, 0.5)


@pytest.mark.parametrize("kw, word", [(dict(m1=-0.5), "m1"), (dict(m1=0.5, k=0.0), "k"),
                                      (dict(m1=0.5, v=float("inf")), "v"), (dict(m1=0.5, dt_max=0), "dt_max")])
def test_invalid_inputs(kw, word):
    with pytest.raises(InvalidInput, match=word):
        hic_closed_form(**kw)


def test_cli_hic():
    from click.testing import CliRunner

    from cocoa_db.cli.base_cmds import hic

    res = CliRunner().invoke(hic, ["--m1", "0.5", "--m2", "4", "--k", "5000", "--v", "1", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert out["hic_short"] == pytest.approx(0.01944, abs=1e-5)
    assert out["hic"] == pytest.approx(0.01814, abs=1e-5)
    assert abs(out["numeric"]["relative_difference"]) < 1e-2
    assert out["short_impact_valid"] is False
    res = CliRunner().invoke(hic, ["--m1", "0.5", "--m2", "4", "--k", "5000", "--v", "1"])
    assert res.exit_code == 0 and "WARNING: short-impact assumption does NOT hold" in res.output
