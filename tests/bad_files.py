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
