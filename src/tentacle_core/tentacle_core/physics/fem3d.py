"""fem3d: the same hard-magnetic neo-Hookean rod in 3D on the round geometry (the reference model).

The rod is a cylinder of the host diameter with concentric cylindrical cores, clamped on y = 0 and
hanging along -y. The cross-section is a structured grid on the square [-1, 1]^2 mapped onto the
disc: square rings (max-norm levels) become circles, blended back to a square towards the centre so
the central cells stay well shaped; the core radius is one of the rings, so element faces follow the
core's surface. Extruded along the rod (graded towards the clamp and core ends) with triquadratic
27-node hexahedra on quadratic geometry (scikit-fem ``MeshHex2`` + ``ElementHex2``), so the circle
is represented to O(h^3). The volumetric term is integrated on 2 x 2 x 2 Gauss points (selective
reduced integration): with full integration the coarse cross-sections lock (a uniform-couple
cantilever came out 20 % too stiff with 2 cells across at nu = 0.495). The physics is in
:mod:`.fem_common`.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
from skfem import Basis, ElementHex2, MeshHex, MeshHex2

from tentacle_core.physics.base import InputError
from tentacle_core.physics.fem_common import FemModel, FemRodMesh, breakpoints_along_rod, element_materials
from tentacle_core.scene import Scene

#: mesh levels, coarse to fine: (cells across the host ring, cells across the core diameter, element
#: length along the rod in m)
_LEVELS = [
    (1, 2, 3.5e-3),
    (1, 2, 1.75e-3),
    (1, 4, 1.75e-3),
    (1, 4, 0.875e-3),
    (2, 4, 0.875e-3),
]
GRADING = 0.8
DEFAULT_LEVEL = 1


def square_to_disc(a: np.ndarray, b: np.ndarray, core_level: float) -> tuple[np.ndarray, np.ndarray]:
    """Map points of [-1, 1]^2 onto the unit disc, max-norm level rho -> radius rho.

    Levels rho >= core_level are exact circles; inside, the map blends linearly (in rho) back to the
    identity at the centre.
    """
    rho = np.maximum(np.abs(a), np.abs(b))
    norm = np.hypot(a, b)
    ratio = np.divide(rho, norm, out=np.ones_like(norm), where=norm > 0)
    alpha = np.clip(rho / core_level, 0.0, 1.0) if core_level > 0 else np.ones_like(rho)
    factor = (1.0 - alpha) + alpha * ratio
    return a * factor, b * factor


def build_mesh(scene: Scene, mesh_level: int) -> FemRodMesh:
    """The mapped hexahedral cylinder of ``scene`` at ``mesh_level`` (0 = coarsest).

    Raises:
        InputError: the scene is a plane-strain strip (``section: strip``), which a cylinder is not.
    """
    if scene.section != "round":
        raise InputError(
            f"fem3d models a round rod; scene '{scene.name}' has a {scene.section} section (use fem2d or the elastica)"
        )
    n_host, n_core, h_m = _LEVELS[mesh_level]
    radius = 0.5 * scene.host.diameter_m
    core_level = min(1.0, scene.cores.diameter_m / scene.host.diameter_m)
    if core_level < 1.0 - 1e-12:
        side = np.linspace(-1.0, -core_level, n_host + 1)
        q = np.concatenate([side, np.linspace(-core_level, core_level, n_core + 1)[1:], -side[::-1][1:]])
    else:  # a fully doped rod
        q = np.linspace(-1.0, 1.0, n_core + 1)
    y = -breakpoints_along_rod(scene, h_m, GRADING)[::-1]
    square = MeshHex.init_tensor(q, y, q)
    # element classification on the square grid, where the core is exactly rho < core_level
    mid = square.p[:, square.t].mean(axis=1)
    rho_mid = np.maximum(np.abs(mid[0]), np.abs(mid[2]))
    youngs, rho, core = element_materials(scene, -mid[1], rho_mid * radius)
    mesh = MeshHex2.from_mesh(square)
    p = mesh.doflocs.copy()
    xm, zm = square_to_disc(p[0], p[2], core_level if core_level < 1.0 else 0.5)
    p[0], p[2] = radius * xm, radius * zm
    mesh = replace(mesh, doflocs=p)
    basis = Basis(mesh, ElementHex2(), intorder=4)
    # 2 x 2 x 2 Gauss points for the volumetric term: selective reduced integration against locking
    volumetric = Basis(mesh, ElementHex2(), intorder=3)
    dl = basis.doflocs
    axis = np.flatnonzero((np.abs(dl[0]) < 1e-12) & (np.abs(dl[2]) < 1e-12))
    axis = axis[np.argsort(-dl[1, axis])]
    return FemRodMesh(basis, youngs, rho, core, axis, volumetric_basis=volumetric)


MODEL = FemModel("fem3d", build_mesh, n_levels=len(_LEVELS), default_level=DEFAULT_LEVEL, predictor="elastica")

#: options of ``MODEL.solve`` and their defaults
DEFAULT_OPTIONS: dict[str, Any] = dict(MODEL.default_options)

#: discretisations for convergence studies, coarse to fine
DISCRETISATION_LEVELS = [{"mesh_level": i} for i in range(len(_LEVELS))]
