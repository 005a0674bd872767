"""The long-log path holds each thing about once and gives the same numbers as before: the CSV
reader parses block by block, the window statistics and the IMU increments are computed a
block at a time, the epoch store's covariances are read a block at a time, and solution.mcap
is written one time window after another. Each is checked against the whole-array result."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader

from insproc.estimation import spill, stationary
from insproc.log import ImuData, Log
from insproc.nav.strapdown import imu_increments
from insproc.readers import csv as csv_reader
from insproc.writers import mcap as mcap_writer

from .synthetic import make_reference, make_run


def _window_stats_whole(x, win, hop):
    """The former one-shot version: cumulative sums of the whole array."""
    x = x - np.median(x[::hop], axis=0)
    starts = np.arange(0, len(x) - win + 1, hop)
    c1 = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)])
    c2 = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x * x, axis=0)])
    s1, s2 = c1[starts + win] - c1[starts], c2[starts + win] - c2[starts]
    mean = s1 / win
    return mean, np.maximum(s2 / win - mean * mean, 0.0) * win / max(win - 1, 1)


@pytest.mark.parametrize("n, win, hop", [(1000, 50, 12), (5003, 200, 50), (40, 5, 1)])
def test_window_stats_in_blocks_equals_one_cumulative_sum(monkeypatch, n, win, hop):
    monkeypatch.setattr(stationary, "RATE_BLOCK", 337)  # many blocks, odd boundaries
    x = np.random.default_rng(n).normal(size=(n, 3)) * 0.01 + [0.1, 2.0, -9.8]
    for got, want in zip(stationary.window_stats(x, win, hop), _window_stats_whole(x, win, hop)):
        assert np.array_equal(got, want)  # the same additions in the same order: bit-equal


def test_imu_increments_on_disk_equal_those_in_memory(monkeypatch):
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.0024, 0.0026, 5000))
    imu = ImuData(t, rng.normal(size=(5000, 3)), rng.normal(size=(5000, 3)) + [0, 0, -9.8])
    monkeypatch.setattr(spill, "SPILL_THRESHOLD_BYTES", 1000)
    monkeypatch.setattr(spill, "BLOCK", 777)
    got = spill.imu_increments_for_filter(imu)
    assert isinstance(got[2], np.memmap)  # on disk, in an unlinked file
    for a, b in zip(got, imu_increments(imu)):
        assert np.array_equal(np.asarray(a), b)
    spill.release_pages(*got[1:])  # handing the pages back keeps the data
    assert np.array_equal(np.asarray(got[3]), imu_increments(imu)[3])


def test_csv_reader_in_blocks_counts_damage_as_before(tmp_path, monkeypatch):
    monkeypatch.setattr(csv_reader, "CHUNK_ROWS", 7)  # blocks far smaller than the file
    rows = ["time_s,gyro_x_rad_s,gyro_y_rad_s,gyro_z_rad_s,accel_x_m_s2,accel_y_m_s2,accel_z_m_s2"]
    for k in range(60):
        rows.append(f"{k * 0.01:.2f},0.001,0.002,0.003,0.1,0.2,-9.8")
    rows[10] = "0.09,0.001,0.002,0.003,0.1,0.2,-9.8,99,98"  # too many fields: skipped
    rows[20] = "0.19,abc,0.002,0.003,0.1,0.2,-9.8"  # text in a number: NaN
    rows[30] = "# a comment line"
    rows.insert(40, "   ")
    rows[45] = rows[44]  # a duplicated time stamp
    raw = ("\n".join(rows) + "\n").encode().replace(b"0.1,0.2", b"0.1,0.2\x00", 1)
    (tmp_path / "imu.csv").write_bytes(raw + b"0.60,\xff\xfe,0,0,0,0,-9.8\n")
    log = Log(source="x", format="csv")
    names, chunks = csv_reader._load_chunks(tmp_path / "imu.csv", ["time_s"], log)
    assert len(chunks) > 5 and names[0] == "time_s"
    data = np.concatenate(chunks)
    assert len(data) == 60 - 2 + 1  # 61 lines less the skipped and the comment, plus the last
    assert log.dropped["imu.csv: malformed lines skipped (wrong number of fields)"] == 1
    assert log.dropped["imu.csv: cells that are not numbers (read as missing)"] == 2
    whole = Log(source="x", format="csv")
    full = csv_reader.read_csv_folder(tmp_path)
    monkeypatch.setattr(csv_reader, "CHUNK_ROWS", 1 << 20)
    one_block = csv_reader.read_csv_folder(tmp_path)
    assert whole is not None and np.array_equal(full.imu.time_s, one_block.imu.time_s)
    assert np.array_equal(full.imu.gyro, one_block.imu.gyro, equal_nan=True)
    assert full.dropped == one_block.dropped and full.imu.gyro.flags.c_contiguous
    assert "imu.csv: duplicated time stamp" in str(full.dropped)


def _messages(path):
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        msgs = [(c.topic, m.log_time, m.sequence, bytes(m.data))
                for _, c, m in reader.iter_messages(log_time_order=True)]
    return msgs, summary


@pytest.mark.parametrize("flavor", ["foxglove", "ros2"])
def test_mcap_in_time_windows_holds_the_same_messages(tmp_path, monkeypatch, flavor):
    result = make_run(duration=95.0)
    ref = make_reference(result)
    whole = tmp_path / "whole.mcap"
    counts = mcap_writer.write_solution_mcap(result, whole, flavor, ref)
    monkeypatch.setattr(mcap_writer, "MCAP_WINDOW_S", 20.0)  # 5 windows
    parts = tmp_path / "windows.mcap"
    assert mcap_writer.write_solution_mcap(result, parts, flavor, ref) == counts
    (a, sa), (b, sb) = _messages(whole), _messages(parts)
    assert len(a) == sum(counts.values()) > 1000
    # every message: its topic, time and bytes (the sequence numbers of /tf, which joins the
    # solution's frames and the onboard ones, follow time within each window, not the order
    # the two were joined in: compared as numbering each channel 0..n-1)
    assert sorted(m[:2] + m[3:] for m in a) == sorted(m[:2] + m[3:] for m in b)
    for msgs in (a, b):
        for topic in {m[0] for m in msgs}:
            seq = sorted(m[2] for m in msgs if m[0] == topic)
            assert seq == list(range(len(seq))), topic
    same_seq = [m for m in a if m[0] != "/tf"]
    assert sorted(same_seq) == sorted(m for m in b if m[0] != "/tf")
    assert [m[1] for m in b] == sorted(m[1] for m in b)
    assert sa.statistics.message_count == sb.statistics.message_count
    assert sa.statistics.channel_message_counts == sb.statistics.channel_message_counts
    assert len(sb.chunk_indexes) >= 5 and {c.topic for c in sa.channels.values()} == {
        c.topic for c in sb.channels.values()}


def _imu(n=5000, increments=True, seed=5):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.0024, 0.0026, n))
    scale = 0.0025 if increments else 1.0
    return ImuData(t, rng.normal(size=(n, 3)) * scale,
                   (rng.normal(size=(n, 3)) + [0, 0, -9.8]) * scale, increments=increments)


@pytest.mark.parametrize("increments", [True, False])
def test_rates_of_a_slice_are_those_rows_of_the_whole(increments):
    imu = _imu(increments=increments)
    gyro, accel = imu.rates()
    dt = imu.sample_intervals()
    for rows in (slice(0, 10), slice(1, 777), slice(4990, 6000), slice(None, None, 7),
                 slice(3, 4000, 13), slice(0, 0), slice(100, 50)):
        g, a = imu.rates(rows)
        assert np.array_equal(g, gyro[rows]) and np.array_equal(a, accel[rows]), rows
        assert np.array_equal(imu.sample_intervals(rows), dt[rows]), rows
    assert dt[0] == np.median(np.diff(imu.time_s)) == imu.median_interval()
    # a new clock assigned to the stream is seen (the median is kept per time array)
    imu.time_s = imu.time_s * 2.0
    assert imu.median_interval() == np.median(np.diff(imu.time_s))
    assert imu.rate_hz == pytest.approx(0.5 / 0.0025, rel=0.01)


def test_whole_log_statistics_in_blocks_equal_the_one_shot_ones(monkeypatch):
    from insproc.estimation import align, heading

    monkeypatch.setattr(align, "RATE_BLOCK", 333)
    monkeypatch.setattr(stationary, "RATE_BLOCK", 257)
    imu = _imu(n=4000)
    gyro, accel = imu.rates()
    assert align._gyro_rate_percentile(imu, 99) == np.percentile(
        np.linalg.norm(gyro, axis=1), 99)
    assert np.array_equal(imu.median_specific_force(), np.median(accel, axis=0))
    some = np.arange(len(imu)) % 3 != 1
    assert np.array_equal(imu.median_specific_force(some), np.median(accel[some], axis=0))
    rates_imu = _imu(n=4001, increments=False)
    before = rates_imu.accel.copy()
    assert np.array_equal(rates_imu.median_specific_force(),
                          np.median(rates_imu.accel, axis=0))
    assert np.array_equal(rates_imu.accel, before)  # the log's own array is left alone
    # the turn integral read around a few times equals the whole log's, interpolated
    t = imu.time_s
    whole = np.concatenate([[0.0], np.cumsum(0.5 * (gyro[1:, 2] + gyro[:-1, 2]) * np.diff(t))])
    times = np.array([t[0] - 1.0, t[0], t[5] + 1e-4, t[2000], 0.5 * (t[3000] + t[3001]),
                      t[-1], t[-1] + 3.0])
    got = heading.turn_at(imu, times, lambda g: g[:, 2])
    assert np.array_equal(got, np.interp(times, t, whole))


def test_cumulative_sums_stop_at_the_last_position():
    asked = []

    def rows(a, b):
        asked.append(b)
        return np.ones((b - a, 1))

    got = stationary.cumulative_sums_at(rows, 10 * stationary.RATE_BLOCK, np.array([3, 7]))
    assert got[:, 0].tolist() == [3.0, 7.0] and max(asked) == 7


def test_window_stats_of_two_streams_in_one_pass_equal_one_at_a_time(monkeypatch):
    monkeypatch.setattr(stationary, "RATE_BLOCK", 301)
    imu = _imu(n=3000)
    gyro, accel = imu.rates()
    win, hop = 40, 10
    med = np.concatenate([np.median(gyro[::hop], axis=0), np.median(accel[::hop], axis=0)])
    mean, var = stationary.window_stats_rows(lambda a, b: np.hstack(imu.rates(slice(a, b))),
                                             len(imu), win, hop, med)
    for cols, x in ((slice(0, 3), gyro), (slice(3, 6), accel)):
        one_mean, one_var = stationary.window_stats(x, win, hop)
        assert np.array_equal(mean[:, cols], one_mean) and np.array_equal(var[:, cols], one_var)


def test_read_checks_in_blocks_equal_those_in_one_block(monkeypatch):
    from insproc import sanity

    imu = _imu(n=6000)
    imu.gyro[1234] = np.nan
    imu.accel[4321, 2] = 1e6  # beyond any accelerometer
    one = sanity.quietest_window(imu), sanity._rows_outside(imu)[0]
    monkeypatch.setattr(sanity, "RATE_BLOCK", 700)  # windows of 1 s (400 rows): 1 per block
    many = sanity.quietest_window(imu), sanity._rows_outside(imu)[0]
    assert np.flatnonzero(many[1]).tolist() == [1234, 4321]
    assert np.array_equal(one[1], many[1])
    assert vars(one[0]).keys() == vars(many[0]).keys()
    for key, value in vars(one[0]).items():
        assert np.array_equal(value, vars(many[0])[key]), key


def test_rate_rows_read_windows_of_the_rates():
    imu = _imu(n=1000)
    gyro, accel = imu.rates()
    rows = imu.rate_rows("accel")
    assert len(rows) == 1000 and np.array_equal(rows[0:7], accel[0:7])
    assert np.array_equal(rows[500:900], accel[500:900])
    assert np.array_equal(imu.rate_rows("gyro")[990:2000], gyro[990:])
    with pytest.raises(TypeError):
        rows[3]


def test_tuning_rest_noise_reads_its_window_only():
    """The per-axis rest noise of noise identification from the window's rows equals the
    whole-log computation (boolean selection of the whole log's rates)."""
    from insproc.estimation import tuning

    rng = np.random.default_rng(5)
    t = np.cumsum(rng.uniform(0.0024, 0.0026, 4000))
    imu = ImuData(t, rng.normal(size=(4000, 3)) * 1e-4, rng.normal(size=(4000, 3)) * 1e-2,
                  increments=True)
    window = (float(t[700]) + 1e-4, float(t[3100]))
    got = tuning.rest_noise_per_axis(imu, window)
    sel = (t >= window[0]) & (t <= window[1])
    gyro, accel = imu.rates()
    dt = float(np.median(np.diff(t[sel])))
    want_g = gyro[sel].std(axis=0) * np.sqrt(dt) * tuning.SQRT_HOUR / tuning.DEG
    want_a = accel[sel].std(axis=0) * np.sqrt(dt) * tuning.SQRT_HOUR
    assert got["gyro_arw_deg_sqrt_h"] == [float(x) for x in want_g]
    assert got["accel_vrw_m_s_sqrt_h"] == [float(x) for x in want_a]
    assert tuning.rest_noise_per_axis(imu, (float(t[10]), float(t[40]))) is None  # < 50 samples


def test_long_solution_tables_written_after_the_mcap_are_the_same(tmp_path, monkeypatch):
    """A solution above SIDE_TABLES_MAX_EPOCHS writes its tables after solution.mcap instead of
    on a second thread beside it (memory); the files are the same either way."""
    from pathlib import Path

    from insproc.config import load_config
    from insproc.pipeline import SolveOptions, solve
    from insproc.readers import read_log
    from insproc.writers import run as run_writer

    log = read_log(Path(__file__).resolve().parents[1] / "sample_logs" / "sim-racetrack")
    config = load_config(None, None, None)
    result = solve(log, config, SolveOptions())
    run_writer.write_run(result, log, tmp_path / "beside", config_dict=config.as_dict())
    monkeypatch.setattr(run_writer, "SIDE_TABLES_MAX_EPOCHS", 0)
    run_writer.write_run(result, log, tmp_path / "after", config_dict=config.as_dict())
    for name in ("solution.csv", "solution_forward.csv", "solution.mcap"):
        assert (tmp_path / "beside" / name).read_bytes() == (tmp_path / "after" / name).read_bytes()
    a, b = np.load(tmp_path / "beside" / "innovations.npz"), np.load(tmp_path / "after" / "innovations.npz")
    assert sorted(a.files) == sorted(b.files) and all(np.array_equal(a[k], b[k]) for k in a.files)
