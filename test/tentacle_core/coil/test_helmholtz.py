"""The coil description, field constant and Biot–Savart field of the Helmholtz pair."""

import math

import numpy as np
import pytest

from tentacle_core.coil.helmholtz import (
    MU0,
    CoilConfigError,
    axial_field_closed_form,
    coil_config_from_dict,
    field_constant_tesla_per_a,
    field_uniformity,
    load_coil_config,
    loop_field,
    pair_field,
)


@pytest.fixture(scope="module")
def config():
    return load_coil_config()


def test_default_pair_gives_ten_millitesla_within_its_current_limit(config):
    axis = config.axes[0]
    k = field_constant_tesla_per_a(axis.coil)
    assert k == pytest.approx((4 / 5) ** 1.5 * MU0 * 250 / 0.1) == axis.field_constant_tesla_per_a
    assert axis.direction == (0.0, -1.0, 0.0)  # the contract: a positive current points the field along -y
    assert 0.010 / k < axis.supply.max_current_a
    # the supply's compliance covers the hot coil at full current
    assert axis.coil.resistance_at(80.0) * axis.supply.max_current_a <= axis.supply.max_voltage_v


def test_biot_savart_on_axis_equals_closed_form(config):
    z = np.linspace(-0.05, 0.05, 21)
    coil = config.axes[0].coil
    _, b_axis = pair_field(coil, 2.0, np.zeros_like(z), z)
    np.testing.assert_allclose(b_axis, axial_field_closed_form(coil, 2.0, z), rtol=1e-12)
    assert float(b_axis[10]) == pytest.approx(2.0 * field_constant_tesla_per_a(coil), rel=1e-12)


def test_off_axis_loop_field_matches_numeric_biot_savart():
    a, current = 0.1, 3.0
    phi = np.linspace(0.0, 2 * math.pi, 20001)[:-1]
    dphi = phi[1] - phi[0]
    wire = np.stack([a * np.cos(phi), a * np.sin(phi), np.zeros_like(phi)], axis=1)
    dl = np.stack([-a * np.sin(phi), a * np.cos(phi), np.zeros_like(phi)], axis=1) * dphi
    for rho, z in [(0.03, 0.02), (0.07, -0.04), (0.12, 0.01)]:
        r = np.array([rho, 0.0, z]) - wire
        db = MU0 * current / (4 * math.pi) * np.cross(dl, r) / np.linalg.norm(r, axis=1)[:, None] ** 3
        b = db.sum(axis=0)
        b_rho, b_z = loop_field(a, current, np.array(rho), np.array(z))
        assert float(b_rho) == pytest.approx(b[0], rel=1e-6)
        assert float(b_z) == pytest.approx(b[2], rel=1e-6)


def test_uniformity_over_the_tentacle_is_small_but_not_zero(config):
    (u,) = field_uniformity(config)
    # a Helmholtz pair deviates as (z/R)^4: ~0.2 % at 21 mm from the centre of a 100 mm pair
    assert 1e-4 < u.axial_max_rel_deviation < 5e-3
    assert u.region_max_rel_deviation >= u.axial_max_rel_deviation
    assert u.region_max_rel_deviation < 0.01


def test_a_pair_off_helmholtz_spacing_is_less_uniform(config):
    from dataclasses import replace

    axis = config.axes[0]
    wide = replace(config, axes=(replace(axis, coil=replace(axis.coil, separation_m=1.3 * axis.coil.radius_m)),))
    assert field_uniformity(wide)[0].axial_max_rel_deviation > 3 * field_uniformity(config)[0].axial_max_rel_deviation


def test_bad_config_names_the_key(config):
    import yaml

    from tentacle_core.coil.helmholtz import DEFAULT_COIL_FILE

    data = yaml.safe_load(DEFAULT_COIL_FILE.read_text())
    data["axes"][0]["coil"]["inductance_h"] = -1.0
    with pytest.raises(CoilConfigError, match=r"axes\[0\]\.coil\.inductance_h"):
        coil_config_from_dict(data)
    del data["axes"][0]["supply"]
    with pytest.raises(CoilConfigError, match="supply"):
        coil_config_from_dict(data)
    data["axes"] = []
    with pytest.raises(CoilConfigError, match="axes"):
        coil_config_from_dict(data)
    with pytest.raises(CoilConfigError, match="cannot read"):
        load_coil_config("/nonexistent/coil.yaml")
