"""Aiding measurements: Jacobians, configuration, and their effect on simulated truth
(baro through an outage, ZUPT at rest, NHC on a turning drive, odometer scale)."""

import dataclasses

import numpy as np
import pytest

from insproc.config import load_config
from insproc.errors import InsprocError
from insproc.estimation import error_model as em
from insproc.estimation.aiding import (
    BaroAltitude,
    MagHeading,
    NonHolonomic,
    OdometerSpeed,
    ZeroAngularRate,
    ZeroVelocity,
    aiding_measurements,
    bin_average,
    nhc_times,
    pressure_altitude_isa,
    reference_speeds,
    stationary_updates,
)
from insproc.estimation.aiding_residuals import S_BARO_BIAS
from insproc.estimation.measurements import GnssPosition, GnssVelocity
from insproc.log import BaroData, ImuData, Log
from insproc.nav import attitude
from insproc.nav import strapdown as sd

from .aiding_truth import (
    body_velocity,
    climb,
    config_for,
    drive,
    errors,
    run_filter,
    simulate,
    still,
)

OUTAGE = (120.0, 60.0)


# ---------------------------------------------------------------- Jacobians

def _measurements(n_states_imu, aux_base):
    """One sample of each measurement type with non-trivial parameters."""
    t = np.zeros(1)
    lla = np.array([[np.radians(47.4) + 1e-6, np.radians(8.5) - 2e-6, 512.0]])
    return [
        GnssPosition(t, lla, np.ones((1, 3)), [0.3, -0.2, -0.5]),
        GnssVelocity(t, np.array([[4.0, -2.0, 0.3]]), np.ones((1, 3)), [0.3, -0.2, -0.5]),
        BaroAltitude(t, [548.0], [0.5], aux_base),
        BaroAltitude(t, [548.0], [0.5], aux_base, aux_base + 2, 480.0),  # with a scale state
        ZeroVelocity(t, np.full((1, 3), 0.02)),
        ZeroAngularRate(t, np.array([[0.01, -0.02, 0.015]]), np.full((1, 3), 1e-3)),
        NonHolonomic(t, np.full((1, 2), 0.1), np.radians(3.0), np.radians(-5.0)),
        OdometerSpeed(t, [9.7], [0.05], aux_base + 1, np.radians(3.0), np.radians(-5.0)),
        # the constraint point off the IMU: the body-rate term and its gyro columns
        NonHolonomic(t, np.full((1, 2), 0.1), np.radians(3.0), np.radians(-5.0),
                     [-1.5, 0.3, 0.4]),
        OdometerSpeed(t, [9.7], [0.05], aux_base + 1, np.radians(3.0), np.radians(-5.0),
                      [-1.5, 0.3, 0.4]),
        MagHeading(t, np.array([[2.1e-5, -0.8e-5, 4.3e-5]]), [0.05], np.radians(3.5)),
    ]


@pytest.mark.parametrize("scale_factors", [False, True])
def test_residual_jacobians_match_finite_differences(scale_factors):
    """H equals the numerical derivative of y over the error state, where a perturbed state is
    made with apply_correction (so the error convention, estimate minus truth, is the filter's)."""
    rng = np.random.default_rng(4)
    layout = em.StateLayout(scale_factors, [em.AuxState("baro_bias", 3, 3600, 0.01),
                                            em.AuxState("odometry_scale", 0.05, np.inf, 0),
                                            em.AuxState("baro_scale", 0.05, np.inf, 0)])
    n, n_imu = layout.size, layout.n_imu
    q = attitude.quat_from_euler(np.radians([4.0, -7.0, 130.0]))
    nav = sd.make_nav_state([np.radians(47.4), np.radians(8.5), 510.0], [6.0, -7.0, 0.4], q)
    corr = np.concatenate([rng.normal(0, 0.05, 3), rng.normal(0, 0.01, 3),
                           rng.normal(0, 0.01, 6) if scale_factors else np.zeros(6)])
    aux = np.array([35.0, 0.03, -0.02])
    raw_rate = np.array([0.1, -0.2, 0.3])

    def omega(c):  # the filter corrects the epoch's body rate with the current estimates
        return (raw_rate - c[3:6]) / (1.0 + c[9:12])
    eps = np.full(n, 1e-6)
    eps[0:3] = 1e-3
    for m in _measurements(n_imu, n_imu):
        y0, H, R = m.residual(0, nav, omega(corr), 0.0, n, corr, aux)
        assert H.shape == (m.dim, n) and R.shape == (m.dim, m.dim) and y0.shape == (m.dim,)
        H_num = np.zeros_like(H)
        for i in range(n):
            ys = []
            for sign in (-1.0, 1.0):
                nav_p, corr_p, aux_p = nav.copy(), corr.copy(), aux.copy()
                dx = np.zeros(n)
                dx[i] = sign * eps[i]
                em.apply_correction(nav_p, corr_p, aux_p, dx, n_imu, scale_factors)
                ys.append(m.residual(0, nav_p, omega(corr_p), 0.0, n, corr_p, aux_p)[0])
            # y(est) - y(truth) = H dx, and apply_correction(+dx) gives the truth
            H_num[:, i] = (ys[0] - ys[1]) / (2 * eps[i])
        scale = np.abs(H).max()
        atol = np.full(n, 1e-6 * scale)
        bad = ~np.isclose(H, H_num, rtol=1e-5, atol=atol)
        assert not bad.any(), (m.name, np.argwhere(bad), H[bad], H_num[bad])
        # and the attitude block really is exercised (not zero) where the model has one
        if m.name in ("nhc", "odometry", "zaru", "mag_heading"):
            assert np.abs(H[:, 6:9]).max() > 0
        if m.name == "baro":
            assert (abs(H[0, n_imu + 2]) > 20.0) == (m.scale_index >= 0)
        if m.name in ("nhc", "odometry") and np.any(m.lever_arm):
            assert np.abs(H[:, 12:15]).max() > 0.1
            assert not scale_factors or np.abs(H[:, 18:21]).max() > 0.01


# ---------------------------------------------------------------- building and configuration

def test_isa_pressure_altitude_matches_the_standard_atmosphere_table():
    # ISA table: 0 m 101325 Pa, 1000 m 89874.6 Pa, 3000 m 70108.5 Pa, 5000 m 54019.9 Pa
    h = pressure_altitude_isa([101325.0, 89874.6, 70108.5, 54019.9])
    assert np.allclose(h, [0.0, 1000.0, 3000.0, 5000.0], atol=0.5)


def test_pressure_only_baro_is_converted_averaged_and_its_bias_initialised():
    sim = simulate(still(30.0), np.random.default_rng(0))
    b = sim.log.baro
    # same altitudes expressed as pressure only
    p = 101325.0 * (1.0 - b.alt_m * 0.0065 / 288.15) ** (1.0 / 0.190266)
    log = dataclasses.replace(sim.log, baro=BaroData(b.time_s, np.full(len(b), np.nan), p))
    setup = aiding_measurements(log, config_for(odometry=False), em.StateLayout())
    (baro,) = [m for m in setup.measurements if m.name == "baro"]
    assert setup.summary["baro"]["source"] == "pressure (ISA)"
    assert len(baro) == pytest.approx(30.0 * 5.0, abs=1)  # 20 Hz averaged to 5 Hz
    # the bias starts near the simulated offset (GNSS heights carry 2 m noise)
    assert setup.aux_initial[0] == pytest.approx(sim.baro_offset_m, abs=2.0)
    assert baro.states[S_BARO_BIAS] == setup.layout.aux_index("baro_bias") == 15


def test_bin_average():
    t = np.arange(10) * 0.1
    tb, vb = bin_average(t, np.column_stack([t, 2 * t]), 2.5)
    assert np.allclose(tb, [0.15, 0.55, 0.85])
    assert np.allclose(vb[:, 1], 2 * tb)


def test_vehicle_profiles_and_aiding_section(tmp_path):
    assert load_config(vehicle="car").aiding.nhc
    assert not load_config(vehicle="multirotor").aiding.nhc
    assert not load_config().aiding.nhc and load_config().aiding.zupt
    path = tmp_path / "c.toml"
    path.write_text('[aiding]\nvehicle = "rover"\nmount_yaw_deg = 2.0\nbaro = false\n'
                    'nhc_lever_arm_m = [-0.4, 0.0, 0.2]\nbaro_scale = true\n'
                    'baro_scale_sigma = 0.02\nmag_inclination_tolerance_deg = 15\n')
    cfg = load_config(path)
    assert np.allclose(cfg.aiding.nhc_lever_arm_m, [-0.4, 0.0, 0.2])
    assert cfg.aiding.baro_scale and cfg.aiding.baro_scale_sigma == 0.02
    assert cfg.aiding.mag_inclination_tolerance_rad == pytest.approx(np.radians(15.0))
    assert cfg.aiding.vehicle == "rover" and cfg.aiding.nhc and not cfg.aiding.baro
    assert cfg.aiding.mount_yaw == pytest.approx(np.radians(2.0))
    # the command-line vehicle wins over the file's; the file's keys still apply
    cfg = load_config(path, vehicle="fixed-wing")
    assert not cfg.aiding.nhc and not cfg.aiding.baro
    with pytest.raises(InsprocError, match="unknown vehicle 'boat'"):
        load_config(vehicle="boat")
    path.write_text("[aiding]\nnhc_sigma = 1\n")
    with pytest.raises(InsprocError, match="unknown key 'nhc_sigma'"):
        load_config(path)


def test_zaru_values_are_window_means_of_the_raw_gyro():
    t = np.arange(1, 1001) / 100.0
    gyro = np.tile([0.01, -0.02, 0.03], (1000, 1)) + np.sin(t)[:, None] * 1e-3
    imu = ImuData(t, gyro * 0.01, np.zeros((1000, 3)), increments=True)
    cfg = config_for()
    setup = aiding_measurements(Log("x", "x", imu=imu), cfg, em.StateLayout(), [(1.0, 9.0)])
    zupt, zaru = setup.measurements
    assert zupt.name == "zupt" and zaru.name == "zaru"
    # 5 Hz between 1.3 s and 8.7 s
    assert zaru.time_s[0] == pytest.approx(1.4) and zaru.time_s[-1] == pytest.approx(8.6)
    expected = np.array([0.01, -0.02, 0.03]) + np.sin(zaru.time_s)[:, None] * 1e-3
    assert np.allclose(zaru.values, expected, atol=2e-5)
    # a period shorter than the minimum duration gives no updates
    short = aiding_measurements(Log("x", "x", imu=imu), cfg, em.StateLayout(), [(1.0, 2.5)])
    assert short.measurements == []


def test_nhc_times_skip_stationary_periods_and_slow_driving():
    sim = simulate(drive(60.0), np.random.default_rng(1))
    cfg = config_for(vehicle="car")
    log = sim.log
    gnss_ok = log.gnss.usable()
    t = nhc_times(0.0, 60.0, [(20.0, 25.0)], cfg.aiding, reference_speeds(log.gnss, gnss_ok, None))
    assert not np.any((t >= 20.0) & (t <= 25.0))
    # the drive stands still for 3 s and needs about 0.3 s more to pass 0.5 m/s
    assert t[0] == pytest.approx(3.4, abs=0.25)
    gaps = np.diff(t)
    assert np.all(np.isclose(gaps, 0.2) | (gaps > 5.0)) and (gaps > 5.0).sum() == 1
    assert len(t) == pytest.approx((60.0 - 3.4 - 5.0) * 5.0, abs=3)
    # without GNSS speed the odometer decides; with neither, every time is kept
    t_odo = nhc_times(0.0, 60.0, [], cfg.aiding, reference_speeds(None, None, log.odometry))
    assert t_odo[0] == pytest.approx(3.4, abs=0.25)
    assert nhc_times(0.0, 60.0, [], cfg.aiding, [])[0] == 0.0


def test_zupt_is_vetoed_where_gnss_or_odometer_speed_shows_motion():
    """A steady drive can look like rest to an IMU-only detector; the speed sources veto it."""
    sim = simulate(drive(60.0), np.random.default_rng(2))
    log, cfg = sim.log, config_for(vehicle="car")
    wrong = [(0.0, 2.9), (20.0, 30.0)]  # really at rest only until 3 s
    for speeds in (reference_speeds(log.gnss, log.gnss.usable(), None),
                   reference_speeds(None, None, log.odometry)):
        zupt, zaru = stationary_updates(log.imu, wrong, cfg.aiding, 1e-4, speeds)
        assert zupt.time_s.max() < 3.0 and len(zaru) == len(zupt) > 5


def test_non_positive_aiding_rate_is_a_one_line_error():
    cfg = config_for(zupt_rate_hz=0.0)
    with pytest.raises(InsprocError, match="zupt_rate_hz must be positive"):
        aiding_measurements(Log("x", "x"), cfg, em.StateLayout())


# ---------------------------------------------------------------- on simulated truth

def _drive(seed, preset="industrial"):
    return simulate(drive(), np.random.default_rng(seed), imu_preset=preset)


def _outage_error(sim, cfg, outage, stationary=(), seed=0):
    run, sel, rows, setup = run_filter(sim, cfg, outages=[outage], stationary=stationary,
                                       rng=np.random.default_rng(seed + 100))
    pos_err, vel_err, pos_sig, vel_sig = errors(sim, run, sel, rows)
    t = run.epoch_time_s[sel]
    inside = (t >= outage[0]) & (t < outage[0] + outage[1])
    return run, pos_err[inside], vel_err[inside], pos_sig[inside], vel_sig[inside]


def test_simulated_drive_has_no_sideslip():
    """The NHC and odometry tests rely on the truth satisfying the constraints."""
    sim = _drive(0)
    v_b = body_velocity(sim.truth)
    assert np.abs(v_b[:, 1:]).max() < 1e-3
    assert v_b[:, 0].max() == pytest.approx(10.0, abs=0.01)


def test_baro_bounds_vertical_error_through_a_gnss_outage():
    for seed in range(2):
        sim = _drive(seed, "consumer")
        without = _outage_error(sim, config_for("consumer", baro=False, odometry=False), OUTAGE,
                                seed=seed)
        run, pos_err, _, pos_sig, _ = _outage_error(sim, config_for("consumer", odometry=False),
                                                    OUTAGE, seed=seed)
        down_with, down_without = np.abs(pos_err[:, 2]), np.abs(without[1][:, 2])
        assert down_with.max() < 0.25 * down_without.max(), (down_with.max(), down_without.max())
        assert down_with.max() < 1.5
        assert np.all(down_with < 3 * pos_sig[:, 2])
        assert run.stats["updates"]["baro"]["rejected"] <= 2
        # the bias state found the simulated offset
        k = run.layout.aux_index("baro_bias") - run.layout.n_imu
        assert run.store.aux[-1, k] == pytest.approx(sim.baro_offset_m, abs=1.0)


def test_baro_scale_state_keeps_a_descent_through_an_outage_on_height():
    """Climb 200 m with GNSS, then descend 100 m in a 60 s GNSS outage, with a baro whose
    height changes are 3 % too large: the bias alone leaves the baro 3 m off at the bottom;
    the scale state, learnt during the climb, keeps the vertical error well below that."""
    outage = (186.0, 60.0)
    for seed in range(2):
        s = simulate(climb(), np.random.default_rng(seed), imu_preset="consumer",
                     baro_scale=0.03)
        down = {}
        for with_scale in (False, True):
            cfg = config_for("consumer", odometry=False, baro_scale=with_scale)
            run, pos_err, _, pos_sig, _ = _outage_error(s, cfg, outage, seed=seed)
            down[with_scale] = np.abs(pos_err[:, 2]).max()
            assert np.all(np.abs(pos_err[:, 2]) < 3 * pos_sig[:, 2])
        assert down[True] < 0.5 * down[False] and down[False] > 2.0, down
        # the scale state found the simulated 3 %
        k = run.layout.aux_index("baro_scale")
        i0 = np.searchsorted(run.epoch_time_s, outage[0])
        sigma = np.sqrt(run.store.p_post[i0, k, k])
        assert sigma < 0.02 and abs(run.store.aux[i0, k - run.layout.n_imu] - 0.03) < 3 * sigma


def test_zupt_bounds_a_stationary_drift_without_gnss():
    sim = simulate(still(), np.random.default_rng(3), imu_preset="consumer")
    outage, periods = (30.0, 120.0), [(0.0, 150.0)]
    off = config_for("consumer", zupt=False, zaru=False, baro=False, odometry=False)
    on = config_for("consumer", baro=False, odometry=False)
    _, pos_off, vel_off, _, _ = _outage_error(sim, off, outage, periods)
    run, pos_on, vel_on, pos_sig, vel_sig = _outage_error(sim, on, outage, periods)
    horiz_on, horiz_off = np.hypot(*pos_on[:, :2].T), np.hypot(*pos_off[:, :2].T)
    assert horiz_off.max() > 20.0  # a consumer IMU alone runs away within two minutes
    assert horiz_on.max() < 0.5 and horiz_on.max() < 0.01 * horiz_off.max()
    assert np.abs(vel_on).max() < 0.05
    assert np.all(np.abs(pos_on) < 3 * pos_sig) and np.all(np.abs(vel_on) < 3 * vel_sig)
    assert run.stats["updates"]["zupt"]["used"] > 500
    assert run.stats["updates"]["zaru"]["rejected"] <= 2


def test_nhc_reduces_a_ground_vehicles_outage_drift():
    for seed in range(2):
        sim = _drive(seed)
        _, pos_off, _, _, _ = _outage_error(sim, config_for(baro=False, odometry=False),
                                            OUTAGE, seed=seed)
        run, pos_on, _, pos_sig, _ = _outage_error(
            sim, config_for(vehicle="car", baro=False, odometry=False), OUTAGE, seed=seed)
        horiz_on, horiz_off = np.hypot(*pos_on[:, :2].T), np.hypot(*pos_off[:, :2].T)
        assert horiz_on.max() < 0.3 * horiz_off.max(), (horiz_on.max(), horiz_off.max())
        assert np.all(np.abs(pos_on[:, :2]) < 3 * pos_sig[:, :2])
        assert run.stats["updates"]["nhc"]["rejected"] <= 3


def test_odometer_scale_converges_to_the_simulated_scale():
    sim = _drive(5)
    run, *_ = _outage_error(sim, config_for(vehicle="car", baro=False), OUTAGE)
    k = run.layout.aux_index("odometry_scale")
    sigma = np.sqrt(run.store.p_post[-1, k, k])
    estimate = run.store.aux[-1, k - run.layout.n_imu]
    assert sigma < 0.003  # well below the prior of 0.05
    assert abs(estimate - sim.odo_scale) < 3 * sigma, (estimate, sim.odo_scale, sigma)
    # and with the sign of the scale model flipped (odometer reading low) it follows too
    low = simulate(drive(), np.random.default_rng(6), odo_scale=-0.04)
    run, *_ = _outage_error(low, config_for(vehicle="car", baro=False), OUTAGE)
    assert abs(run.store.aux[-1, k - run.layout.n_imu] + 0.04) < 3 * np.sqrt(
        run.store.p_post[-1, k, k])


def test_nhc_with_a_mounting_yaw_needs_it_configured():
    """The same drive with the IMU turned 3 degrees in yaw on the vehicle: with the mounting
    configured, NHC gives the same solution as for an aligned IMU; ignoring the mounting makes
    the constraint wrong by 0.5 m/s of lateral velocity and the outage drift grows."""
    sim = _drive(7)
    cfg = dict(vehicle="car", baro=False, odometry=False)
    _, pos_aligned, _, _, _ = _outage_error(sim, config_for(**cfg), OUTAGE)
    mount = np.radians(3.0)
    rot = attitude.rotation_from_euler([0.0, 0.0, mount])  # IMU body -> vehicle frame
    imu = sim.log.imu
    turned = dataclasses.replace(imu, gyro=rot.inv().apply(imu.gyro),
                                 accel=rot.inv().apply(imu.accel))
    sim_t = dataclasses.replace(sim, log=dataclasses.replace(sim.log, imu=turned),
                                truth=sim.truth.copy())
    sim_t.truth[:, 6:10] = attitude.quat_from_rotation(
        attitude.rotation_from_quat(sim.truth[:, 6:10]) * rot)
    _, pos_right, _, _, _ = _outage_error(sim_t, config_for(**cfg, mount_yaw=mount), OUTAGE)
    _, pos_wrong, _, _, _ = _outage_error(sim_t, config_for(**cfg), OUTAGE)
    drift = {k: np.hypot(*p[:, :2].T).max() for k, p in
             (("aligned", pos_aligned), ("right", pos_right), ("wrong", pos_wrong))}
    assert drift["right"] == pytest.approx(drift["aligned"], rel=0.01, abs=0.01), drift
    assert drift["wrong"] > 3 * drift["right"], drift


def test_magnetometer_heading_holds_a_standing_vehicles_heading():
    """A vehicle standing (or hovering) for 10 minutes with a consumer IMU: GNSS cannot show
    its heading; the magnetometer, with the World Magnetic Model declination, does."""
    import datetime as dt

    from insproc import sim
    from insproc.config import IMU_PRESETS
    from insproc.estimation.heading import magnetic_model
    from insproc.nav.attitude import wrap_angle
    from insproc.pipeline import SolveOptions, solve

    traj = sim.stationary(600.0, yaw=np.radians(60.0))
    sigmas = {}
    for mag_on in (False, True):
        log = sim.simulate(traj, IMU_PRESETS["consumer"], imu_rate_hz=100.0, gnss_rate_hz=5.0,
                           seed=3)
        when = dt.datetime(2026, 6, 1, tzinfo=dt.timezone.utc)
        log.metadata["start_utc"] = when
        field, _, _, _ = magnetic_model(log.gnss.lla[0], when)
        log.mag = sim.simulate_mag(sim.Kinematics(traj), 10.0, np.random.default_rng(3),
                                   field_ned_t=field)
        cfg = load_config(None, "consumer", "multirotor")
        cfg.aiding.mag_heading = mag_on
        cfg.filter.smooth = False
        result = solve(log, cfg, SolveOptions(initial_yaw=np.radians(65.0),
                                              initial_yaw_sigma=np.radians(10.0)))
        fwd = result.forward
        k = np.clip(np.searchsorted(log.truth.time_s, fwd.time_s), 0, len(log.truth) - 1)
        err = wrap_angle(fwd.euler[:, 2] - log.truth.euler[k, 2])
        sigmas[mag_on] = fwd.euler_sigma[-1, 2]
        if mag_on:
            assert result.stats["updates"]["mag_heading"]["used"] > 1000
            late = slice(len(err) // 2, None)
            assert np.all(np.abs(err[late]) < 3 * fwd.euler_sigma[late, 2])
            assert np.degrees(np.abs(err[late]).max()) < 3.0
    assert sigmas[True] < 0.6 * sigmas[False]


def test_nhc_at_the_rear_axle_of_a_car_with_the_imu_ahead_of_it():
    """A car on the racetrack with the IMU 1.5 m ahead of the rear axle: the IMU slides 0.4 m/s
    sideways in the turns while the axle does not. With the lever arm configured, NHC sees
    consistent innovations in the turns and bounds the outage drift; without it the turns
    contradict the constraint and the drift is several times larger."""
    from insproc import sim

    outage = (100.0, 60.0)
    s = simulate(sim.offset_point(sim.racetrack(200.0, wait_s=10.0), (1.5, 0.0, 0.0)),
                 np.random.default_rng(0))
    tr = s.log.truth
    yaw_rate = np.gradient(np.unwrap(tr.euler[:, 2]), tr.time_s)
    out = {}
    for name, arm in (("with", [-1.5, 0.0, 0.0]), ("without", [0.0, 0.0, 0.0])):
        cfg = config_for(vehicle="car", baro=False, odometry=False,
                         nhc_lever_arm_m=np.array(arm))
        run, pos_err, _, pos_sig, _ = _outage_error(s, cfg, outage)
        rec = run.innovations["nhc"]
        turn = np.abs(np.interp(rec.time_s, tr.time_s, yaw_rate)) > 0.1
        assert turn.sum() > 100
        out[name] = {"drift": np.hypot(*pos_err[:, :2].T).max(), "nis_turn": rec.nis[turn].mean(),
                     "consistent": bool(np.all(np.abs(pos_err[:, :2]) < 3 * pos_sig[:, :2]))}
    # NHC sigma (0.1 m/s) covers road roughness the simulation lacks, so the NIS is small
    assert out["with"]["nis_turn"] < 0.5 and out["without"]["nis_turn"] > 2.0, out
    assert out["with"]["nis_turn"] < 0.1 * out["without"]["nis_turn"], out
    assert out["with"]["drift"] < 0.3 * out["without"]["drift"], out
    assert out["with"]["consistent"], out


def _standing_with_mag(field_ned, disturbed=None, dip_change=0.0, seconds=120.0):
    """A vehicle standing (heading 60 deg) with a 10 Hz magnetometer; inside ``disturbed``
    ((start, end) s) the field's dip is turned by ``dip_change`` (rad), strength unchanged."""
    import datetime as dt

    from insproc import sim
    from insproc.config import IMU_PRESETS

    traj = sim.stationary(seconds, yaw=np.radians(60.0))
    log = sim.simulate(traj, IMU_PRESETS["consumer"], imu_rate_hz=100.0, gnss_rate_hz=5.0,
                       seed=3)
    log.metadata["start_utc"] = dt.datetime(2026, 6, 1, tzinfo=dt.timezone.utc)
    kin = sim.Kinematics(traj)
    log.mag = sim.simulate_mag(kin, 10.0, np.random.default_rng(3), field_ned_t=field_ned)
    if disturbed is not None:
        h, down = np.hypot(*field_ned[:2]), field_ned[2]
        dip = np.arctan2(down, h) + dip_change
        strength, az = np.linalg.norm(field_ned), np.arctan2(field_ned[1], field_ned[0])
        turned = strength * np.array([np.cos(dip) * np.cos(az), np.cos(dip) * np.sin(az),
                                      np.sin(dip)])
        other = sim.simulate_mag(kin, 10.0, np.random.default_rng(4), field_ned_t=turned)
        inside = (log.mag.time_s >= disturbed[0]) & (log.mag.time_s < disturbed[1])
        log.mag.field_t[inside] = other.field_t[inside]
    return log


def test_magnetometer_inclination_check_drops_a_dip_disturbance():
    """30 s with the field's dip turned by 20 degrees at the same strength: the strength test
    passes them, the inclination test drops them (and only them)."""
    import datetime as dt

    from insproc.estimation.aiding import mag_heading_measurements
    from insproc.estimation.heading import magnetic_model

    field, _, _, _ = magnetic_model(np.array([np.radians(47.4), np.radians(8.5), 500.0]),
                                    dt.datetime(2026, 6, 1, tzinfo=dt.timezone.utc))
    cfg = load_config(None, "consumer", "multirotor").aiding
    log = _standing_with_mag(field, (40.0, 70.0), np.radians(-20.0))
    warnings = []
    (m,), info = mag_heading_measurements(log, cfg, warnings)
    assert info["disturbed_samples"] == 0  # same strength
    assert info["inclination_rejected_samples"] == pytest.approx(300, abs=3)
    assert info["inclination_checked_samples"] > 1100
    assert not np.any((m.time_s > 40.5) & (m.time_s < 69.5))
    assert len(m) == pytest.approx(90 * 2, abs=3) and not warnings
    # a tolerance wider than the disturbance lets it through
    wide = dataclasses.replace(cfg, mag_inclination_tolerance_rad=np.radians(25.0))
    (m_wide,), info = mag_heading_measurements(log, wide, [])
    assert info["inclination_rejected_samples"] == 0 and len(m_wide) > len(m) + 55


def test_magnetometer_with_a_wrong_inclination_throughout_is_switched_off():
    """A compass whose calibration is off disagrees with the model's dip everywhere: one
    warning, no magnetic heading updates. The VTOL sample log is such a case (its field is
    ~83 deg off the model's inclination)."""
    from pathlib import Path

    from insproc.estimation.aiding import mag_heading_measurements
    from insproc.readers import read_log

    cfg = load_config(None, "consumer", "multirotor").aiding
    field = np.array([21.5e-6, 0.8e-6, 43.0e-6])
    log = _standing_with_mag(field, (0.0, 200.0), np.radians(40.0), seconds=30.0)
    warnings = []
    m, info = mag_heading_measurements(log, cfg, warnings)
    assert m == [] and info["off"]
    (w,) = [w for w in warnings if "inclination" in w]
    assert "compass calibration is off" in w and "mag_heading = false" in w and "\n" not in w
    log = read_log(Path(__file__).resolve().parents[1] / "sample_logs" / "vtol-cubeorange-short.ulg")
    warnings = []
    m, info = mag_heading_measurements(log, cfg, warnings)
    assert m == [] and info["inclination_rejected_samples"] == info["inclination_checked_samples"]
    (w,) = [w for w in warnings if "inclination" in w]
    assert "-83 deg off" in w
