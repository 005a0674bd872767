"""Files that are not logs, shared by the reader tests."""

import numpy as np


def empty_and_noise_files(tmp_path, suffix: str, noise_bytes: int = 20_000, seed: int = 2):
    """An empty file and a file of random bytes, both named with ``suffix``."""
    empty = tmp_path / f"empty{suffix}"
    empty.write_bytes(b"")
    noise = tmp_path / f"noise{suffix}"
    rng = np.random.default_rng(seed)
    noise.write_bytes(rng.integers(0, 256, noise_bytes, dtype=np.uint8).tobytes())
    return empty, noise


# ---- mutations of real files, for the fuzz suite (tests/test_fuzz.py, benchmarks/fuzz_campaign.py)

def truncate(data: bytes, rng) -> bytes:
    """The file cut at a random point (a copy interrupted, a full SD card)."""
    return data[: int(rng.integers(0, len(data)))]


def flip(data: bytes, rng, max_bytes: int = 40) -> bytes:
    """A few random bytes replaced by random values (bit rot, a bad flash page)."""
    buf = bytearray(data)
    n = int(rng.integers(1, max_bytes + 1))
    for pos in rng.integers(0, len(buf), n):
        buf[pos] = int(rng.integers(0, 256))
    return bytes(buf)


def splice(data: bytes, rng) -> bytes:
    """A block of the file copied over another place (records duplicated out of order)."""
    n = len(data)
    length = int(rng.integers(1, max(2, n // 20)))
    src, dst = (int(x) for x in rng.integers(0, max(1, n - length), 2))
    return data[:dst] + data[src:src + length] + data[dst + length:]


def zero_block(data: bytes, rng) -> bytes:
    """A block of zeros in the middle (a lost flash sector)."""
    n = len(data)
    length = int(rng.integers(1, max(2, n // 50)))
    pos = int(rng.integers(0, max(1, n - length)))
    return data[:pos] + bytes(length) + data[pos + length:]


MUTATIONS = {"truncate": truncate, "flip": flip, "splice": splice, "zero": zero_block}
