"""DataFlash reader throughput on a large generated log.

Generates one hour of ArduPilot-4.x-style logging (IMU 400 Hz, GPS + GPA 10 Hz, BARO 50 Hz),
times :func:`insproc.readers.dataflash.read_dataflash` on it and prints messages/s, MB/s and
peak memory, then compares the per-message rate with pymavlink's own DFReader loop on a
subset of the same file.

    python benchmarks/bench_dataflash.py [--minutes 60] [--pymavlink-messages 200000]
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from insproc.readers import ReadOptions  # noqa: E402
from insproc.readers.dataflash import read_dataflash  # noqa: E402
from tests.dataflash_synth import build_log, message_format  # noqa: E402

IMU = message_format(10, "IMU", "QBffffffIIfBBHH",
                     "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz")
GPS = message_format(11, "GPS", "QBBIHBcLLeffffB",
                     "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U")
GPA = message_format(12, "GPA", "QBCCCCfBIHf",
                     "TimeUS,I,VDop,HAcc,VAcc,SAcc,YAcc,VV,SMS,Delta,Und")
BARO = message_format(13, "BARO", "QBffcfIff",
                      "TimeUS,I,Alt,Press,Temp,CRt,SMS,Offset,GndTemp")


def synthetic_flight(minutes: float, seed: int = 1) -> bytes:
    """Bytes of a DataFlash log: a vehicle circling at 10 m/s, IMU 400 Hz, GPS/GPA 10 Hz,
    BARO 50 Hz; values are plausible, not a consistent simulation."""
    rng = np.random.default_rng(seed)
    duration = minutes * 60.0

    def clock(rate):
        return np.arange(5.0, 5.0 + duration, 1.0 / rate)

    t_imu, t_gps, t_baro = clock(400.0), clock(10.0), clock(50.0)
    n = len(t_imu)
    imu = {"TimeUS": t_imu * 1e6, "I": 0,
           "GyrX": rng.normal(0, 0.01, n), "GyrY": rng.normal(0, 0.01, n),
           "GyrZ": 0.1 + rng.normal(0, 0.01, n),
           "AccX": rng.normal(0, 0.1, n), "AccY": rng.normal(1.0, 0.1, n),
           "AccZ": rng.normal(-9.81, 0.1, n), "T": 45.0, "GH": 1, "AH": 1,
           "GHz": 400, "AHz": 400}
    phase = 0.1 * t_gps
    m = len(t_gps)
    gps = {"TimeUS": t_gps * 1e6, "I": 0, "Status": 3, "GMS": (t_gps * 1000) % 604800000,
           "GWk": 2300, "NSats": 14, "HDop": 0.8,
           "Lat": -35.36 + 100.0 / 111e3 * np.sin(phase),
           "Lng": 149.16 + 100.0 / 91e3 * np.cos(phase),
           "Alt": 600.0 + rng.normal(0, 0.3, m), "Spd": 10.0,
           "GCrs": np.degrees(phase) % 360, "VZ": 0.0, "U": 1}
    gpa = {"TimeUS": t_gps * 1e6, "I": 0, "VDop": 1.2, "HAcc": 0.8, "VAcc": 1.4, "SAcc": 0.2,
           "VV": 1, "SMS": t_gps * 1e3, "Delta": 100, "Und": -22.0}
    k = len(t_baro)
    baro = {"TimeUS": t_baro * 1e6, "I": 0, "Alt": rng.normal(0, 0.2, k),
            "Press": 94500.0 + rng.normal(0, 2, k), "Temp": 30.0, "SMS": t_baro * 1e3}
    return build_log([(IMU, imu, t_imu), (GPS, gps, t_gps), (GPA, gpa, t_gps),
                      (BARO, baro, t_baro)])


def pymavlink_rate(path: Path, limit: int) -> tuple[int, float]:
    """Messages per second of pymavlink's DFReader loop over the first ``limit`` messages."""
    from pymavlink import DFReader

    reader = DFReader.DFReader_binary(str(path), zero_time_base=True)
    count, start = 0, time.perf_counter()
    while count < limit and reader.recv_msg() is not None:
        count += 1
    return count, count / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0)
    parser.add_argument("--pymavlink-messages", type=int, default=200_000)
    args = parser.parse_args()

    t0 = time.perf_counter()
    data = synthetic_flight(args.minutes)
    gen_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "synthetic.bin"
        path.write_bytes(data)
        del data
        size_mb = path.stat().st_size / 1e6
        # warm up the numba caches on a tiny log so that compilation is not timed
        small = Path(tmp) / "small.bin"
        small.write_bytes(synthetic_flight(0.05))
        read_dataflash(small, ReadOptions())

        tracemalloc.start()
        t0 = time.perf_counter()
        log = read_dataflash(path, ReadOptions())
        read_s = time.perf_counter() - t0
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        counts = log.metadata["message_counts"]
        used = sum(counts.get(n, 0) for n in ("IMU", "GPS", "GPA", "BARO"))
        rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

        print(f"synthetic log: {args.minutes:g} min, {size_mb:.1f} MB, {used:,} messages "
              f"(IMU {counts['IMU']:,} @ {log.imu.rate_hz:.0f} Hz, GPS {counts['GPS']:,}, "
              f"GPA {counts['GPA']:,}, BARO {counts['BARO']:,}); generated in {gen_s:.1f} s")
        print(f"read_dataflash: {read_s:.2f} s = {used / read_s / 1e6:.2f} million messages/s, "
              f"{size_mb / read_s:.0f} MB/s; peak traced memory {peak / 1e6:.0f} MB, "
              f"process max RSS {rss_mb:.0f} MB")
        n_py, rate_py = pymavlink_rate(path, args.pymavlink_messages)
        print(f"pymavlink DFReader loop: {rate_py / 1e3:.0f} thousand messages/s over the first "
              f"{n_py:,} messages; read_dataflash is {used / read_s / rate_py:.0f}x faster")


if __name__ == "__main__":
    main()
