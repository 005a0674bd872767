"""The measurement registry: each type's class and kernel under its code, the dispatch of the
filter loop, per-instance constants and gates, unknown codes refused."""

import numpy as np
import pytest

from insproc.config import IMU_PRESETS
from insproc.errors import InsprocError
from insproc.estimation import ekf
from insproc.estimation import error_model as em
from insproc.estimation.aiding import (
    BaroAltitude,
    MagHeading,
    NonHolonomic,
    OdometerSpeed,
    ZeroAngularRate,
    ZeroVelocity,
)
from insproc.estimation.measurement_registry import REGISTRY, Measurement, kernel_layout
from insproc.estimation.measurements import GnssPosition, GnssVelocity, residual_kernel
from insproc.nav import attitude, earth
from insproc.nav import strapdown as sd

LLA0 = np.array([np.radians(47.4), np.radians(8.5), 500.0])


def _one_of_each(k):
    t = np.zeros(1)
    lla = LLA0[None, :] + [[1e-6, -2e-6, 3.0]]
    return [GnssPosition(t, lla, np.ones((1, 3)), [0.3, -0.2, -0.5]),
            GnssVelocity(t, np.array([[4.0, -2.0, 0.3]]), np.ones((1, 3)), [0.3, -0.2, -0.5]),
            BaroAltitude(t, [548.0], [0.5], k, k + 1, 480.0),
            ZeroVelocity(t, np.full((1, 3), 0.02)),
            ZeroAngularRate(t, np.array([[0.01, -0.02, 0.015]]), np.full((1, 3), 1e-3)),
            NonHolonomic(t, np.full((1, 2), 0.1), 0.05, -0.1, [-1.5, 0.3, 0.4]),
            OdometerSpeed(t, [9.7], [0.05], k + 2, 0.05, -0.1, [-1.5, 0.3, 0.4]),
            MagHeading(t, np.array([[2.1e-5, -0.8e-5, 4.3e-5]]), [0.05], 0.06)]


def test_every_type_is_registered_and_the_loop_dispatches_to_its_kernel():
    layout = em.StateLayout(aux=[em.AuxState(n, 1.0, np.inf, 0.0) for n in "abc"])
    ms = _one_of_each(layout.aux_offset)
    assert sorted(REGISTRY) == sorted(m.code for m in ms)  # one sample of every type
    nav = sd.make_nav_state(LLA0, [6.0, -7.0, 0.4],
                            attitude.quat_from_euler(np.radians([4.0, -7.0, 130.0])))
    motion = np.array([0.1, -0.2, 0.3, 0.5, -0.4, 0.2])
    corr, aux = np.full(12, 0.01), np.array([30.0, 0.02, -0.03])
    lay = kernel_layout(layout, aux)
    for m in ms:
        entry = REGISTRY[m.code]
        assert entry.cls is type(m) and m.kernel is entry.kernel
        val, sig = np.zeros(3), np.ones(3)
        val[:m.values.shape[1]] = m.values[0]
        sig[:m.dim] = m.sigma[0]
        args = (val, sig, 0.01, m.params, m.states, nav, motion, corr, aux, lay,
                earth.OMEGA_IE)
        for a, b in zip(residual_kernel(m.code, *args), entry.kernel(*args)):
            assert np.array_equal(a, b), m.name
        assert residual_kernel(m.code, *args)[0].shape == (m.dim,)


class _Unknown(Measurement):
    name = "sonar"
    code = 42


def _still(n=1000, fs=100.0):
    imu = IMU_PRESETS["industrial"]
    dt = np.full(n, 1.0 / fs)
    t = np.arange(1, n + 1) / fs
    f_b = np.array([0.0, 0.0, -earth.gravity(LLA0[0], LLA0[2])])
    dth = np.tile(earth.earth_rate_ned(LLA0[0]) / fs, (n, 1))
    dv = np.tile(f_b / fs, (n, 1))
    layout = em.StateLayout()
    init = ekf.InitialState(0.0, LLA0, np.zeros(3), attitude.quat_from_euler(np.zeros(3)),
                            em.initial_covariance(layout, 1.0, 0.1, 0.01, imu))
    return (t, dt, dth, dv, init), layout, em.noise_vector(imu, layout), t[::20]


def test_unknown_code_and_duplicate_names_are_errors():
    run_args, layout, noise, out_t = _still()
    tg = np.arange(0.2, 10.0, 0.2)
    unknown = _Unknown(tg, np.zeros((len(tg), 1)), np.ones((len(tg), 1)))
    with pytest.raises(InsprocError, match="code 42"):
        ekf.run_forward(*run_args, [unknown], layout, noise, out_t)
    with pytest.raises(InsprocError, match="not registered"):
        unknown.residual(0, sd.make_nav_state(LLA0, np.zeros(3), [1, 0, 0, 0]), np.zeros(3),
                         0.0, 15)
    pos = [GnssPosition(tg, np.tile(LLA0, (len(tg), 1)), np.ones((len(tg), 3)), np.zeros(3))
           for _ in range(2)]
    with pytest.raises(InsprocError, match="named 'gnss_pos'"):
        ekf.run_forward(*run_args, pos, layout, noise, out_t)


def test_two_sources_of_one_type_keep_their_own_lever_arm_and_gate():
    """Two receivers at rest: antenna A 1 m ahead of the IMU, antenna B 1 m to the right,
    each reporting its own antenna's position; B with a gate that takes nothing."""
    run_args, layout, noise, out_t = _still()
    tg = np.arange(0.2, 10.0, 0.2)
    m = len(tg)
    rng = np.random.default_rng(2)
    lla_a = earth.ned_to_lla([1.0, 0.0, 0.0] + rng.normal(0, 0.05, (m, 3)), LLA0)
    lla_b = earth.ned_to_lla([0.0, 1.0, 0.0] + rng.normal(0, 0.05, (m, 3)), LLA0)
    a = GnssPosition(tg, lla_a, np.full((m, 3), 0.05), [1.0, 0.0, 0.0]).configured("gnss_a")
    b = GnssPosition(tg, lla_b, np.full((m, 3), 0.05), [0.0, 1.0, 0.0]).configured(
        "gnss_b", gate_probability=1e-9)
    # (no re-acquisition: the rejections of B would otherwise end in one after 5 s)
    with ekf.run_forward(*run_args, [a, b], layout, noise, out_t, reacquire_s=np.inf) as run:
        ia, ib = run.innovations["gnss_a"], run.innovations["gnss_b"]
        assert ia.accepted.all() and not ib.accepted.any()
        # each lever arm explains its own fixes: the innovations are centimetres, not metres
        assert np.abs(ia.innovation.mean(axis=0)).max() < 0.03
        assert np.abs(ib.innovation.mean(axis=0)).max() < 0.03
        pos_err = earth.lla_difference_ned(np.asarray(run.store.nav[-1, :3]), LLA0)
        assert np.abs(pos_err).max() < 0.05
    # the same B with the run's gate is accepted too
    b.gate_probability = None
    with ekf.run_forward(*run_args, [a, b], layout, noise, out_t) as run:
        assert run.innovations["gnss_b"].accepted.all()
    with pytest.raises(InsprocError, match="gate probability"):
        b.configured(gate_probability=1.5)
