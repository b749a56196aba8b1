"""config/ekf.yaml, EkfConfig, ImuModel: defaults in one place, conversions, clear errors."""
import math
import pathlib

import numpy as np
import pytest

from gnss_ins_ekf import ekf
from gnss_ins_ekf.imu_model import TABLE_III, ImuModel

YAML = pathlib.Path(__file__).resolve().parents[1] / 'config' / 'ekf.yaml'


def test_shipped_yaml_equals_the_dataclass_defaults():
    cfg, other = ekf.EkfConfig.from_yaml(YAML)
    assert cfg == ekf.EkfConfig()
    assert other == {'grade': 'navigation', 'smooth': True}


def test_yaml_errors_name_the_file(tmp_path):
    p = tmp_path / 'bad.yaml'
    p.write_text('/**:\n  ros__parameters:\n    imu_rate: -5.0\n')
    with pytest.raises(ValueError, match='bad.yaml.*imu_rate'):
        ekf.EkfConfig.from_yaml(p)
    p.write_text('just: text\n')
    with pytest.raises(ValueError, match='ros__parameters'):
        ekf.EkfConfig.from_yaml(p)
    with pytest.raises(ValueError, match='missing.yaml'):
        ekf.EkfConfig.from_yaml(tmp_path / 'missing.yaml')


def test_gate_threshold_is_the_chi2_quantile():
    # chi-square 3 dof: P(X <= 21.1075) = 0.9999 (tables); 1.0 disables the gate
    assert ekf.EkfConfig().gate_threshold == pytest.approx(21.10751, rel=1e-5)
    assert ekf.EkfConfig(gate_probability=1.0).gate_threshold == math.inf


def test_chi2_3dof_isf_against_scipy():
    from scipy.special import chdtri
    rng = np.random.default_rng(7)
    q = np.concatenate([rng.uniform(0.0, 0.5, 3000), 10.0 ** -rng.uniform(0.3, 14.0, 3000)])
    ours = np.array([ekf.chi2_3dof_isf(float(v)) for v in q])
    assert np.max(np.abs(ours / chdtri(3, q) - 1.0)) < 1e-13
    # the gate probabilities of the shipped parameter files: the same threshold to the bit
    for p in (0.9999, 0.999):
        assert ekf.EkfConfig(gate_probability=p).gate_threshold == float(chdtri(3, 1.0 - p))
    # in (0, 1): a clear error
    for bad in (0.0, 1.0):
        with pytest.raises(ValueError, match='chi2_3dof_isf'):
            ekf.chi2_3dof_isf(bad)


def test_imu_model_table3_units():
    m = ImuModel.table3('tactical')
    # 1 deg/h, 0.04 deg/sqrt(h), 500 mGal, 0.05 m/s/sqrt(h), 300 ppm
    assert np.allclose(m.gyro_bias, np.pi / 180 / 3600)
    assert np.allclose(m.gyro_arw, np.radians(0.04) / 60)
    assert np.allclose(m.accel_bias, 5e-3)
    assert np.allclose(m.accel_vrw, 0.05 / 60)
    assert np.allclose(m.gyro_sf, 3e-4) and np.allclose(m.accel_sf, 3e-4)
    assert np.allclose(m.sensor_psd(), 2 * m.sensor_sigma() ** 2 / 3600.0)
    c = m.replace(gyro_bias_tau=math.inf, accel_bias_tau=math.inf, gyro_sf_tau=math.inf,
                  accel_sf_tau=math.inf)
    assert np.all(c.sensor_psd() == 0)
    with pytest.raises(ValueError, match='gyro_arw'):
        ImuModel(gyro_arw=-1, accel_vrw=0, gyro_bias=0, accel_bias=0, gyro_sf=0, accel_sf=0)
    with pytest.raises(ValueError, match='unknown Table III grade'):
        ImuModel.table3('consumer')


def test_imu_model_from_a_grade_like_object():
    class G:
        name = 'mems'
        gyro_arw = np.full(3, 1.0)
        accel_vrw = np.full(3, 2.0)
        gyro_bias = np.full(3, 3.0)
        accel_bias = np.full(3, 4.0)
        gyro_sf = np.full(3, 5.0)
        accel_sf = np.full(3, 6.0)
        correlation_time = 7200.0
    m = ImuModel.from_grade(G())
    assert m.name == 'mems' and m.gyro_bias_tau == 7200.0 and m.accel_sf_tau == 7200.0
    assert np.array_equal(m.sensor_sigma(), np.repeat([3.0, 4.0, 5.0, 6.0], 3))
    assert set(TABLE_III) == {'navigation', 'tactical', 'mems'}
