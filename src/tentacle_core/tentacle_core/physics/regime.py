"""Regimes of the model validity table: a bin of the magneto-elastic number, and whether a core is
near antiparallel.

lambda = m|B|L^2/EI (``Scene.magneto_elastic_number``) sets how far a design bends; a core within
``ANTIPARALLEL_WINDOW_DEG`` of antiparallel to the field is where buckling and branch choice make every
model fragile. ``config/model_accuracy.yaml`` is keyed by these names, and the multi-fidelity model
scores its correction per regime.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from tentacle_core.physics.field import FieldLike, as_field
from tentacle_core.scene import Scene

#: lambda bin edges of the regimes (the last bin is open)
LAMBDA_EDGES = (0.0, 0.5, 2.0, 8.0, 30.0)
ANTIPARALLEL_WINDOW_DEG = 30.0


def regime_of(scene: Scene, phi_rad: Any, field_tesla: FieldLike, window_deg: float = ANTIPARALLEL_WINDOW_DEG) -> str:
    """The regime name of one design, e.g. ``"lambda_8-30"`` or ``"lambda_8-30_antiparallel"``.

    Antiparallel means against the field as it points (its angle, and pi more when the signed
    strength is negative): the regime of a design at any field is that of its one-axis equivalent.
    """
    field = as_field(field_tesla)
    lam = scene.magneto_elastic_number(field.tesla)
    edges = list(LAMBDA_EDGES)
    i = max(j for j in range(len(edges)) if lam >= edges[j])
    name = f"lambda_{edges[i]:g}-{edges[i + 1]:g}" if i + 1 < len(edges) else f"lambda_{edges[i]:g}-inf"
    against = field.equivalent_phi(np.asarray(phi_rad, dtype=float)) + (math.pi if field.tesla < 0 else 0.0)
    off = np.abs(np.angle(np.exp(1j * (against - math.pi))))
    if np.any(off <= math.radians(window_deg)) and lam > 0:
        name += "_antiparallel"
    return name
