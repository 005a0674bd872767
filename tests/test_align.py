"""Alignment on simulated logs with known truth (the simulator is built here, not imported)."""

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from insproc.config import G0, IMU_PRESETS
from insproc.errors import InsprocError
from insproc.estimation.align import Alignment, align, format_alignment
from insproc.estimation.heading import magnetic_model
from insproc.estimation.imu_noise import allan_deviation, fit_allan
from insproc.estimation.stationary import detect_stationary
from insproc.log import GnssData, ImuData, Log, MagData, Trajectory
from insproc.nav import earth
from insproc.nav.attitude import rotation_from_euler, wrap_angle

DEG = math.pi / 180.0
LLA0 = np.array([47.37 * DEG, 8.54 * DEG, 420.0])


def _noise(rng, n, density, rate):
    """White noise of the given density (unit*sqrt(s)) sampled at ``rate`` Hz."""
    return rng.standard_normal((n, 3)) * density * math.sqrt(rate)


def static_imu(rng, euler, model, duration, rate=100.0, t0=0.0, lla=LLA0, bias_scale=1.0):
    """IMU at rest at attitude ``euler``: f_b = -C_bn g_n + b_a + noise, w = C_bn w_ie + b_g + noise.

    Returns (ImuData, gyro bias, accel bias)."""
    n = int(duration * rate)
    t = t0 + np.arange(n) / rate
    c_nb = rotation_from_euler(euler).as_matrix()
    g = earth.gravity(lla[0], lla[2])
    b_g = rng.standard_normal(3) * model.gyro_bias_sigma * bias_scale
    b_a = rng.standard_normal(3) * model.accel_bias_sigma * bias_scale
    f = c_nb.T @ np.array([0.0, 0.0, -g]) + b_a + _noise(rng, n, model.accel_vrw, rate)
    w = c_nb.T @ np.asarray(earth.earth_rate_ned(lla[0])) + b_g + _noise(rng, n, model.gyro_arw,
                                                                          rate)
    return ImuData(t, w, f), b_g, b_a


def static_gnss(t0, t1, lla=LLA0, rate=5.0):
    t = np.arange(t0, t1, 1.0 / rate)
    return GnssData(time_s=t, lla=np.tile(lla, (len(t), 1)), vel_ned=np.zeros((len(t), 3)),
                    vel_sigma_ned=np.full((len(t), 3), 0.1), fix_type=np.full(len(t), 3))


def static_log(seed, preset, euler_deg, duration):
    """A Log at rest with GNSS: (log, model, truth euler rad, gyro bias, accel bias)."""
    rng = np.random.default_rng(seed)
    model = IMU_PRESETS[preset]
    truth = np.array(euler_deg) * DEG
    imu, b_g, b_a = static_imu(rng, truth, model, duration)
    log = Log(source="sim", format="sim", imu=imu, gnss=static_gnss(0, duration))
    return log, model, truth, b_g, b_a


def moving_log(rng, model, duration, yaw_fn, vel_fn, rate=100.0, gnss_rate=5.0, vel_noise=0.05):
    """A level vehicle following velocity ``vel_fn(t)`` (NED, m/s) with heading ``yaw_fn(t)``.

    Kinematics: a_n = dv/dt, f_b = C_bn (a_n - g_n), w_b = C_bn (w_ie + [0, 0, dyaw/dt]);
    Coriolis and transport rate are left out (well below the sensor noise here).
    Returns (Log, truth yaw function)."""
    n = int(duration * rate)
    t = np.arange(n) / rate
    vel = vel_fn(t)
    acc = np.gradient(vel, t, axis=0)
    yaw = yaw_fn(t)
    yaw_rate = np.gradient(np.unwrap(yaw), t)
    c_nb = rotation_from_euler(np.stack([np.zeros(n), np.zeros(n), yaw], axis=1)).as_matrix()
    g = earth.gravity(LLA0[0], LLA0[2])
    f_n = acc - np.array([0.0, 0.0, g])
    w_n = np.asarray(earth.earth_rate_ned(LLA0[0]))[None, :] + np.outer(yaw_rate, [0, 0, 1.0])
    b_g = rng.standard_normal(3) * model.gyro_bias_sigma
    b_a = rng.standard_normal(3) * model.accel_bias_sigma
    f_b = np.einsum("nji,nj->ni", c_nb, f_n) + b_a + _noise(rng, n, model.accel_vrw, rate)
    w_b = np.einsum("nji,nj->ni", c_nb, w_n) + b_g + _noise(rng, n, model.gyro_arw, rate)
    imu = ImuData(t, w_b, f_b)
    pos = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (vel[1:] + vel[:-1]) / rate, axis=0)])
    step = int(rate / gnss_rate)
    idx = np.arange(0, n, step)
    lla = earth.ned_to_lla(pos[idx], LLA0)
    gv = vel[idx] + rng.standard_normal((len(idx), 3)) * vel_noise
    gnss = GnssData(time_s=t[idx], lla=lla, vel_ned=gv, vel_sigma_ned=np.full((len(idx), 3), 0.1),
                    fix_type=np.full(len(idx), 3))
    return Log(source="sim", format="sim", imu=imu, gnss=gnss)


def _check_within(est, truth, sigma, k=3.0):
    err = float(wrap_angle(est - truth))
    assert abs(err) <= k * sigma, f"error {math.degrees(err):.3f} deg > {k} sigma " \
                                  f"({math.degrees(sigma):.3f} deg)"
    return err


# --- levelling ---------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", [1, 2, 3])
def test_levelling_within_accel_bias(seed):
    log, model, truth, b_g, b_a = static_log(seed, "consumer", [3.0, -2.0, 40.0], 30.0)
    al = align(log, model, initial_yaw=truth[2], initial_yaw_sigma=1 * DEG)
    # the roll/pitch sigma is dominated by the unobservable accel bias over gravity
    expected = model.accel_bias_sigma / G0
    assert 0.98 * expected <= al.euler_sigma[0] < 1.2 * expected
    _check_within(al.euler[0], truth[0], al.euler_sigma[0])
    _check_within(al.euler[1], truth[1], al.euler_sigma[1])
    # the error is the accel bias tilt, reproduced to the noise level
    c_nb = rotation_from_euler(truth).as_matrix()
    f = c_nb.T @ np.array([0, 0, -earth.gravity(LLA0[0], LLA0[2])]) + b_a
    roll_b = math.atan2(-f[1], -f[2])
    assert abs(al.euler[0] - roll_b) < 0.01 * DEG
    assert al.stationary and al.heading_source == "user"
    assert al.window is not None and al.window[1] - al.window[0] > 25.0
    # gyro bias with the Earth rate removed, to the noise of the mean
    assert np.all(np.abs(al.gyro_bias - b_g) < 4 * al.gyro_bias_sigma + 1e-9)
    # accel bias: its component along gravity (|f| - g) is found, to the scale-factor level;
    # across gravity it is indistinguishable from tilt and keeps the preset's sigma
    u = f / np.linalg.norm(f)
    along_sigma = float(np.sqrt(np.sum((al.accel_bias_sigma * u) ** 2)))
    assert along_sigma < 0.5 * model.accel_bias_sigma
    assert abs(al.accel_bias @ u - b_a @ u) < 3 * along_sigma
    assert abs(al.accel_bias_sigma[0] - model.accel_bias_sigma) < 0.01 * model.accel_bias_sigma


# --- magnetometer ----------------------------------------------------------------------------

def test_mag_heading_after_declination():
    rng = np.random.default_rng(7)
    model = IMU_PRESETS["industrial"]  # small accel bias: tilt leaks into heading by tan(I)
    truth = np.array([1.0, 2.0, -120.0]) * DEG
    imu, _, _ = static_imu(rng, truth, model, 20.0)
    import datetime
    when = datetime.datetime(2026, 6, 1, tzinfo=datetime.timezone.utc)
    f_ned, decl, _, _ = magnetic_model(LLA0, when)
    assert abs(decl) > 2.0 * DEG  # declination in Zurich is ~+3.5 deg: the test would notice it
    c_nb = rotation_from_euler(truth).as_matrix()
    t_m = np.arange(0.0, 20.0, 0.1)
    m_b = (c_nb.T @ f_ned)[None, :] + rng.standard_normal((len(t_m), 3)) * 0.3e-6
    log = Log(source="sim", format="sim", imu=imu, gnss=static_gnss(0, 20),
              mag=MagData(t_m, m_b, calibrated=True), metadata={"start_utc": when.isoformat()})
    al = align(log, model)
    assert al.heading_source == "mag"
    err = _check_within(al.euler[2], truth[2], al.euler_sigma[2])
    # without the declination the error would be the declination itself
    assert abs(err) < 0.5 * abs(decl)
    assert al.euler_sigma[2] < 5 * DEG
    assert not any("magnetometer disagrees" in w for w in al.warnings)


def test_mag_field_mismatch_warns():
    rng = np.random.default_rng(8)
    model = IMU_PRESETS["consumer"]
    imu, _, _ = static_imu(rng, np.zeros(3), model, 10.0)
    t_m = np.arange(0.0, 10.0, 0.1)
    m_b = np.tile([150e-6, 0.0, 40e-6], (len(t_m), 1))  # three times the Earth's field
    log = Log(source="sim", format="sim", imu=imu, gnss=static_gnss(0, 10),
              mag=MagData(t_m, m_b), metadata={"start_utc": "2026-06-01T00:00:00Z"})
    al = align(log, model)
    assert any("magnetometer disagrees" in w and "uT" in w for w in al.warnings)


# --- gyrocompassing ------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", [11, 12])
def test_gyrocompass_tactical(seed):
    log, model, truth, _, _ = static_log(seed, "tactical", [0.5, -1.0, 70.0], 120.0)
    al = align(log, model)
    assert al.heading_source == "gyrocompass"
    assert al.euler_sigma[2] < 10 * DEG
    _check_within(al.euler[2], truth[2], al.euler_sigma[2])
    # the window is longer than 60 s: Allan-fitted ARW near the simulated one
    assert al.gyro_arw_rad_sqrt_s == pytest.approx(model.gyro_arw, rel=0.2)
    assert al.accel_vrw_m_s_sqrt_s == pytest.approx(model.accel_vrw, rel=0.2)


def test_gyrocompass_refused_for_consumer_mems():
    rng = np.random.default_rng(5)
    model = IMU_PRESETS["consumer"]
    imu, _, _ = static_imu(rng, np.array([0, 0, 1.0]), model, 60.0)
    log = Log(source="sim.csv", format="sim", imu=imu, gnss=static_gnss(0, 60))
    with pytest.raises(InsprocError) as exc:
        align(log, model, heading_source="gyrocompass")
    msg = str(exc.value)
    assert "gyrocompassing would give a heading sigma" in msg and "deg/h" in msg
    assert "--initial-yaw" in msg and "\n" not in msg
    # auto: nothing else available either (no mag, no motion): one line naming the fix
    with pytest.raises(InsprocError, match="--initial-yaw"):
        align(log, model)


# --- in motion -------------------------------------------------------------------------------

def _accelerate_and_turn(t, course0=30 * DEG):
    """Accelerate for 10 s to 8 m/s along course0, then a slow S-turn."""
    speed = np.minimum(t, 10.0) * 0.8
    course = course0 + 20 * DEG * np.sin(np.maximum(t - 10.0, 0.0) * 2 * np.pi / 20.0)
    return course, np.stack([speed * np.cos(course), speed * np.sin(course), 0 * t], axis=1)


@pytest.mark.parametrize("offset_deg", [0.0, 90.0, -135.0])
@pytest.mark.parametrize("preset", ["industrial", "consumer"])
def test_in_motion_heading_without_stationary_period(offset_deg, preset):
    """Starts moving at once (no stationary period); the nose points ``offset_deg`` from the
    course (90: a vehicle that moves sideways). With consumer gyros and no window to measure
    their bias the tilt drifts while accelerating; the filter's tilt states must cover it."""
    rng = np.random.default_rng(21)
    model = IMU_PRESETS[preset]
    offset = offset_deg * DEG
    dur = 40.0

    def vel_fn(t):
        return _accelerate_and_turn(t + 0.5)[1]

    def yaw_fn(t):
        return wrap_angle(_accelerate_and_turn(t + 0.5)[0] - offset)

    log = moving_log(rng, model, dur, yaw_fn, vel_fn)
    assert detect_stationary(log.imu, log.gnss) == []
    al = align(log, model)
    assert al.heading_source == "motion" and not al.stationary and al.window is None
    truth = float(yaw_fn(np.array([al.time_s]))[0])
    err = _check_within(al.euler[2], truth, al.euler_sigma[2])
    if preset == "industrial":
        assert abs(err) < 3 * DEG and al.euler_sigma[2] <= 5 * DEG
    else:
        assert al.euler_sigma[2] < 10 * DEG  # and within 3 sigma, checked above
    assert abs(al.euler[0]) < 4 * DEG and abs(al.euler[1]) < 4 * DEG
    assert np.linalg.norm(al.vel_ned[:2] - vel_fn(np.array([al.time_s]))[0, :2]) < 0.5


def test_in_motion_after_stationary_window_consumer():
    """At rest 10 s (consumer gyros cannot gyrocompass), then drives off sideways."""
    rng = np.random.default_rng(4)
    model = IMU_PRESETS["consumer"]

    def vel_fn(t):
        return _accelerate_and_turn(np.maximum(t - 10.0, 0.0), 200 * DEG)[1] * (t >= 10)[:, None]

    def yaw_fn(t):
        return wrap_angle(_accelerate_and_turn(np.maximum(t - 10.0, 0.0), 200 * DEG)[0] - 90 * DEG)

    log = moving_log(rng, model, 40.0, yaw_fn, vel_fn)
    al = align(log, model)
    assert al.window is not None and al.window[1] < 10.5
    assert al.heading_source == "motion" and not al.stationary
    assert "gyrocompass" in al.heading_note  # says why the static sources were not used
    truth = float(yaw_fn(np.array([al.time_s]))[0])
    _check_within(al.euler[2], truth, al.euler_sigma[2])


def test_no_stationary_and_no_motion_is_a_clear_error():
    rng = np.random.default_rng(3)
    n = 2000
    t = np.arange(n) / 100.0
    # tumbling by hand for the whole log, no GNSS
    w = rng.standard_normal((n, 3)) * 1.0
    f = np.array([0, 0, -9.81]) + rng.standard_normal((n, 3)) * 3.0
    log = Log(source="x.bin", format="sim", imu=ImuData(t, w, f))
    with pytest.raises(InsprocError, match="no stationary period.*--initial-yaw"):
        align(log, IMU_PRESETS["consumer"])
    with pytest.raises(InsprocError, match="no IMU"):
        align(Log(source="x.bin", format="sim"), IMU_PRESETS["consumer"])


# --- stationary detection --------------------------------------------------------------------

def test_detect_stationary_handled_then_still():
    rng = np.random.default_rng(9)
    model = IMU_PRESETS["consumer"]
    rate = 200.0
    imu, _, _ = static_imu(rng, np.array([0.0, 0.0, 0.3]), model, 45.0, rate=rate)
    handled = imu.time_s < 15.0
    k = int(handled.sum())
    # handling: smooth random rotations (~0.5 rad/s) and accelerations (~1 m/s^2)
    kern = np.ones(40) / 40
    for arr, amp in ((imu.gyro, 2.0), (imu.accel, 4.0)):
        for ax in range(3):
            arr[:k, ax] += np.convolve(rng.standard_normal(k) * amp, kern, mode="same")
    periods = detect_stationary(imu)
    assert len(periods) == 1
    p = periods[0]
    assert 15.0 <= p.start_s < 16.0 and p.end_s > 44.0
    assert 0.5 < p.confidence <= 1.0
    # with GNSS confirming, confidence goes up
    p2 = detect_stationary(imu, static_gnss(0, 45))[0]
    assert p2.confidence >= p.confidence
    # GNSS speed marks motion even when the IMU looks still (constant velocity)
    g = static_gnss(0, 45)
    g.vel_ned[(g.time_s > 30) & (g.time_s < 35), 0] = 5.0
    starts = [q.start_s for q in detect_stationary(imu, g)]
    assert len(starts) == 2 and 34.9 <= starts[1] < 36.0


def test_detect_stationary_scales_to_the_imu_noise():
    """The same small motion is found on a quiet IMU and ignored... nowhere: thresholds scale."""
    rng = np.random.default_rng(10)
    for preset in ("navigation", "consumer"):
        model = IMU_PRESETS[preset]
        imu, _, _ = static_imu(rng, np.zeros(3), model, 30.0)
        # a rotation of 20 times the gyro noise in 10..12 s
        sel = (imu.time_s > 10) & (imu.time_s < 12)
        imu.gyro[sel, 2] += 20 * model.gyro_arw * math.sqrt(100.0)
        periods = detect_stationary(imu)
        assert len(periods) == 2, preset
        assert periods[0].end_s < 10.0 and periods[1].start_s > 12.0


def test_detect_stationary_on_one_hour_400hz():
    """An hour of consumer data with a 100 s rotation in the middle: two rest periods (speed is
    a benchmark matter: benchmarks, not tests, time things)."""
    rng = np.random.default_rng(0)
    model = IMU_PRESETS["consumer"]
    imu, _, _ = static_imu(rng, np.zeros(3), model, 3600.0, rate=400.0)
    sel = (imu.time_s > 1000) & (imu.time_s < 1100)
    imu.gyro[sel] += 0.5
    periods = detect_stationary(imu)
    assert len(periods) == 2


# --- noise figures ---------------------------------------------------------------------------

def test_allan_deviation_white_noise_and_bias_instability():
    rng = np.random.default_rng(1)
    rate, n = 100.0, 100_000
    density = 1e-3
    x = rng.standard_normal(n) * density * math.sqrt(rate)
    tau, adev = allan_deviation(x, 1.0 / rate)
    n_fit, _ = fit_allan(tau, adev)
    assert n_fit == pytest.approx(density, rel=0.1)
    # at tau = 1 s the Allan deviation of white noise equals the density
    assert np.interp(1.0, tau, adev) == pytest.approx(density, rel=0.1)


def test_preset_mismatch_and_units_warnings():
    rng = np.random.default_rng(2)
    model = IMU_PRESETS["navigation"]  # claims a far better IMU than the data
    imu, _, _ = static_imu(rng, np.array([90.0, 0.0, 0.0]) * DEG, IMU_PRESETS["consumer"], 20.0,
                           bias_scale=0.0)
    log = Log(source="sim", format="sim", imu=imu, gnss=static_gnss(0, 20))
    al = align(log, model, initial_yaw=0.0)
    text = " ".join(al.warnings)
    assert "gyro ARW" in text and "optimistic" in text
    assert "--imu-rotation 90,0,0" in text
    imu.accel *= 1000.0 / G0  # mg
    al = align(log, model, initial_yaw=0.0)
    assert any("mg" in w for w in al.warnings)


# --- checks against the onboard estimator and the first motion --------------------------------

def test_reference_difference_and_first_motion_check():
    rng = np.random.default_rng(6)
    model = IMU_PRESETS["consumer"]

    def vel_fn(t):
        s = np.clip(t - 10.0, 0, 5) * 1.0
        return np.stack([0 * t, s, 0 * t], axis=1)  # drives east from t = 10 s

    def yaw_fn(t):
        return np.full_like(t, 90 * DEG)

    log = moving_log(rng, model, 20.0, yaw_fn, vel_fn)
    tr = np.arange(0, 20, 0.1)
    log.reference = Trajectory(tr, euler=np.tile([0.01, -0.02, 89 * DEG], (len(tr), 1)),
                               name="ATT")
    al = align(log, model, initial_yaw=90 * DEG)
    rd = al.reference_difference
    assert rd["source"] == "ATT"
    assert rd["yaw_deg"] == pytest.approx(1.0, abs=1e-6)
    assert not any("GNSS course" in w for w in al.warnings)
    al = align(log, model, initial_yaw=-90 * DEG)  # contradicted by the first motion
    assert any("first GNSS course" in w and "180" in w for w in al.warnings)


# --- JSON and CLI ----------------------------------------------------------------------------

def test_json_round_trip():
    rng = np.random.default_rng(12)
    model = IMU_PRESETS["tactical"]
    imu, _, _ = static_imu(rng, np.array([1.0, 2.0, 3.0]) * DEG, model, 70.0)
    al = align(Log(source="s", format="s", imu=imu, gnss=static_gnss(0, 70)), model)
    d = json.loads(json.dumps(al.to_json_dict()))
    for key in ("time_s", "roll_deg", "pitch_deg", "yaw_deg", "sigma_roll_deg", "sigma_pitch_deg",
                "sigma_yaw_deg", "heading_source", "stationary_periods", "gyro_bias_rad_s",
                "accel_bias_m_s2", "gyro_arw_rad_sqrt_s", "accel_vrw_m_s_sqrt_s"):
        assert key in d
    back = Alignment.from_json_dict(d)
    assert back.time_s == al.time_s and back.heading_source == al.heading_source
    np.testing.assert_allclose(back.euler, al.euler, atol=1e-12)
    np.testing.assert_allclose(back.euler_sigma, al.euler_sigma, atol=1e-12)
    np.testing.assert_allclose(back.gyro_bias, al.gyro_bias)
    np.testing.assert_allclose(back.lla, al.lla, atol=1e-12)
    assert back.window == al.window and back.stationary == al.stationary
    assert [(p.start_s, p.end_s) for p in back.stationary_periods] == \
        [(p.start_s, p.end_s) for p in al.stationary_periods]
    assert back.gyro_bias_instability_rad_s == al.gyro_bias_instability_rad_s
    assert back.to_json_dict() == d
    with pytest.raises(InsprocError, match="lacks"):
        Alignment.from_json_dict({"time_s": 1.0})
    text = format_alignment(al)
    assert "gyrocompass" in text and "roll" in text and "deg/h" in text


def _write_csv_log(folder, imu, gnss):
    import pandas as pd
    pd.DataFrame({"time_s": imu.time_s,
                  **{f"gyro_{a}_rad_s": imu.gyro[:, i] for i, a in enumerate("xyz")},
                  **{f"accel_{a}_m_s2": imu.accel[:, i] for i, a in enumerate("xyz")}}
                 ).to_csv(folder / "imu.csv", index=False)
    pd.DataFrame({"time_s": gnss.time_s, "lat_deg": np.degrees(gnss.lla[:, 0]),
                  "lon_deg": np.degrees(gnss.lla[:, 1]), "alt_m": gnss.lla[:, 2],
                  "vn_m_s": gnss.vel_ned[:, 0], "ve_m_s": gnss.vel_ned[:, 1],
                  "vd_m_s": gnss.vel_ned[:, 2]}).to_csv(folder / "gnss.csv", index=False)


def test_cli_align(tmp_path):
    from insproc.cli import cli

    rng = np.random.default_rng(13)
    model = IMU_PRESETS["tactical"]
    truth = np.array([2.0, -1.0, 100.0]) * DEG
    imu, _, _ = static_imu(rng, truth, model, 90.0)
    _write_csv_log(tmp_path, imu, static_gnss(0, 90))
    runner = CliRunner()
    res = runner.invoke(cli, ["align", str(tmp_path), "--preset", "tactical", "--json"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.stdout)
    assert d["heading_source"] == "gyrocompass"
    assert abs(d["roll_deg"] - 2.0) < 3 * d["sigma_roll_deg"]
    out = tmp_path / "al.json"
    res = runner.invoke(cli, ["align", str(tmp_path), "--preset", "tactical", "-o", str(out),
                              "--initial-yaw", "95", "--initial-yaw-sigma", "2",
                              "--window", "10,60"])
    assert res.exit_code == 0, res.output
    assert "roll" in res.output  # the report is printed too
    d = json.loads(out.read_text())
    assert d["heading_source"] == "user" and d["yaw_deg"] == pytest.approx(95.0)
    assert d["sigma_yaw_deg"] == pytest.approx(2.0) and d["window_s"] == [10.0, 60.0]
    res = runner.invoke(cli, ["align", str(tmp_path), "--preset", "consumer",
                              "--heading-source", "gyrocompass"])
    assert res.exit_code == 2 and "gyrocompassing would give" in res.output
    res = runner.invoke(cli, ["align", str(tmp_path), "--window", "5"])
    assert res.exit_code == 2 and "--window" in res.output


def test_report_lists_many_periods_briefly():
    rng = np.random.default_rng(14)
    model = IMU_PRESETS["consumer"]
    imu, _, _ = static_imu(rng, np.zeros(3), model, 120.0)
    for k in range(1, 20):  # a bump every 6 s
        sel = (imu.time_s > 6 * k) & (imu.time_s < 6 * k + 0.5)
        imu.gyro[sel] += 0.3
    al = align(Log(source="s", format="s", imu=imu), model, initial_yaw=0.0)
    assert len(al.stationary_periods) == 20
    text = format_alignment(al)
    assert "... 8 more" in text and len(text.splitlines()) < 40
    assert len(al.to_json_dict()["stationary_periods"]) == 20


def test_detect_stationary_keeps_a_rest_period_whole_while_the_gyro_bias_wanders():
    """Consumer gyro biases drift by a fair part of a deg/s over minutes (Gauss-Markov, 360 deg/h
    over 300 s in the bundled simulated drive); its 30 s rest must not be cut into pieces."""
    from pathlib import Path

    from insproc.readers import read_log

    log = read_log(Path(__file__).resolve().parents[1] / "sample_logs" / "sim-racetrack")
    periods = detect_stationary(log.imu, log.gnss)
    assert periods[0].start_s < 1.0 and periods[0].end_s > 28.0, periods
    assert all(p.start_s < 30.5 for p in periods)


def test_course_over_ground_heading_for_a_wheeled_vehicle():
    """A car with a consumer IMU and no magnetometer: its nose points along its GNSS track."""
    from insproc import sim

    rng_seeds = [4, 5, 6]
    for seed in rng_seeds:
        log = sim.simulate(sim.racetrack(120.0, wait_s=20.0, yaw0=np.radians(35.0)),
                           IMU_PRESETS["consumer"], imu_rate_hz=100.0, gnss_rate_hz=5.0,
                           seed=seed)
        al = align(log, IMU_PRESETS["consumer"], heading_source="course")
        assert al.heading_source == "course"
        k = np.searchsorted(log.truth.time_s, al.time_s)
        err = float(wrap_angle(al.euler[2] - log.truth.euler[k, 2]))
        assert abs(err) < 3 * al.euler_sigma[2], (seed, np.degrees(err))
        assert al.euler_sigma[2] < np.radians(10.0)
        assert not al.stationary and np.linalg.norm(al.vel_ned) > 5.0


def test_husky_ground_robot_aligns_from_its_track():
    from pathlib import Path

    from insproc.readers import ReadOptions, read_log

    path = Path(__file__).parent / "data" / "husky-ros2-imu-navsatfix.zstd.mcap"
    log = read_log(path, ReadOptions(imu_rotation_deg=(90.0, 0.0, 0.0)))
    # no magnetometer, gentle motion: the bank cannot converge, but the nose follows the track
    # through the turns, so without a vehicle profile the course is taken with a wide crab sigma
    # and a warning (issue 10: no refusal when the log can show the heading)
    al = align(log, IMU_PRESETS["consumer"])
    assert al.heading_source == "course" and np.radians(8.0) < al.euler_sigma[2] < np.radians(15)
    assert any("--vehicle car|rover" in w for w in al.warnings)
    assert sum(c["chosen"] for c in al.candidates) == 1 and len(al.candidates) > 1
    al = align(log, IMU_PRESETS["consumer"], ground_vehicle=True)
    assert al.heading_source == "course"
    assert al.euler_sigma[2] < np.radians(10.0)
    assert "forward (odometry)" in al.heading_note
