"""WGS-84 earth model against published values, closed-form limits and round trips."""
import numpy as np
import pytest

from gnss_ins_ekf import earth


def test_constants_published():
    # NIMA TR8350.2 table 3.3 derived constants agree with the defining ones
    assert earth.B * earth.GAMMA_P / (earth.A * earth.GAMMA_E) - 1 == pytest.approx(earth.K_SOMIGLIANA, abs=1e-11)
    assert earth.OMEGA_IE ** 2 * earth.A ** 2 * earth.B / earth.GM == pytest.approx(earth.M_GRAV, abs=1e-13)
    assert earth.E2 == pytest.approx(6.69437999014e-3, abs=1e-14)
    assert earth.B == pytest.approx(6356752.3142, abs=1e-4)


def test_gravity_equator_pole_45():
    assert earth.gravity(0.0, 0.0) == pytest.approx(9.7803253359, abs=1e-10)
    assert earth.gravity(np.pi / 2, 0.0) == pytest.approx(9.8321849378, abs=1e-10)
    assert earth.gravity(-np.pi / 2, 0.0) == pytest.approx(9.8321849378, abs=1e-10)
    # Somigliana in its other classic form (a ge cos^2 + b gp sin^2) / sqrt(a^2 cos^2 + b^2 sin^2)
    for lat in np.radians([12.0, 45.0, 71.0]):
        c2, s2 = np.cos(lat) ** 2, np.sin(lat) ** 2
        a, b = earth.A, earth.B
        g = (a * earth.GAMMA_E * c2 + b * earth.GAMMA_P * s2) / np.sqrt(a * a * c2 + b * b * s2)
        assert earth.gravity(lat, 0.0) == pytest.approx(g, abs=1e-10)
    assert earth.gravity(np.radians(45.0), 0.0) == pytest.approx(9.8061977693, abs=1e-9)


def test_gravity_height_gradient():
    # free-air gradient of normal gravity: -0.3086 mGal/m at mid latitudes (textbook value)
    lat = np.radians(45.0)
    grad = (earth.gravity(lat, 10.0) - earth.gravity(lat, -10.0)) / 20.0
    assert grad == pytest.approx(-3.086e-6, rel=1e-3)
    # second order term: 3 g / a^2
    curv = (earth.gravity(lat, 1000.0) - 2 * earth.gravity(lat, 0.0) + earth.gravity(lat, -1000.0)) / 1e6
    assert curv == pytest.approx(6 * earth.gravity(lat, 0.0) / earth.A ** 2, rel=1e-6)
    g = earth.gravity_ned([0.1, 0.2], [0.0, 100.0])
    assert g.shape == (2, 3) and np.all(g[:, :2] == 0) and g[1, 2] == earth.gravity(0.2, 100.0)


def test_radii():
    rm, rn = earth.radii(0.0)
    assert rn == pytest.approx(earth.A, abs=1e-9)
    assert rm == pytest.approx(6335439.327, abs=1e-3)
    rm, rn = earth.radii(np.pi / 2)
    assert rm == pytest.approx(6399593.626, abs=1e-3) and rn == pytest.approx(6399593.626, abs=1e-3)
    # meridian arc: integrate R_M numerically (independent of the closed form through ECEF)
    from scipy.integrate import simpson
    lat = np.linspace(0.3, 0.31, 2001)
    x = earth.geodetic_to_ecef(lat, 0.0, 0.0)
    arc = np.sum(np.linalg.norm(np.diff(x, axis=0), axis=1))
    assert arc == pytest.approx(simpson(earth.radii(lat)[0], x=lat), rel=1e-10)
    # derivatives with respect to latitude: central differences
    for lat in [-1.2, 0.0, 0.4, 1.5]:
        d = 1e-5
        fd = (np.array(earth.radii(lat + d)) - np.array(earth.radii(lat - d))) / (2 * d)
        assert np.allclose(earth.radii_dlat(lat), fd, rtol=1e-8, atol=1e-4)
    assert earth.radii_dlat(0.5)[0] > 0 and earth.radii_dlat(-0.5)[1] < 0
    # prime vertical: parallel circle radius = R_N cos(lat)
    x = earth.geodetic_to_ecef(0.7, 0.0, 0.0)
    assert np.hypot(x[0], x[1]) == pytest.approx(earth.radii(0.7)[1] * np.cos(0.7), rel=1e-14)


def test_earth_and_transport_rate():
    w = earth.earth_rate_ned(np.array([0.0, 0.5]))
    assert w.shape == (2, 3)
    assert np.allclose(np.linalg.norm(w, axis=1), earth.OMEGA_IE, rtol=1e-15)
    assert w[0, 2] == 0 and w[1, 2] < 0  # up component in NED is negative (northern hemisphere)
    # transport rate = rate of the NED frame when moving: check by finite differences of C_ne
    lat, lon, h = 0.6, 2.0, 300.0
    v = np.array([12.0, -7.0, 0.5])
    dt = 1e-3
    dlat, dlon, dh = earth.geodetic_rate(lat, h, v)
    c0 = earth.dcm_ecef_to_ned(lat - dlat * dt, lon - dlon * dt)
    c1 = earth.dcm_ecef_to_ned(lat + dlat * dt, lon + dlon * dt)
    # dC_ne/dt = -[w_en x] C_ne
    wx = -(c1 - c0) / (2 * dt) @ earth.dcm_ecef_to_ned(lat, lon).T
    w_fd = np.array([wx[2, 1], wx[0, 2], wx[1, 0]])
    assert np.allclose(earth.transport_rate_ned(lat, h, v), w_fd, rtol=1e-6, atol=1e-15)


def test_geodetic_ecef_round_trip():
    rng = np.random.default_rng(1)
    lat = np.concatenate([rng.uniform(-np.pi / 2, np.pi / 2, 2000), [np.pi / 2, -np.pi / 2, 0.0]])
    lon = np.concatenate([rng.uniform(-np.pi, np.pi, 2000), [0.3, -1.0, 0.0]])
    h = np.concatenate([rng.uniform(-500, 20000, 2000), [100.0, -50.0, 0.0]])
    x = earth.geodetic_to_ecef(lat, lon, h)
    la, lo, hh = earth.ecef_to_geodetic(x)
    assert np.max(np.abs(la - lat)) < 1e-14
    assert np.max(np.abs(earth.radii(lat)[1] * np.cos(lat) * np.angle(np.exp(1j * (lo - lon))))) < 1e-8
    assert np.max(np.abs(hh - h)) < 1e-8
    assert np.allclose(earth.geodetic_to_ecef(0, 0, 0), [earth.A, 0, 0], atol=1e-9)
    assert np.allclose(earth.geodetic_to_ecef(np.pi / 2, 0, 0), [0, 0, earth.B], atol=1e-6)


def test_ned_hand_case_and_round_trip():
    lat0, lon0, h0 = np.radians(30.44), np.radians(114.47), 20.0
    rm, rn = earth.radii(lat0)
    d = 1000.0
    ned = earth.geodetic_to_ned(lat0 + d / (rm + h0), lon0, h0, lat0, lon0, h0)
    # chord of the meridian ellipse: ~d north, 0 east, d^2/(2R) down
    assert ned[0] == pytest.approx(d, abs=1e-3)
    assert abs(ned[1]) < 1e-9
    assert ned[2] == pytest.approx(d * d / (2 * (rm + h0)), rel=1e-3)
    ned = earth.geodetic_to_ned(lat0, lon0 + d / ((rn + h0) * np.cos(lat0)), h0, lat0, lon0, h0)
    assert ned[1] == pytest.approx(d, abs=1e-3) and ned[2] > 0
    assert np.allclose(earth.geodetic_to_ned(lat0, lon0, h0 + 5.0, lat0, lon0, h0), [0, 0, -5.0], atol=1e-9)
    rng = np.random.default_rng(2)
    pts = rng.normal(0, 5000, (500, 3))
    la, lo, hh = earth.ned_to_geodetic(pts, lat0, lon0, h0)
    back = earth.geodetic_to_ned(la, lo, hh, lat0, lon0, h0)
    assert np.max(np.abs(back - pts)) < 1e-8
    # C_ne is orthonormal
    c = earth.dcm_ecef_to_ned(lat0, lon0)
    assert np.allclose(c @ c.T, np.eye(3), atol=1e-15) and np.linalg.det(c) == pytest.approx(1.0)


def test_numba_kernels_match_numpy():
    lat, h, vn, ve = 0.53, 812.0, 3.0, -11.0
    rm, rn = earth.radii_nb(lat)
    assert (rm, rn) == pytest.approx(earth.radii(lat), rel=1e-15)
    assert earth.gravity_nb(lat, h) == pytest.approx(earth.gravity(lat, h), rel=1e-15)
    assert np.allclose(earth.earth_rate_nb(lat), earth.earth_rate_ned(lat), rtol=1e-15, atol=0)
    assert np.allclose(earth.transport_rate_nb(lat, h, vn, ve, rm, rn),
                       earth.transport_rate_ned(lat, h, [vn, ve, 0.0]), rtol=1e-15, atol=0)
