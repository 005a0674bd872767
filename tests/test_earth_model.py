"""The WGS84 Earth model against published values (NIMA TR8350.2) and an independent
geodetic/ECEF implementation (pymap3d)."""

import numpy as np
import pymap3d
import pytest

from insproc.nav import earth


def test_wgs84_radii_of_curvature():
    # equator: R_N = a, R_M = a (1 - e^2); poles: both a^2 / b (polar radius of curvature)
    r_m, r_n = earth.radii(0.0)
    assert r_n == pytest.approx(6378137.0, abs=1e-6)
    assert r_m == pytest.approx(6335439.327, abs=1e-3)
    r_m, r_n = earth.radii(np.pi / 2)
    assert r_m == pytest.approx(6399593.626, abs=1e-3) and r_n == pytest.approx(r_m, abs=1e-6)
    assert earth.B == pytest.approx(6356752.3142, abs=1e-4)
    assert earth.E2 == pytest.approx(6.69437999014e-3, rel=1e-11)


@pytest.mark.parametrize("lat_deg, gamma", [(0.0, 9.7803253359), (90.0, 9.8321849378)])
def test_somigliana_normal_gravity_on_the_ellipsoid(lat_deg, gamma):
    # TR8350.2 table 3.4: normal gravity at the equator and at the poles
    assert earth.gravity(np.radians(lat_deg), 0.0) == pytest.approx(gamma, abs=2e-9)


def test_normal_gravity_grows_monotonically_towards_the_poles():
    g = [earth.gravity(np.radians(lat), 0.0) for lat in np.arange(0.0, 90.1, 5.0)]
    assert np.all(np.diff(g) > 0) and 9.80 < earth.gravity(np.radians(45.0), 0.0) < 9.81


def test_free_air_gradient():
    # about -0.3086 mGal/m near the surface at 45 deg, -0.3088 at the equator, -0.3083 at the poles
    grad = [(earth.gravity(np.radians(lat), 100.0) - earth.gravity(np.radians(lat), 0.0)) / 100
            for lat in (0.0, 45.0, 90.0)]
    assert grad[1] == pytest.approx(-3.086e-6, rel=2e-3)
    assert grad[0] == pytest.approx(-3.088e-6, rel=1e-3) and grad[2] == pytest.approx(-3.083e-6, rel=1e-3)


def test_geodetic_ecef_against_pymap3d():
    rng = np.random.default_rng(5)
    lat = rng.uniform(-89.9, 89.9, 200)
    lon = rng.uniform(-180.0, 180.0, 200)
    h = rng.uniform(-400.0, 20000.0, 200)
    lla = np.column_stack([np.radians(lat), np.radians(lon), h])
    ours = earth.lla_to_ecef(lla)
    theirs = np.column_stack(pymap3d.geodetic2ecef(lat, lon, h))
    assert np.abs(ours - theirs).max() < 1e-6  # metres
    back = earth.ecef_to_lla(theirs)
    assert np.abs(np.degrees(back[:, :2]) - np.column_stack([lat, lon])).max() < 1e-10
    assert np.abs(back[:, 2] - h).max() < 1e-5
    # NED offsets against pymap3d's too
    ref = lla[0]
    ned = earth.lla_to_ned(lla[1:4], ref)
    n, e, d = pymap3d.geodetic2ned(lat[1:4], lon[1:4], h[1:4], lat[0], lon[0], h[0])
    assert np.abs(ned - np.column_stack([n, e, d])).max() < 1e-5
