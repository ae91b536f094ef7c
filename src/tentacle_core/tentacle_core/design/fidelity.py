"""Designs at fem3d fidelity: the design solver refining on the multi-fidelity model, optionally
verified in fem3d.

The solver's pipeline (grid screen, surrogate Levenberg-Marquardt, physics LM, docs/contract.md) is unchanged;
only its physics model is the multi-fidelity one (elastica + the correction learned from fem3d,
:mod:`tentacle_core.physics.multifidelity`), so the design costs what an elastica design costs. Then:

* ``method="fem3d"``: no fem3d solve. ``verified_by`` is ``multifidelity`` and the message gives the
  predicted fem3d error against the request with the model's uncertainty (2 standard deviations of
  the correction) and its held-out error.
* ``method="fem3d+verify"``: the chosen design is solved in fem3d (mesh level 1, the reference of
  ``auto``; ~6-20 s); ``verified_by`` is ``fem3d`` and feasibility is decided on the fem3d answer.

The minimum-field search for unreachable requests is not run at this fidelity (the fem3d data exist
at the design field only); the default method gives it at the elastica's fidelity.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Sequence

import numpy as np

from tentacle_core.design.inverse import DesignRequestError, DesignResult, DesignSolver
from tentacle_core.design.paper_baseline import mape
from tentacle_core.physics import get_model
from tentacle_core.physics.multifidelity import TARGET_MODEL, TARGET_OPTIONS, MultiFidelityModel, dataset_path

#: the methods of a design request that design at fem3d fidelity
FIDELITY_METHODS = ("fem3d", "fem3d+verify")


def design_at_fem3d(
    solver: DesignSolver, desired_dx_m: Sequence[float], field_tesla: float | None = None, verify: bool = False
) -> DesignResult:
    """Design on the multi-fidelity model; verify in fem3d when ``verify``.

    Raises:
        DesignRequestError: as :meth:`DesignSolver.design`, or no fem3d dataset at this field.
    """
    t0 = time.perf_counter()
    model = get_model("multifidelity")
    assert isinstance(model, MultiFidelityModel)
    b = solver.field_tesla if not field_tesla else float(field_tesla)
    corrector = model.corrector(solver.scene, b) if math.isfinite(b) and b != 0.0 else None
    if corrector is None or not math.isclose(abs(b), corrector.field_tesla, rel_tol=1e-6):
        have = (
            f"the dataset is at {corrector.field_tesla * 1e3:.3g} mT"
            if corrector
            else f"no {dataset_path(solver.scene, b).name}"
        )
        raise DesignRequestError(
            f"no fem3d data for this scene at {abs(b) * 1e3:.3g} mT ({have}): design at the "
            "default fidelity, or build the dataset (python -m tentacle_core.physics."
            "multifidelity build --field-mt ...)"
        )
    twin = copy.copy(solver)  # same datasets and surrogate; refines and checks on the multi-fidelity model
    twin.model = model
    result = twin.design(desired_dx_m, b, method="auto", search_min_field=False)
    d = np.asarray(desired_dx_m, dtype=float)
    predicted = model.solve_batch(solver.scene, result.phi_rad[None, :], b)
    k = solver.scene.n_segments
    spread_m = 2.0 * np.asarray(predicted.diagnostics["residual_std_m"][0, :k], dtype=float)
    result.predicted_dx_m = predicted.dx_m[0].copy()
    held = corrector.held_out_max_rel_error
    held_text = f"{held:.2%} of the largest deflection" if held is not None else "not measured"
    if verify:
        check = get_model(TARGET_MODEL).solve(solver.scene, result.phi_rad, b, **TARGET_OPTIONS)
        tol = max(solver.cfg["feasible_abs_m"], solver.cfg["feasible_rel"] * float(np.max(np.abs(d))))
        err = float(np.max(np.abs(check.dx_m - d))) if check.valid else math.inf
        result.verified_dx_m, result.verified_dy_m = check.dx_m.copy(), check.dy_m.copy()
        result.verified_by = TARGET_MODEL
        result.stable = bool(check.valid)
        result.error_mape, result.error_max_m = mape(check.dx_m, d), err
        result.feasible = bool(check.valid and err <= tol)
        gap = float(np.max(np.abs(check.dx_m - result.predicted_dx_m))) if check.valid else math.nan
        result.message = (
            f"verified in fem3d mesh_level {TARGET_OPTIONS['mesh_level']} ({check.solve_time_s:.1f} s, "
            f"{check.status}): error {result.error_mape:.2%} MAPE, max {err * 1e3:.3f} mm against the "
            f"request; the multi-fidelity prediction was {gap * 1e3:.3f} mm from fem3d "
            f"(predicted ±{np.max(spread_m) * 1e3:.3f} mm at 2 sd)"
        )
        if not result.feasible:
            result.message += f"; not within the tolerance {tol * 1e3:.3f} mm in fem3d"
    else:
        result.message += (
            f"; not verified in fem3d: predicted fem3d error {result.error_mape:.2%} MAPE against the "
            f"request, ±{np.max(spread_m) * 1e3:.3f} mm at 2 sd per point (held-out max error of "
            f"the multi-fidelity model {held_text})"
        )
    result.method_used = f"{'fem3d+verify' if verify else 'fem3d'} ({result.method_used} on multifidelity)"
    result.solve_time_s = time.perf_counter() - t0
    return result
