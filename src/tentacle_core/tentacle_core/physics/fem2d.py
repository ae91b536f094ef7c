"""fem2d: plane-strain finite elements of the hard-magnetic tentacle (the paper's assumption).

The rod is a strip in the x-y plane (unit thickness): the host is 2 mm wide (the host diameter), each
core a 1.5 mm wide strip (the core diameter) of the core's length, clamped on the face y = 0 and
hanging along -y. Biquadratic quadrilaterals (scikit-fem ``ElementQuad2``) on a structured mesh whose
lines follow every material interface, graded towards the clamp and the core ends where the stress is
singular; the physics (neo-Hookean + Zhao's magnetic energy, Newton with load stepping, stability) is
in :mod:`.fem_common`.

What plane strain means for bending: the strip's bending stiffness per thickness is
E/(1 - nu^2) W^3/12, close to 4/3 E I as nu -> 0.5 (here nu = 0.495: 1.3245 E I), and a strip's
W^3/12 is not a disc's pi D^4/64; fem2d is therefore a different rod from the round one (see fem3d).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from skfem import Basis, ElementQuad2, MeshQuad

from tentacle_core.physics.fem_common import (
    FemModel,
    FemRodMesh,
    breakpoints_along_rod,
    element_materials,
)
from tentacle_core.scene import Scene

#: mesh levels, coarse to fine: (cells across each host side, cells across the core, element length
#: along the rod in m)
_LEVELS = [
    (1, 2, 1.75e-3),
    (1, 2, 0.875e-3),
    (1, 2, 0.4375e-3),
    (1, 2, 0.21875e-3),
    (2, 4, 0.21875e-3),
]
#: how much elements shrink towards the clamp and the core ends (see breakpoints_along_rod)
GRADING = 0.8
#: the level whose tip differs from the next coarser one by < 0.1 % (bench/forward.py measures it)
DEFAULT_LEVEL = 2


def build_mesh(scene: Scene, mesh_level: int) -> FemRodMesh:
    """The structured strip mesh of ``scene`` at ``mesh_level`` (0 = coarsest)."""
    n_host, n_core, h_m = _LEVELS[mesh_level]
    half_w, half_c = 0.5 * scene.host.diameter_m, 0.5 * scene.cores.diameter_m
    if half_w - half_c > 1e-12:
        side = np.linspace(-half_w, -half_c, n_host + 1)
        x = np.concatenate([side, np.linspace(-half_c, half_c, n_core + 1)[1:], -side[::-1][1:]])
    else:  # a fully doped rod: the core fills the width
        x = np.linspace(-half_w, half_w, n_core + 1)
    y = -breakpoints_along_rod(scene, h_m, GRADING)[::-1]
    mesh = MeshQuad.init_tensor(x, y)
    basis = Basis(mesh, ElementQuad2(), intorder=4)
    mid = mesh.p[:, mesh.t].mean(axis=1)
    youngs, rho, core = element_materials(scene, -mid[1], np.abs(mid[0]))
    axis = np.flatnonzero(np.abs(basis.doflocs[0]) < 1e-12)
    axis = axis[np.argsort(-basis.doflocs[1, axis])]
    return FemRodMesh(basis, youngs, rho, core, axis)


MODEL = FemModel("fem2d", build_mesh, n_levels=len(_LEVELS), default_level=DEFAULT_LEVEL)

#: options of ``MODEL.solve`` and their defaults
DEFAULT_OPTIONS: dict[str, Any] = dict(MODEL.default_options)

#: discretisations for convergence studies, coarse to fine
DISCRETISATION_LEVELS = [{"mesh_level": i} for i in range(len(_LEVELS))]
