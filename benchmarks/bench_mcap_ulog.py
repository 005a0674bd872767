"""Reader throughput for MCAP (ROS 2) and PX4 ULog.

Generates a large synthetic ROS 2 MCAP (default: 1 hour of sensor_msgs/Imu at 200 Hz plus
NavSatFix at 5 Hz, zstd chunks) in a temporary folder, reads it with ``read_mcap`` in a fresh
process and prints messages/s, MB/s and the reader's peak resident memory; then times
``read_ulog`` on the shared PX4 logs.

    python benchmarks/bench_mcap_ulog.py [--minutes 60] [--imu-hz 200]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.ros2_mcap import imu_cdr_bulk, navsatfix_cdr  # noqa: E402

SHARED_ULOGS = Path("/work/shared/logs/ulog")

# the read runs in a fresh process so that its peak memory is its own (VmHWM is per process
# image; getrusage's maxrss would include the generator's memory inherited through fork)
CHILD = """
import json, sys, time, tracemalloc
from pathlib import Path
from insproc.readers import ReadOptions
from insproc.readers.mcap import read_mcap

def hwm_mb():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM"):
            return int(line.split()[1]) / 1024

small, big = Path(sys.argv[1]), Path(sys.argv[2])
read_mcap(small, ReadOptions())  # loads the compiled (cached) scanner once
before = hwm_mb()
t0 = time.perf_counter()
log = read_mcap(big, ReadOptions())
dt = time.perf_counter() - t0
peak = hwm_mb()
del log
tracemalloc.start()  # a second, traced read for the allocation peak (tracing slows it down)
log = read_mcap(big, ReadOptions())
print(json.dumps({"seconds": dt, "imu": len(log.imu), "gnss": len(log.gnss),
                  "rss_before_mb": before, "peak_rss_mb": peak,
                  "peak_alloc_mb": tracemalloc.get_traced_memory()[1] / 1e6}))
"""


def write_big_mcap(path: Path, minutes: float, imu_hz: float,
                   gnss_hz: float = 5.0) -> tuple[int, int]:
    """Write the synthetic log; returns the number of messages and their total bytes."""
    from mcap.writer import CompressionType, Writer

    t0 = 1_700_000_000.0
    n_imu = int(minutes * 60 * imu_hz)
    t_imu = t0 + np.arange(n_imu) / imu_hz
    rng = np.random.default_rng(0)
    gyro = rng.normal(0, 0.01, (n_imu, 3))
    accel = np.array([0.0, 0.0, 9.81]) + rng.normal(0, 0.05, (n_imu, 3))
    imu_rows = imu_cdr_bulk(t_imu, gyro, accel)
    t_fix = t0 + np.arange(int(minutes * 60 * gnss_hz)) / gnss_hz
    cov = (1.0, 0, 0, 0, 1.0, 0, 0, 0, 4.0)
    events = [(int(round(t * 1e9)), 0, row.tobytes()) for t, row in zip(t_imu, imu_rows)]
    events += [(int(round(t * 1e9)), 1, navsatfix_cdr(t, 47.0, 8.0, 500.0, 0, cov, 2))
               for t in t_fix]
    events.sort(key=lambda e: e[0])
    with open(path, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD, chunk_size=4 << 20)
        w.start(profile="ros2", library="insproc benchmark")
        ids = [w.register_channel(topic, "cdr", w.register_schema(schema, "ros2msg", b""))
               for topic, schema in (("/imu/data", "sensor_msgs/msg/Imu"),
                                     ("/fix", "sensor_msgs/msg/NavSatFix"))]
        for lt, ch, data in events:
            w.add_message(ids[ch], lt, data, lt)
        w.finish()
    return len(events), sum(len(e[2]) for e in events)


def bench_mcap(minutes: float, imu_hz: float) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        big, small = Path(tmp) / "big.mcap", Path(tmp) / "small.mcap"
        t = time.perf_counter()
        n, payload_bytes = write_big_mcap(big, minutes, imu_hz)
        write_big_mcap(small, 0.1, imu_hz)
        size_mb = big.stat().st_size / 1e6
        print(f"generated {n} messages ({minutes:g} min, Imu {imu_hz:g} Hz + NavSatFix 5 Hz), "
              f"{size_mb:.1f} MB zstd in {time.perf_counter() - t:.1f} s")
        out = subprocess.run([sys.executable, "-c", CHILD, str(small), str(big)], cwd=ROOT,
                             capture_output=True, text=True, check=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        raw_mb = payload_bytes / 1e6  # message bytes before compression
        print(f"read_mcap: {r['seconds']:.2f} s, {n / r['seconds'] / 1e6:.2f} M messages/s, "
              f"{size_mb / r['seconds']:.0f} MB/s of file ({raw_mb / r['seconds']:.0f} MB/s "
              f"uncompressed); peak RSS {r['peak_rss_mb']:.0f} MB (of which "
              f"{r['rss_before_mb']:.0f} MB before reading: interpreter, numpy, numba, scipy), "
              f"peak numpy/Python allocations {r['peak_alloc_mb']:.0f} MB; "
              f"decoded imu={r['imu']} gnss={r['gnss']}")


def bench_ulog() -> None:
    from insproc.readers import ReadOptions
    from insproc.readers.ulog import read_ulog

    for path in sorted(SHARED_ULOGS.glob("*.ulg")):
        read_ulog(path, ReadOptions())  # warm the file cache and compiled helpers
        t = time.perf_counter()
        log = read_ulog(path, ReadOptions())
        dt = time.perf_counter() - t
        samples = sum(len(s) for s in log.streams().values())
        print(f"read_ulog {path.name}: {dt:.3f} s, {path.stat().st_size / 1e6 / dt:.1f} MB/s, "
              f"{samples / dt / 1e3:.0f} k samples/s ({len(log.imu)} IMU samples)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--imu-hz", type=float, default=200.0)
    args = ap.parse_args()
    bench_mcap(args.minutes, args.imu_hz)
    if SHARED_ULOGS.exists():
        bench_ulog()


if __name__ == "__main__":
    main()
