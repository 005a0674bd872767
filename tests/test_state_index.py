"""The state-index module: one layout of the three index spaces, and no literal offsets left in
the compiled kernels."""

import inspect
import re

import numpy as np

from insproc.config import preset_imu
from insproc.estimation import aiding_residuals, ekf, error_model, measurements
from insproc.estimation import state_index as si
from insproc.nav import strapdown


def test_corrections_and_error_states_pair_up():
    # the correction CORR_X + j has its error state at ERR_X + j: feedback subtracts exactly it
    layout = si.StateLayout(scale_factors=True, aux=[si.AuxState("baro_bias", 1.0, 100.0, 0.1)])
    nav = strapdown.make_nav_state([0.8, 0.1, 100.0], [1.0, 2.0, 3.0], [1.0, 0.0, 0.0, 0.0])
    for corr_i, err_i in [(si.CORR_BA, si.ERR_BA), (si.CORR_BG, si.ERR_BG),
                          (si.CORR_SA, si.ERR_SA), (si.CORR_SG, si.ERR_SG)]:
        for j in range(3):
            corr, aux = np.zeros(si.IMU_CORR_SIZE), np.zeros(1)
            dx = np.zeros(layout.size)
            dx[err_i + j] = 0.5
            error_model.feedback(nav.copy(), corr, aux, dx, layout.kernel())
            expected = np.zeros(si.IMU_CORR_SIZE)
            expected[corr_i + j] = -0.5
            assert np.array_equal(corr, expected)
    dx = np.zeros(layout.size)
    dx[layout.aux_index("baro_bias")] = 2.0
    aux = np.zeros(1)
    error_model.feedback(nav.copy(), np.zeros(12), aux, dx, layout.kernel())
    assert aux[0] == -2.0


def test_layout_blocks_offsets_and_noise_names():
    plain = si.StateLayout()
    assert list(plain.blocks()) == ["position", "velocity", "attitude", "accel_bias",
                                    "gyro_bias"]
    aux = [si.AuxState("baro_bias", 1.0, 100.0, 0.1), si.AuxState("odometry_scale", 0.1,
                                                                  np.inf, 0.0)]
    full = si.StateLayout(scale_factors=True, aux=aux)
    b = full.blocks()
    assert b["accel_scale"] == slice(15, 18) and b["gyro_scale"] == slice(18, 21)
    assert full.aux_offset == 21 and b["odometry_scale"] == slice(22, 23) and full.size == 23
    # the blocks tile the state without gaps or overlaps
    cover = np.concatenate([np.arange(s.start, s.stop) for s in b.values()])
    assert np.array_equal(cover, np.arange(full.size))
    assert full.kernel() == si.KernelLayout(23, 21, True)
    noise = error_model.noise_vector(preset_imu("consumer"), full)
    names = full.noise_names()
    assert len(noise) == len(names) == si.NOISE_AUX + 2 * len(aux)
    assert names[si.noise_aux_psd(1)].startswith("odometry_scale_psd")
    assert noise[si.noise_aux_inv_tau(0)] == 1.0 / 100.0 and noise[si.noise_aux_psd(0)] == 0.1
    assert noise[si.NOISE_VRW2] == preset_imu("consumer").accel_vrw ** 2


#: what a bare offset into one of the three spaces looks like in kernel source
LITERAL_OFFSET = re.compile(r"\b(?:3|6|9|12|15|18) \+ [a-z_]|n_imu > 15|noise\[\d|"
                            r"(?:nav|corr|dx|motion)\[\d|\[6:10\]|int\(params")


def test_no_literal_offsets_in_the_kernels():
    for module in (strapdown, error_model, ekf, measurements, aiding_residuals):
        src = inspect.getsource(module)
        bad = [line for line in src.splitlines() if LITERAL_OFFSET.search(line)
               and not line.lstrip().startswith(("#", "``"))]
        assert not bad, (module.__name__, bad)
