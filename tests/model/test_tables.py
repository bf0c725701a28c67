"""Truth tests of the static-table interpolation (ftbsysid.model.tables)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ftbsysid.model import StaticTables

# Deliberately non-uniform axes: the node-slope formulas must handle uneven spacing.
PHI = np.radians([-60.0, -45.0, -20.0, -10.0, 0.0, 5.0, 25.0, 50.0, 70.0])
GAM = np.radians([-30.0, -22.0, -10.0, 0.0, 8.0, 30.0])
CMU = np.array([-0.05, -0.01, 0.0, 0.004, 0.02, 0.06])


def _rng() -> np.random.Generator:
    return np.random.default_rng(1234)


def test_linear_data_exact_inside_and_beyond() -> None:
    """Linear data: cubic Hermite with parabola slopes reproduces a linear function
    (all node slopes are exact), and the linear continuation beyond the axes is the
    same linear function, so the table equals it everywhere in phi and gamma."""
    tb = StaticTables.linear(-0.025, 0.022, -0.143, 0.143, 0.28, 5.05, phi_E=0.1,
                             gamma_E=-0.05, phi=PHI, gamma=GAM, cmu=CMU)
    rng = _rng()
    p = rng.uniform(-2.0, 2.0, 500)  # well beyond +-70 deg
    g = rng.uniform(-1.0, 1.0, 500)
    c = rng.uniform(-0.05, 0.06, 500)
    m1, m2 = tb.evaluate(p, g, c)
    np.testing.assert_allclose(m1, -0.025 * (p - 0.1) + 0.022 * (g + 0.05) + 0.28 * c,
                               rtol=0, atol=1e-14)
    np.testing.assert_allclose(m2, -0.143 * (p - 0.1) + 0.143 * (g + 0.05) + 5.05 * c,
                               rtol=0, atol=1e-13)


def test_biquadratic_data_exact_inside() -> None:
    """Data quadratic in phi times quadratic in gamma: the three-point parabola slopes
    and cross derivatives are exact for it, and a cubic Hermite patch with exact node
    derivatives reproduces any cubic, so the interpolant is exact inside the axes."""

    def f(p, g, c):
        base = 0.3 * p**2 - 0.2 * g**2 + 0.5 * p * g + 0.1 * p**2 * g**2 - 0.05 * p + 0.01
        return base + 0.0 * c, -base + 2.0 * p * g**2

    tb = StaticTables.from_function(f, PHI, GAM, [0.0])
    rng = _rng()
    p = rng.uniform(PHI[0], PHI[-1], 400)
    g = rng.uniform(GAM[0], GAM[-1], 400)
    m1, m2 = tb.evaluate(p, g, 0.0)
    e1, e2 = f(p, g, 0.0)
    np.testing.assert_allclose(m1, e1, rtol=0, atol=1e-13)
    np.testing.assert_allclose(m2, e2, rtol=0, atol=1e-13)


def test_cubic_data_not_exact() -> None:
    """Control: a cubic in phi is NOT reproduced (slopes are only second-order), so the
    exactness test above can fail."""
    tb = StaticTables.from_function(lambda p, g, c: (p**3 + 0 * g, 0 * p), PHI, GAM, [0.0])
    p = np.linspace(PHI[0], PHI[-1], 97)
    assert np.max(np.abs(tb.evaluate(p, 0.0)[0] - p**3)) > 1e-4


def test_c1_continuity_across_nodes_and_edges() -> None:
    """Random node data: value and both partial derivatives are continuous across every
    interior node and across the ends into the linear continuation (C1). The analytic
    gradient must also match a central difference of the value."""
    rng = _rng()
    v1 = rng.normal(size=(PHI.size, GAM.size, 1))
    tb = StaticTables(PHI, GAM, [0.0], v1, -v1)
    g0 = 0.123
    eps = 1e-9
    for x in list(PHI) + [PHI[0], PHI[-1]]:
        lo, hi = tb.evaluate(x - eps, g0)[0], tb.evaluate(x + eps, g0)[0]
        assert abs(hi - lo) < 1e-7
        dlo, dhi = tb.gradient(x - eps, g0)[0], tb.gradient(x + eps, g0)[0]
        np.testing.assert_allclose(dlo, dhi, atol=1e-6)
    p0 = 0.21
    for y in GAM:
        dlo, dhi = tb.gradient(p0, y - eps)[0], tb.gradient(p0, y + eps)[0]
        np.testing.assert_allclose(dlo, dhi, atol=1e-6)
    # analytic gradient vs central difference at random points, inside and beyond
    for p, g in rng.uniform(-1.6, 1.6, size=(20, 2)):
        h = 1e-6
        fd_p = (tb.evaluate(p + h, g)[0] - tb.evaluate(p - h, g)[0]) / (2 * h)
        fd_g = (tb.evaluate(p, g + h)[0] - tb.evaluate(p, g - h)[0]) / (2 * h)
        grad = tb.gradient(p, g)
        np.testing.assert_allclose(grad[0], [fd_p, fd_g], atol=1e-6)


def test_extrapolation_rule() -> None:
    """Beyond the phi axis the value is edge value + edge slope * excess (second
    differences vanish there); beyond the cmu axis it is clamped to the end node."""
    rng = _rng()
    v = rng.normal(size=(PHI.size, GAM.size, CMU.size))
    v[:, :, 2] = rng.normal(size=(PHI.size, GAM.size))
    tb = StaticTables(PHI, GAM, CMU, v, v)
    edge = PHI[-1]
    g0, c0 = 0.05, 0.01
    f_edge = tb.evaluate(edge, g0, c0)[0]
    slope = tb.gradient(edge, g0, c0)[0, 0]
    for e in (0.01, 0.3, 1.0):
        np.testing.assert_allclose(tb.evaluate(edge + e, g0, c0)[0], f_edge + slope * e,
                                   atol=1e-12)
    # the slope used is that of the interior patch at the edge (C1), not zero
    assert abs(slope) > 1e-3
    # cmu clamp
    np.testing.assert_array_equal(tb.evaluate(0.1, g0, 0.5)[0], tb.evaluate(0.1, g0, CMU[-1])[0])
    np.testing.assert_array_equal(tb.evaluate(0.1, g0, -3.0)[0], tb.evaluate(0.1, g0, CMU[0])[0])
    cov = tb.covers([0.0, edge, edge + 1e-9, 0.0], 0.0, [0.0, 0.0, 0.0, 0.07])
    np.testing.assert_array_equal(cov, [True, True, False, False])


def test_piecewise_linear_in_cmu_no_overshoot() -> None:
    """Between two cmu nodes the value is the linear blend of the node slices: a
    relay-like curve (jump between -0.01 and 0.004) stays between its node values."""
    def f(p, g, c):
        relay = np.where(c > 0, 0.2, np.where(c < 0, -0.2, 0.0)) + 1.5 * c
        return relay + 0.01 * p, -relay + 0.0 * g

    tb = StaticTables.from_function(f, PHI, GAM, CMU)
    p0, g0 = 0.2, -0.1
    c = np.linspace(CMU[0], CMU[-1], 2001)
    m = tb.evaluate(p0, g0, c)[0]
    expect = np.interp(c, CMU, f(p0, g0, CMU)[0])
    np.testing.assert_allclose(m, expect, atol=1e-14)
    assert np.all(np.diff(m) >= -1e-15)  # monotone data -> monotone interpolant


def test_M_AS_and_F() -> None:
    """M_AS is the cmu = 0 slice, F = value(cmu) - value(0), F(., ., 0) = 0 exactly."""
    rng = _rng()
    v = rng.normal(size=(PHI.size, GAM.size, CMU.size))
    tb = StaticTables(PHI, GAM, CMU, v, 2 * v)
    p, g = rng.uniform(-1, 1, 50), rng.uniform(-0.5, 0.5, 50)
    c = rng.uniform(-0.05, 0.06, 50)
    mas = tb.M_AS(p, g)
    f1, f2 = tb.F(p, g, c)
    tot = tb.evaluate(p, g, c)
    np.testing.assert_allclose(f1, tot[0] - mas[0], atol=1e-13)
    np.testing.assert_allclose(f2, tot[1] - mas[1], atol=1e-13)
    assert np.all(tb.F(p, g, 0.0)[0] == 0.0)
    np.testing.assert_array_equal(tb.evaluate(p, g, 0.0)[0], mas[0])
    # at nodes the table returns its data
    np.testing.assert_allclose(tb.M_AS(PHI[3], GAM[2])[0], v[3, 2, 2], atol=1e-15)
    np.testing.assert_allclose(tb.evaluate(PHI[4], GAM[1], CMU[4])[1], 2 * v[4, 1, 4],
                               atol=1e-15)


def test_single_point_axes() -> None:
    """gamma of length 1 and cmu = [0]: no dependence on gamma, no blowing effect."""
    tb = StaticTables.from_function(lambda p, g, c: (np.sin(p) + 0 * g, p**2 + 0 * c),
                                    PHI, [0.0], [0.0])
    m1, m2 = tb.evaluate(0.3, [-0.4, 0.0, 0.4], 0.05)
    assert np.ptp(m1) == 0.0 and np.ptp(m2) == 0.0
    np.testing.assert_allclose(m2, 0.09, atol=1e-12)  # quadratic in phi: exact
    assert np.all(tb.F(0.3, 0.1, 0.05)[0] == 0.0)
    assert tb.gradient(0.3, 0.0)[0, 1] == 0.0


def test_validation() -> None:
    with pytest.raises(ValueError, match="contain 0"):
        StaticTables(PHI, GAM, [0.01, 0.02], np.zeros((9, 6, 2)), np.zeros((9, 6, 2)))
    with pytest.raises(ValueError, match="increasing"):
        StaticTables(PHI[::-1], GAM, [0.0], np.zeros((9, 6, 1)), np.zeros((9, 6, 1)))
    with pytest.raises(ValueError, match="shape"):
        StaticTables(PHI, GAM, [0.0], np.zeros((9, 5, 1)), np.zeros((9, 6, 1)))


def test_to_dict_json_roundtrip() -> None:
    rng = _rng()
    v = rng.normal(size=(PHI.size, GAM.size, CMU.size))
    tb = StaticTables(PHI, GAM, CMU, v, -v)
    d = json.loads(json.dumps(tb.to_dict()))
    tb2 = StaticTables.from_dict(d)
    np.testing.assert_array_equal(tb2.M_gamma, tb.M_gamma)
    np.testing.assert_array_equal(tb2.evaluate(0.1, 0.2, 0.01)[0], tb.evaluate(0.1, 0.2, 0.01)[0])
