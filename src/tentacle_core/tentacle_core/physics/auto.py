"""Model selection: the cheapest forward model that is accurate enough here (docs/physics.md, ``--model auto``).

The accuracy of each model per regime is not guessed: ``bench/forward.py`` measures the error of every
model against the highest-fidelity reference it has (fem3d where fem3d converged to a stable shape,
else the fine elastica; per regime the table names which, under ``references``) and writes it to
``config/model_accuracy.yaml``. A regime is a bin of the magneto-elastic number lambda = m|B|L^2/EI,
split by whether some core is near antiparallel (within ``antiparallel_window_deg`` of 180 deg, where
buckling and branch choice make every model fragile).
``predict`` picks, in the order of cost, the first model whose measured error is within
``tolerance_fraction`` of the largest deflection, runs it, and moves on to the next model if that one
does not answer (linear outside its validity, no convergence, an unstable result). A branch switch is
an answer (the stable shape reached by ramping the field) and is returned with its status.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from tentacle_core.config import CONFIG_DIR
from tentacle_core.physics import MODEL_MODULES, get_model
from tentacle_core.physics.base import (
    STATUS_NOT_CONVERGED,
    STATUS_OUTSIDE_VALIDITY,
    STATUS_UNSTABLE,
    ForwardResult,
    InputError,
    check_inputs,
)
from tentacle_core.physics.field import FieldLike, as_field
from tentacle_core.physics.regime import regime_of
from tentacle_core.scene import Scene

ACCURACY_FILE = CONFIG_DIR / "model_accuracy.yaml"
#: cheapest first: the order in which auto tries the models
COST_ORDER = tuple(MODEL_MODULES)
#: a model slower than this per design is a fall-back only when it is the accurate choice
MAX_FALLBACK_TIME_S = 10.0
#: statuses that make auto move on to the next model (a branch switch is an answer, said as such)
_ESCALATE = (STATUS_OUTSIDE_VALIDITY, STATUS_NOT_CONVERGED, STATUS_UNSTABLE)


def load_accuracy(path: str | Path = ACCURACY_FILE) -> dict[str, Any]:
    """The measured accuracy table (``{}`` when the benchmark has not written one)."""
    file = Path(path)
    if not file.is_file():
        return {}
    data = yaml.safe_load(file.read_text()) or {}
    if not isinstance(data, dict) or not isinstance(data.get("models", {}), dict):
        raise InputError(f"{file}: expected a mapping with 'models'; rerun python -m bench.forward")
    return data


def choose_model(
    scene: Scene, phi_rad: Any, field_tesla: FieldLike, tolerance_fraction: float, accuracy: dict[str, Any]
) -> list[tuple[str, str]]:
    """Candidate models in the order to try, each with the reason it qualifies."""
    regime = regime_of(scene, phi_rad, field_tesla)
    models = accuracy.get("models", {})
    reference = accuracy.get("references", {}).get(regime) or accuracy.get("reference", "unknown")
    measured = {
        m: models[m]["errors"][regime] for m in COST_ORDER if m in models and regime in models[m].get("errors", {})
    }
    good = [
        (
            m,
            f"{m}: measured error {e:.2%} of the largest deflection in regime {regime} "
            f"<= tolerance {tolerance_fraction:.2%} (reference {reference})",
        )
        for m, e in measured.items()
        if e <= tolerance_fraction
    ]
    if not good and measured:
        best = min(measured, key=lambda m: measured[m])
        good = [
            (
                best,
                f"{best}: no model within tolerance {tolerance_fraction:.2%} in regime {regime}; "
                f"{best} has the smallest measured error ({measured[best]:.2%})",
            )
        ]
    if not good:
        good = [
            (
                "elastica",
                f"elastica: no accuracy measured for regime {regime} "
                "(run python -m bench.forward); elastica is the default physics model",
            )
        ]
    # fall-backs: the remaining measured models, more accurate first, then elastica
    rest = sorted(
        (m for m in measured if m not in dict(good) and models[m].get("time_per_design_s", 0.0) <= MAX_FALLBACK_TIME_S),
        key=lambda m: measured[m],
    )
    chain = good + [(m, f"{m}: fall-back (measured error {measured[m]:.2%} in {regime})") for m in rest]
    if "elastica" not in dict(chain):
        chain.append(("elastica", "elastica: last fall-back"))
    return chain


def predict(
    scene: Scene,
    phi_rad: Any,
    field_tesla: FieldLike,
    model: str = "auto",
    tolerance_fraction: float = 0.02,
    accuracy_file: str | Path = ACCURACY_FILE,
    **options: Any,
) -> tuple[ForwardResult, str]:
    """Solve one design with ``model`` (or the cheapest accurate one) and say which answered and why.

    Options are passed to the model that runs (for ``auto`` only the options that model accepts
    should be given; none are needed).

    Raises:
        InputError: malformed request or unknown model.
    """
    field = as_field(field_tesla)
    phi, _ = check_inputs(scene, phi_rad, field.tesla)
    if model != "auto":
        return get_model(model).solve(scene, phi, field, **options), f"{model}: requested by name"
    if not 0.0 < float(tolerance_fraction) < 1.0:
        raise InputError(f"tolerance_fraction must lie in (0, 1), got {tolerance_fraction}")
    chain = choose_model(scene, phi, field, float(tolerance_fraction), load_accuracy(accuracy_file))
    tried: list[str] = []
    result: ForwardResult | None = None
    for name, why in chain:
        try:
            result = get_model(name).solve(scene, phi, field, **options)
        except ImportError as exc:  # an optional model whose dependency is missing
            tried.append(f"{name} unavailable ({exc})")
            continue
        except InputError as exc:  # the FEMs refuse a compliant clamp or a tip mass: the next model answers
            if not scene.has_boundary_extras:
                raise
            tried.append(f"{name} refuses the scene ({exc})")
            continue
        if result.converged and result.status not in _ESCALATE:
            prefix = f"after {'; '.join(tried)}: " if tried else ""
            note = f" [status {result.status}: {result.message}]" if result.status != "ok" else ""
            return result, prefix + why + note
        tried.append(f"{name} gave status {result.status}")
    assert result is not None
    return result, f"no model gave a valid result ({'; '.join(tried)}); returning the last"
