"""tentacle campaign: each round's expected error on made tentacles next to the measured one."""

import math

import numpy as np
import pytest

from tentacle_core.design.levenberg_marquardt import physics_lm
from tentacle_core.design.robust import ShapePair, expected_errors
from tentacle_core.physics import get_model
from tentacle_core.scene import load_scene
from tentacle_lab.campaign import expected_for_round, miss_verdict

FIELD_T = 0.005
REQUEST_M = np.array([-0.479, -1.474, 1.424]) * 1e-3


def exact_design(scene):
    elastica = get_model("elastica")

    def physics(phi, b):
        r = elastica.solve_batch(scene, phi, b)
        return r.dx_m, r.dy_m, r.valid

    phi, _, _, valid = physics_lm(physics, np.radians([[40.8, 22.3, 289.0]]), REQUEST_M, FIELD_T, 6, 1e-3, 1e-7)
    assert valid.all()
    return phi


@pytest.fixture(scope="module")
def scene():
    return load_scene()


def test_the_campaign_reports_the_expected_error_of_each_round_design(scene):
    phi = exact_design(scene)[0]
    (e,) = expected_errors(scene, phi[None], [ShapePair(REQUEST_M, FIELD_T)])
    here = expected_for_round("tentacle", list(phi), list(REQUEST_M), FIELD_T)
    assert here["expected_raw_mape_p50"] == pytest.approx(e.raw_mape_p50)
    assert here["expected_raw_mape_p90"] == pytest.approx(e.raw_mape_p90)
    flipped = expected_for_round("tentacle", list(np.mod(phi + math.pi, 2 * math.pi)), list(REQUEST_M), -FIELD_T)
    assert flipped["expected_raw_mape_p50"] == pytest.approx(e.raw_mape_p50, rel=1e-6)  # dx(phi + pi, -B) = dx(phi, B)
    assert "bad luck" in miss_verdict(0.9 * e.raw_mape_p90, e.raw_mape_p90)
    assert "model is off" in miss_verdict(1.5 * e.raw_mape_p90, e.raw_mape_p90)
    assert math.isnan(expected_for_round("tentacle", None, list(REQUEST_M), FIELD_T)["expected_raw_mape_p50"])
