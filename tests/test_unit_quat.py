"""One quaternion normalisation (``attitude.unit_quat``) for strapdown, error feedback and the
yaw bank (review leftover of session 6: the same lines stood in all three). It must give
exactly what those lines gave: a unit quaternion, scalar part non-negative, bit for bit the
division by the signed norm."""

import math

import numpy as np

from insproc.nav.attitude import quat_normalize, quat_to_dcm, unit_quat


def _signed_norm_division(m0, m1, m2, m3):
    # the lines each kernel held before
    norm = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2 + m3 * m3)
    if m0 < 0.0:
        norm = -norm
    return m0 / norm, m1 / norm, m2 / norm, m3 / norm


def test_unit_quat_is_the_signed_norm_division_bit_for_bit():
    rng = np.random.default_rng(7)
    qs = np.concatenate([rng.normal(size=(500, 4)),
                         rng.normal(size=(500, 4)) * 1e-3 + [1.0, 0, 0, 0],
                         -rng.normal(size=(200, 4)) ** 2])
    for q in qs:
        u = unit_quat(*q)
        assert u == _signed_norm_division(*q)
        assert u[0] >= 0.0 and abs(math.fsum(x * x for x in u) - 1.0) < 1e-15
        assert np.array_equal(quat_normalize(q), np.array(u))
        # -q and q are one rotation: the sign flip keeps it
        np.testing.assert_allclose(quat_to_dcm(np.array(u)), quat_to_dcm(q / np.linalg.norm(q)),
                                   atol=1e-14)
