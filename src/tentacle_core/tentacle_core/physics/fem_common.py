"""What fem2d and fem3d share: the hard-magnetic neo-Hookean solid, its assembly, and Newton.

The material is the compressible neo-Hookean solid made nearly incompressible by a large Lamé
lambda (a displacement formulation on quadratic elements):

    W_el(F)  = mu/2 (tr C - d) - mu ln J + lambda/2 (ln J)^2,        C = F^T F, J = det F
    W_mag(F) = -(1/mu0) (F Br) . B                                    (Zhao et al. 2019)

In 2D (d = 2) this is exactly plane strain (F33 = 1). The magnetic energy is linear in F, so it adds a
constant first Piola stress P_mag = -(1/mu0) B (x) Br and nothing to the tangent: the magnetic body
couple arises from the rotation of the material, which the elastic part carries. Gravity is a dead
body force rho g along -y.

Why a displacement formulation with a finite lambda rather than a mixed u-p one: the tangent stays
symmetric positive definite at a stable equilibrium, so the same factorisation that Newton uses also
answers "is this a local energy minimum?" (Sylvester's inertia of an LDL^T factorisation, below).
Quadratic elements keep volumetric locking small at the default nu = 0.495 (lambda/mu = 99); mu and
lambda are chosen so that the small-strain Young's modulus is the scene's exactly.

Assembly is vectorised by hand with einsum over the scalar quadratic basis of scikit-fem (its generic
``BilinearForm`` loops over every pair of the 81 vector basis functions of a Hex2 element, far too slow
for a Newton loop); the forms themselves are the three small functions ``first_piola``,
``tangent_modulus`` and ``magnetic_piola``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla
from skfem import Basis

from tentacle_core.physics.field import FieldLike, as_field
from tentacle_core.scene import MU0, Scene

if TYPE_CHECKING:
    from tentacle_core.physics.base import BatchResult, ForwardResult

#: numerical Poisson ratio of the nearly incompressible solid (the scene says 0.5)
DEFAULT_POISSON = 0.495


# -- the material: three small forms ------------------------------------------------------------
def lame_parameters(youngs_modulus_pa: np.ndarray, poisson_ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """(mu, lambda) of the small-strain limit, Pa."""
    mu = youngs_modulus_pa / (2.0 * (1.0 + poisson_ratio))
    lam = youngs_modulus_pa * poisson_ratio / ((1.0 + poisson_ratio) * (1.0 - 2.0 * poisson_ratio))
    return mu, lam


def _inv_det(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse and determinant of a field of d x d matrices shaped (d, d, ...)."""
    Fm = np.moveaxis(F, (0, 1), (-2, -1))
    return np.moveaxis(np.linalg.inv(Fm), (-2, -1), (0, 1)), np.linalg.det(Fm)


def first_piola(F: np.ndarray, mu: np.ndarray, lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """P = mu (F - F^-T) + lambda ln J F^-T; returns (P, J)."""
    Finv, J = _inv_det(F)
    FinvT = np.swapaxes(Finv, 0, 1)
    lnJ = np.log(J)
    return mu * (F - FinvT) + lam * lnJ * FinvT, J


def tangent_modulus(F: np.ndarray, mu: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """A_iJkL = dP_iJ / dF_kL of :func:`first_piola`, shaped (d, d, d, d, ...)."""
    d = F.shape[0]
    Finv, J = _inv_det(F)
    lnJ = np.log(J)
    eye = np.eye(d)
    extra = (1,) * (F.ndim - 2)
    delta = np.einsum("ik,JL->iJkL", eye, eye).reshape((d,) * 4 + extra)
    return (
        mu * delta
        + (mu - lam * lnJ) * np.einsum("Li...,Jk...->iJkL...", Finv, Finv)
        + lam * np.einsum("Ji...,Lk...->iJkL...", Finv, Finv)
    )


def magnetic_piola(remanence_ref_tesla: np.ndarray, field_vec_tesla: np.ndarray) -> np.ndarray:
    """P_mag = dW_mag/dF = -(1/mu0) B (x) Br, shaped (d, d, n_elements)."""
    return -np.einsum("i,Je->iJe", field_vec_tesla, remanence_ref_tesla) / MU0


# -- the discretised rod --------------------------------------------------------------------------
@dataclass
class FemRodMesh:
    """A meshed rod with per-element materials, built by fem2d / fem3d.

    Attributes:
        basis: scalar quadratic scikit-fem basis (the vector field uses it once per component).
        youngs_pa, density_kg_per_m3: (n_elements,) material of each element.
        core_index: (n_elements,) index of the core an element belongs to, -1 in the host.
        axis_dofs: scalar dofs on the rod axis (x = 0, z = 0), sorted from clamp to tip.
        volumetric_basis: the same basis on a reduced quadrature; when given, the volumetric term
            lambda/2 (ln J)^2 is integrated on it (selective reduced integration), which removes the
            volumetric locking of nearly incompressible bending on coarse cross-sections.
    """

    basis: Basis
    youngs_pa: np.ndarray
    density_kg_per_m3: np.ndarray
    core_index: np.ndarray
    axis_dofs: np.ndarray
    volumetric_basis: Basis | None = None  # reduced quadrature for the lambda term (anti-locking)


def breakpoints_along_rod(scene: Scene, max_size_m: float, grading: float = 0.0) -> np.ndarray:
    """Element boundaries in arc length: every core end is one, no element longer than max_size_m.

    Args:
        grading: in [0, 1): how much the elements shrink towards each core end and the clamp, where
            the stress is singular (0: uniform; 0.8: the end elements are about 5 times smaller).
    """
    cuts = np.unique(np.concatenate([[0.0, scene.length_m], scene.segment_bounds_m().ravel()]))
    pieces = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        n = max(1, int(math.ceil((b - a) / max_size_m - 1e-9)))
        t = np.linspace(0.0, 1.0, n + 1)
        t = t - grading * np.sin(2.0 * np.pi * t) / (2.0 * np.pi)
        pieces.append((a + (b - a) * t)[:-1])
    return np.concatenate([*pieces, [scene.length_m]])


def element_materials(scene: Scene, s_mid_m: np.ndarray, r_mid_m: np.ndarray) -> tuple[np.ndarray, ...]:
    """Young's modulus, density and core index of elements whose centres sit at (s, lateral r)."""
    core = np.full(s_mid_m.shape, -1, dtype=int)
    inside_radius = r_mid_m < 0.5 * scene.cores.diameter_m
    for k, (a, b) in enumerate(scene.segment_bounds_m()):
        core[inside_radius & (s_mid_m > a) & (s_mid_m < b)] = k
    in_core = core >= 0
    youngs = np.where(in_core, scene.cores.youngs_modulus_pa, scene.host.youngs_modulus_pa)
    rho = np.where(in_core, scene.cores.density_kg_per_m3, scene.host.density_kg_per_m3)
    return youngs, rho, core


class HyperelasticRod:
    """Residual, tangent and post-processing of one :class:`FemRodMesh` (vector field, blocked dofs)."""

    def __init__(self, mesh: FemRodMesh, poisson_ratio: float = DEFAULT_POISSON) -> None:
        b = mesh.basis
        self.mesh = mesh
        self.dim = b.mesh.dim()
        self.n_scalar = b.N
        self.n_dofs = self.dim * b.N
        self.dofs = b.element_dofs  # (nb, ne)
        nb, ne = self.dofs.shape
        self.grad_n = np.stack([b.basis[a][0].grad for a in range(nb)])  # (nb, d, ne, nq)
        self.value_n = np.stack([b.basis[a][0].value for a in range(nb)])  # (nb, ne, nq)
        self.dx = b.dx  # (ne, nq)
        self.x_ref = b.mapping.F(b.X)  # (d, ne, nq) reference coordinates of quadrature points
        mu, lam = lame_parameters(mesh.youngs_pa, poisson_ratio)
        self.mu, self.lam = mu[:, None], lam[:, None]
        # quadrature parts (grad N, dx, mu, lambda): one full, or a deviatoric full + volumetric reduced
        vb = mesh.volumetric_basis
        if vb is None:
            self.parts = [(self.grad_n, self.dx, self.mu, self.lam)]
        else:
            grad_red = np.stack([vb.basis[a][0].grad for a in range(nb)])
            self.parts = [(self.grad_n, self.dx, self.mu, 0.0 * self.lam), (grad_red, vb.dx, 0.0 * self.mu, self.lam)]
        self.poisson_ratio = poisson_ratio
        # vector dof of (element e, local a, component i): i * N + dofs[a, e]
        comp = np.arange(self.dim)[None, :, None] * self.n_scalar
        self.vdofs = (self.dofs.T[:, :, None] + comp.transpose(0, 2, 1)).reshape(ne, nb * self.dim)
        local = nb * self.dim
        rows = np.repeat(self.vdofs, local, axis=1).ravel()
        cols = np.tile(self.vdofs, (1, local)).ravel()
        pattern = sp.coo_matrix((np.arange(rows.size, dtype=float), (rows, cols)), shape=(self.n_dofs,) * 2)
        csr = pattern.tocsr()
        csr.sum_duplicates()
        self._indptr, self._indices = csr.indptr, csr.indices
        # position of each COO entry in the CSR data array
        order = np.lexsort((cols, rows))
        key = rows[order].astype(np.int64) * self.n_dofs + cols[order]
        uniq_first = np.r_[True, key[1:] != key[:-1]]
        pos_sorted = np.cumsum(uniq_first) - 1
        self._coo_to_csr = np.empty(rows.size, dtype=np.int64)
        self._coo_to_csr[order] = pos_sorted
        self._nnz = int(pos_sorted[-1]) + 1
        # clamp: every component of every scalar dof on the face y = 0
        clamp_scalar = np.flatnonzero(np.abs(b.doflocs[1]) < 1e-12)
        self.fixed = np.concatenate([clamp_scalar + i * self.n_scalar for i in range(self.dim)])
        self.free = np.setdiff1d(np.arange(self.n_dofs), self.fixed)

    # -- fields at quadrature points --------------------------------------------------------------
    def _element_u(self, u: np.ndarray) -> np.ndarray:
        return u.reshape(self.dim, self.n_scalar)[:, self.dofs]  # (d, nb, ne)

    def deformation_gradient(self, u: np.ndarray) -> np.ndarray:
        """F = I + grad u at every quadrature point, (d, d, ne, nq)."""
        grad_u = np.einsum("iae,ajeq->ijeq", self._element_u(u), self.grad_n)
        return grad_u + np.eye(self.dim)[:, :, None, None]

    def displacement_at_points(self, u: np.ndarray) -> np.ndarray:
        """u at every quadrature point, (d, ne, nq)."""
        return np.einsum("iae,aeq->ieq", self._element_u(u), self.value_n)

    # -- residual and tangent ---------------------------------------------------------------------
    def body_force(self, gravity_m_per_s2: float, lateral_m_per_s2: float) -> np.ndarray:
        """(d, ne) body force density: gravity along -y, a lateral imperfection along +x."""
        f = np.zeros((self.dim, self.dofs.shape[1]))
        f[0] = self.mesh.density_kg_per_m3 * lateral_m_per_s2
        f[1] = -self.mesh.density_kg_per_m3 * gravity_m_per_s2
        return f

    def external_and_magnetic(self, body_force: np.ndarray, p_mag: np.ndarray) -> np.ndarray:
        """Load vector of the dead loads: int f.v - int P_mag : grad v."""
        fe = np.einsum("ie,aeq,eq->eai", body_force, self.value_n, self.dx)
        fe -= np.einsum("ije,ajeq,eq->eai", p_mag, self.grad_n, self.dx)
        return self._scatter_vector(fe)

    def _scatter_vector(self, local: np.ndarray) -> np.ndarray:
        """Sum (ne, nb, d) element vectors into the global blocked vector."""
        ne, nb, d = local.shape
        idx = self.dofs.T[:, :, None] + np.arange(d)[None, None, :] * self.n_scalar
        return np.bincount(idx.ravel(), weights=local.ravel(), minlength=self.n_dofs)

    def residual(self, u: np.ndarray, load: np.ndarray) -> tuple[np.ndarray, float]:
        """Internal minus external force, and the smallest J (<= 0 means an inverted element)."""
        ue = self._element_u(u)
        re: np.ndarray = np.zeros(0)
        jmin = math.inf
        for grad_n, dx, mu, lam in self.parts:
            F = np.einsum("iae,ajeq->ijeq", ue, grad_n) + np.eye(self.dim)[:, :, None, None]
            with np.errstate(invalid="ignore", divide="ignore"):
                P, J = first_piola(F, mu, lam)
            part = np.einsum("ijeq,ajeq,eq->eai", P, grad_n, dx)
            re = part if re.size == 0 else re + part
            jmin = min(jmin, float(np.min(J)))
        return self._scatter_vector(re) - load, jmin

    def tangent(self, u: np.ndarray) -> sp.csr_matrix:
        """Tangent stiffness d(residual)/du (symmetric).

        With g_a = dN_a/dX and the spatial gradient h_a = F^-T g_a, the contraction
        g_a,J A_iJkL g_b,L of :func:`tangent_modulus` is
        mu (g_a . g_b) delta_ik + (mu - lambda ln J) h_a,k h_b,i + lambda h_a,i h_b,k,
        which is assembled here as batched matrix products over the quadrature points.
        """
        ue = self._element_u(u)
        nb, ne = self.dofs.shape
        d = self.dim
        ke = np.zeros((ne, nb, d, nb, d))
        for grad_n, dx, mu, lam in self.parts:
            F = np.einsum("iae,ajeq->ijeq", ue, grad_n) + np.eye(d)[:, :, None, None]
            Finv, J = _inv_det(F)
            with np.errstate(invalid="ignore", divide="ignore"):
                lnJ = np.log(J)
            g = np.moveaxis(grad_n, 2, 0)  # (ne, nb, d, nq)
            h = np.einsum("eajq,jkeq->eakq", g, Finv)  # spatial gradients
            G = g.reshape(ne, nb * d, -1)  # rows (a, J)
            Hm = h.reshape(ne, nb * d, -1)  # rows (a, i)
            w_mu = (mu * dx)[:, None, :]
            w_2 = ((mu - lam * lnJ) * dx)[:, None, :]
            w_lam = (lam * dx)[:, None, :]
            # mu g_a . g_b: the (a, J), (b, J) blocks summed over J
            gg = np.einsum("eajbj->eab", np.matmul(G * w_mu, np.swapaxes(G, 1, 2)).reshape(ne, nb, d, nb, d))
            hh_lam = np.matmul(Hm * w_lam, np.swapaxes(Hm, 1, 2)).reshape(ne, nb, d, nb, d)  # (a,i),(b,k)
            hh_2 = np.matmul(Hm * w_2, np.swapaxes(Hm, 1, 2)).reshape(ne, nb, d, nb, d)  # (a,k),(b,i)
            ke += hh_lam + hh_2.transpose(0, 1, 4, 3, 2)
            ke += gg[:, :, None, :, None] * np.eye(d)[None, None, :, None, :]
        csr_data = np.bincount(self._coo_to_csr, weights=ke.reshape(-1), minlength=self._nnz)
        return sp.csr_matrix((csr_data, self._indices, self._indptr), shape=(self.n_dofs,) * 2)

    # -- post-processing --------------------------------------------------------------------------
    def core_centroids(self, u: np.ndarray, n_cores: int) -> np.ndarray:
        """(K, d) centroid of each core in the deformed configuration, int x J dV / int J dV."""
        x = self.x_ref + self.displacement_at_points(u)
        _, J = _inv_det(self.deformation_gradient(u))
        w = J * self.dx
        out = np.zeros((n_cores, self.dim))
        for k in range(n_cores):
            e = self.mesh.core_index == k
            out[k] = np.einsum("ieq,eq->i", x[:, e], w[e]) / w[e].sum()
        return out

    def axis_positions(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(arc length s, deformed (x, y)) of the axis nodes, clamp to tip."""
        nodes = self.mesh.axis_dofs
        X = self.mesh.basis.doflocs[:, nodes]
        U = u.reshape(self.dim, self.n_scalar)[:, nodes]
        return -X[1], (X + U)[:2].T


# -- factorisation with inertia -----------------------------------------------------------------
def factorise_with_inertia(k_free: sp.spmatrix) -> tuple[Any, int, float]:
    """LDL^T-like factorisation (SuperLU, symmetric ordering, no pivoting) and its inertia.

    With the same permutation on rows and columns and no pivoting the diagonal of U is the D of
    P K P^T = L D L^T, and by Sylvester's law the number of negative pivots is the number of negative
    eigenvalues of K. Returns (factor, negative_pivots, smallest |pivot| / largest |pivot|).
    """
    lu = sla.splu(
        k_free.tocsc(),
        permc_spec="COLAMD",
        diag_pivot_thresh=0.0,
        options={"SymmetricMode": True},
    )
    piv = lu.U.diagonal()
    mag = np.abs(piv)
    return lu, int(np.sum(piv < 0)), float(mag.min() / max(mag.max(), 1e-300))


# -- Newton with load stepping ------------------------------------------------------------------
@dataclass
class SolverSettings:
    """Newton and continuation knobs (the module's options map onto these)."""

    rtol: float = 1e-9  # residual norm relative to the full external load
    utol_m: float = 1e-11  # or: a Newton correction this small (m) from a residual below 1e-4
    max_newton_per_step: int = 12
    max_newton_total: int = 400
    initial_steps: int = 4  # field ramp: number of equal steps to start with
    min_step: float = 1.0 / 512.0
    max_newton_predicted: int = 25  # Newton iterations allowed from a predictor's guess


@dataclass
class PathState:
    """Where the continuation stands and what it cost."""

    u: np.ndarray
    newton_iterations: int = 0
    steps: int = 0
    cuts: int = 0
    converged: bool = True
    message: str = ""
    last_negative: int = 0  # negative pivots of the last Newton factorisation


def _newton(
    rod: HyperelasticRod,
    u: np.ndarray,
    load: np.ndarray,
    scale: float,
    s: SolverSettings,
    state: PathState,
    damped: bool = False,
) -> tuple[np.ndarray, bool]:
    """Newton from u at a fixed load; returns (u, converged). Never returns NaN as converged.

    ``damped`` halves an update while it does not lower the residual (used from a predictor's guess,
    where full steps oscillate); otherwise an update is halved only while it would invert an element.
    """
    free = rod.free
    r, jmin = rod.residual(u, load)
    for _ in range(s.max_newton_per_step):
        if not (jmin > 0.0) or not np.all(np.isfinite(r[free])):
            return u, False
        r_norm = np.linalg.norm(r[free])
        if r_norm <= s.rtol * scale:
            return u, True
        if state.newton_iterations >= s.max_newton_total:
            return u, False
        state.newton_iterations += 1
        k = rod.tangent(u)[free][:, free]
        try:
            lu, state.last_negative, _ = factorise_with_inertia(k)
            du = lu.solve(-r[free])
        except RuntimeError:  # singular factor
            return u, False
        if not np.all(np.isfinite(du)):
            return u, False
        step = 1.0  # (a line search on the energy slows a slender rod down: none here)
        for _ in range(8):
            trial = u.copy()
            trial[free] += step * du
            r_trial, j_trial = rod.residual(trial, load)
            if j_trial > 0.0 and (not damped or step < 0.1 or np.linalg.norm(r_trial[free]) < r_norm):
                break
            step *= 0.5
        u, r, jmin = trial, r_trial, j_trial
        # round-off floor: a tiny full correction from an already small residual is convergence
        if step == 1.0 and np.max(np.abs(du)) <= s.utol_m and r_norm <= 1e-4 * scale and jmin > 0.0:
            return u, True
    return u, bool(jmin > 0.0 and np.linalg.norm(r[free]) <= s.rtol * scale)


def continuation(
    rod: HyperelasticRod,
    state: PathState,
    load_at: Callable[[float], np.ndarray],
    scale: float,
    s: SolverSettings,
    first_step: float = 1.0,
    keep_stable: bool = False,
) -> PathState:
    """Follow load_at(t) for t from 0 to 1 with adaptive steps (halve on failure, grow on ease).

    Each step starts from the last converged point (a secant predictor in displacements overshoots
    badly: extrapolating a large rotation linearly stretches the rod).

    Args:
        load_at: t -> global load vector.
        scale: force scale of the convergence test.
        keep_stable: cut a step that lands on an unstable equilibrium (the imperfect path: a big
            step past a bifurcation can land on the complementary, unstable branch), down to
            ``min_step``, where it is accepted as a genuine loss of stability.
    """
    t, dt = 0.0, first_step
    while t < 1.0 - 1e-12 and state.converged:
        dt = min(dt, 1.0 - t)
        before = state.newton_iterations
        u_new, ok = _newton(rod, state.u, load_at(t + dt), scale, s, state)
        used = state.newton_iterations - before
        if ok and keep_stable and state.last_negative > 0 and dt > 4.0 * s.min_step:
            ok = False
        if ok:
            t += dt
            state.u = u_new
            state.steps += 1
            if used <= 5:
                dt *= 1.5
        else:
            state.cuts += 1
            dt *= 0.5
            if state.newton_iterations >= s.max_newton_total:
                state.converged = False
                state.message = f"Newton iteration cap ({s.max_newton_total}) reached at load t={t:.3f}"
            elif dt < s.min_step:
                state.converged = False
                state.message = f"load step fell below {s.min_step:.2e} at load t={t:.3f}"
    return state


def stability(rod: HyperelasticRod, u: np.ndarray) -> dict[str, Any]:
    """Inertia of the tangent at u: stable when it has no negative eigenvalue."""
    t0 = time.perf_counter()
    k = rod.tangent(u)[rod.free][:, rod.free]
    try:
        _, negative, ratio = factorise_with_inertia(k)
    except RuntimeError:
        return {
            "stability_checked": True,
            "negative_eigenvalues": -1,
            "stable": False,
            "stability_time_s": time.perf_counter() - t0,
        }
    return {
        "stability_checked": True,
        "negative_eigenvalues": negative,
        "min_pivot_ratio": ratio,
        "stable": negative == 0,
        "stability_time_s": time.perf_counter() - t0,
    }


# -- one design, end to end ---------------------------------------------------------------------
def remanence_per_element(scene: Scene, rod: HyperelasticRod, phi_rad: np.ndarray) -> np.ndarray:
    """(d, ne) referential remanence Br (sin phi_k, -cos phi_k, 0) inside core k, 0 in the host."""
    core = rod.mesh.core_index
    br = np.zeros((rod.dim, core.size))
    inside = core >= 0
    phi = np.asarray(phi_rad, dtype=float)[core[inside]]
    br[0, inside] = scene.cores.remanence_tesla * np.sin(phi)
    br[1, inside] = -scene.cores.remanence_tesla * np.cos(phi)
    return br


def elastica_predictor(
    rod: HyperelasticRod, scene: Scene, phi_rad: np.ndarray, field_tesla: FieldLike
) -> np.ndarray | None:
    """Displacement guess from the elastica: each cross-section moved rigidly onto its centreline.

    Returns None when the elastica is not available or did not converge (the FEM then ramps).
    """
    try:
        from tentacle_core.physics import elastica

        res = elastica.MODEL.solve(scene, phi_rad, field_tesla)
    except Exception:
        return None
    if not res.converged or not np.all(np.isfinite(res.centreline_m)):
        return None
    s_c, c = np.asarray(res.s_m), np.asarray(res.centreline_m)
    seg = np.diff(c, axis=0)
    # tangent angle from -y (counter-clockwise) at segment midpoints, 0 at the clamp
    s_theta = np.r_[0.0, 0.5 * (s_c[1:] + s_c[:-1]), s_c[-1]]
    theta_mid = np.arctan2(seg[:, 0], -seg[:, 1])
    theta_k = np.r_[0.0, theta_mid, theta_mid[-1]]
    s_f = np.linspace(0.0, s_c[-1], 4001)
    th = np.interp(s_f, s_theta, theta_k)
    kappa_f = np.gradient(th, s_f)
    step = np.diff(s_f)[:, None] * 0.5 * (np.c_[np.sin(th), -np.cos(th)][1:] + np.c_[np.sin(th), -np.cos(th)][:-1])
    c_f = np.vstack([[0.0, 0.0], np.cumsum(step, axis=0)])
    X = rod.mesh.basis.doflocs
    s = np.clip(-X[1], 0.0, s_c[-1])
    cx, cy = np.interp(s, s_f, c_f[:, 0]), np.interp(s, s_f, c_f[:, 1])
    theta, kappa = np.interp(s, s_f, th), np.interp(s, s_f, kappa_f)
    # lateral offset that keeps the volume (J = 1) of a section bent to curvature kappa:
    # x' - kappa x'^2 / 2 = x  (the fibre on the inside of the bend is shortened by 1 - kappa x')
    x_lat = X[0]
    arg = np.clip(1.0 - 2.0 * kappa * x_lat, 1e-6, None)
    safe = np.abs(kappa) > 1e-9
    x_new = np.where(safe, (1.0 - np.sqrt(arg)) / np.where(safe, kappa, 1.0), x_lat)
    # the rotation taking (0, -1) to (sin theta, -cos theta) takes (1, 0) to (cos theta, sin theta)
    pos = np.array(X, dtype=float)
    pos[0] = cx + np.cos(theta) * x_new
    pos[1] = cy + np.sin(theta) * x_new
    u = (pos - X).reshape(-1)
    u[rod.fixed] = 0.0
    return u


def solve_design(
    model_name: str,
    rod: HyperelasticRod,
    scene: Scene,
    phi_rad: np.ndarray,
    field_tesla: FieldLike,
    settings: SolverSettings,
    imperfection: float = 0.0,
    check_stability: bool = True,
    predictor: Callable[[HyperelasticRod, Scene, np.ndarray, FieldLike], np.ndarray | None] | None = None,
) -> ForwardResult:
    """Gravity first (the reference pose), then the field ramped 0 -> B, then the imperfection removed.

    Args:
        imperfection: a lateral body force of ``imperfection * g`` along +x, applied before the
            field ramp (which then keeps to stable equilibria) and removed afterwards, so that a symmetric (antiparallel) buckling branch is left
            in one direction; 0 follows the symmetric path as it is.
        predictor: optional (rod, scene, phi, field) -> displacement guess at the full load (e.g.
            :func:`elastica_predictor`); Newton starts there, and the field ramp is the fallback.

    Returns:
        ForwardResult (never raises on a failed solve: the status says not_converged).
    """
    from tentacle_core.physics.base import STATUS_NOT_CONVERGED, STATUS_OK, STATUS_UNSTABLE, ForwardResult

    t0 = time.perf_counter()
    d = rod.dim
    g = scene.gravity_m_per_s2
    no_field = np.zeros(d)
    # the field's components as they are (Bz too in 3D): the continuum feels F Br . B, for which the
    # phi - alpha identity of the rod models is not exact (physics/field.py)
    field = as_field(field_tesla)
    field_vec = field.components_tesla[:d]
    has_field = bool(np.any(field_vec != 0.0))
    f_grav = rod.external_and_magnetic(
        rod.body_force(g, 0.0), magnetic_piola(np.zeros((d, rod.dofs.shape[1])), no_field)
    )
    br = remanence_per_element(scene, rod, phi_rad)
    f_mag = rod.external_and_magnetic(np.zeros((d, rod.dofs.shape[1])), magnetic_piola(br, field_vec))
    f_imp = rod.external_and_magnetic(
        rod.body_force(0.0, imperfection * g), magnetic_piola(np.zeros_like(br), no_field)
    )
    free = rod.free
    scale = float(max(np.linalg.norm(v[free]) for v in (f_grav, f_mag, f_imp)))
    scale = scale if scale > 0.0 else 1.0

    state = PathState(u=np.zeros(rod.n_dofs))
    continuation(rod, state, lambda t: t * f_grav, scale, settings, first_step=1.0)
    u_ref = state.u.copy()
    poi_ref = rod.core_centroids(u_ref, scene.n_segments) if state.converged else None
    if state.converged and imperfection != 0.0:  # seed the branch before the field comes
        continuation(rod, state, lambda t: f_grav + t * f_imp, scale, settings, first_step=1.0)
    predicted = False
    if state.converged and has_field and predictor is not None:
        # Newton at the full load from a rod model's shape; fall back to the ramp if it fails
        guess = predictor(rod, scene, phi_rad, field)
        if guess is not None:
            trial = PathState(u=guess, newton_iterations=state.newton_iterations)
            u_new, ok = _newton(
                rod,
                guess,
                f_grav + f_mag + f_imp,
                scale,
                replace(settings, max_newton_per_step=settings.max_newton_predicted),
                trial,
                damped=True,
            )
            state.newton_iterations = trial.newton_iterations
            if ok:
                state.u, state.steps, predicted = u_new, state.steps + 1, True
    if state.converged and has_field and not predicted:
        continuation(
            rod,
            state,
            lambda t: f_grav + f_imp + t * f_mag,
            scale,
            settings,
            first_step=1.0 / settings.initial_steps,
            keep_stable=imperfection != 0.0,
        )
    if state.converged and imperfection != 0.0:
        continuation(
            rod, state, lambda t: f_grav + f_mag + (1.0 - t) * f_imp, scale, settings, first_step=1.0, keep_stable=True
        )

    diagnostics: dict[str, Any] = {
        "newton_iterations": state.newton_iterations,
        "load_steps": state.steps,
        "step_cuts": state.cuts,
        "dofs": rod.n_dofs,
        "elements": int(rod.dofs.shape[1]),
        "poisson_ratio_numerical": rod.poisson_ratio,
        "imperfection": imperfection,
        "predictor_used": predicted,
        "magneto_elastic_number": scene.magneto_elastic_number(field.tesla),
        **field.describe(),
        "out_of_plane_field_used": d == 3,
    }
    s_m, centre = rod.axis_positions(state.u)
    n_k = scene.n_segments
    if not state.converged:
        nan = np.full(n_k, np.nan)
        return ForwardResult(
            model_name,
            s_m,
            np.full_like(centre, np.nan),
            np.full((n_k, 2), np.nan),
            nan,
            nan.copy(),
            converged=False,
            stable=False,
            status=STATUS_NOT_CONVERGED,
            message=state.message,
            diagnostics=diagnostics,
            solve_time_s=time.perf_counter() - t0,
        )
    poi = rod.core_centroids(state.u, n_k)
    stable = True
    status, message = STATUS_OK, ""
    if check_stability:
        diagnostics.update(stability(rod, state.u))
        stable = bool(diagnostics["stable"])
        if not stable:
            status = STATUS_UNSTABLE
            message = (
                f"the tangent stiffness has {diagnostics['negative_eigenvalues']} negative "
                "eigenvalue(s): this equilibrium is not a local energy minimum"
            )
    else:
        diagnostics["stability_checked"] = False
        stable = False
        message = "stability not checked (check_stability=False); stable is reported False"
    assert poi_ref is not None  # converged above, or returned not_converged
    return ForwardResult(
        model=model_name,
        s_m=s_m,
        centreline_m=centre,
        poi_xy_m=poi[:, :2],
        dx_m=poi[:, 0] - poi_ref[:, 0],
        dy_m=poi[:, 1] - poi_ref[:, 1],
        converged=True,
        stable=stable,
        status=status,
        message=message,
        diagnostics=diagnostics,
        solve_time_s=time.perf_counter() - t0,
    )


# -- the model object both modules expose -------------------------------------------------------
#: options of ``solve`` common to fem2d and fem3d, with their defaults
COMMON_OPTIONS: dict[str, Any] = {
    "poisson_ratio": DEFAULT_POISSON,  # numerical nu of the nearly incompressible solid
    "imperfection": 0.0,  # lateral body force along +x in units of g, ramped in, then removed
    "check_stability": True,  # inertia of the tangent at the solution
    "rtol": 1e-9,  # Newton: residual relative to the full load
    "max_newton_total": 400,  # Newton iteration cap over the whole load path -> not_converged
    "initial_steps": 4,  # the field ramp starts with steps of 1/initial_steps
    "predictor": "none",  # "elastica": start Newton from the elastica's shape (ramp as fallback)
}


def refuse_boundary_extras(model_name: str, scene: Scene) -> None:
    """The FEMs clamp the rod's whole end face rigidly and carry no point mass: refuse a scene that has them.

    Raises:
        InputError: the scene has a compliant clamp or a tip mass.
    """
    from tentacle_core.physics.base import InputError

    if scene.has_boundary_extras:
        raise InputError(
            f"{model_name}: scene '{scene.name}' has a compliant clamp ({scene.clamp_compliance_rad_per_nm:g} rad/(N m)) "
            f"or a tip mass ({scene.tip_mass_kg * 1e6:g} mg); the FEM clamps its end face rigidly and has no point "
            "mass: use the elastica (or set both to 0)"
        )


class FemModel:
    """A scikit-fem forward model (docs/physics.md) built from a mesh function; ``solve`` never raises on a
    failed solve (the status says so), only on a malformed request."""

    def __init__(
        self,
        name: str,
        build_mesh: Callable[[Scene, int], FemRodMesh],
        n_levels: int,
        default_level: int,
        predictor: str = "none",
    ) -> None:
        self.name = name
        self._build_mesh = build_mesh
        self.n_levels = n_levels
        self.default_options = {"mesh_level": default_level, **COMMON_OPTIONS, "predictor": predictor}
        self._cache: dict[tuple[Any, ...], HyperelasticRod] = {}

    def rod_for(self, scene: Scene, mesh_level: int, poisson_ratio: float) -> HyperelasticRod:
        """The meshed rod of a scene and level (cached: Newton reuses its sparsity pattern)."""
        key = (scene.fingerprint(), mesh_level, poisson_ratio)
        if key not in self._cache:
            if len(self._cache) >= 4:
                self._cache.clear()
            self._cache[key] = HyperelasticRod(self._build_mesh(scene, mesh_level), poisson_ratio)
        return self._cache[key]

    def options(self, options: dict[str, Any]) -> dict[str, Any]:
        """The options merged over the defaults.

        Raises:
            InputError: an unknown option, a mesh level out of range or a Poisson ratio not in (0, 0.5).
        """
        from tentacle_core.physics.base import InputError

        unknown = set(options) - set(self.default_options)
        if unknown:
            raise InputError(
                f"{self.name}: unknown option(s) {sorted(unknown)}; expected some of {sorted(self.default_options)}"
            )
        opts = {**self.default_options, **options}
        if not 0 <= int(opts["mesh_level"]) < self.n_levels:
            raise InputError(f"{self.name}: mesh_level must be in 0..{self.n_levels - 1}, got {opts['mesh_level']}")
        if not 0.0 < float(opts["poisson_ratio"]) < 0.5:
            raise InputError(
                f"{self.name}: poisson_ratio must lie in (0, 0.5) (0.5 itself would need a "
                f"mixed formulation), got {opts['poisson_ratio']}"
            )
        if opts["predictor"] not in ("none", "elastica"):
            raise InputError(f"{self.name}: predictor must be 'none' or 'elastica', got {opts['predictor']!r}")
        return opts

    def solve(self, scene: Scene, phi_rad: np.ndarray, field_tesla: FieldLike, **options: Any) -> ForwardResult:
        """Equilibrium of one design (ForwardResult); options as in ``default_options``.

        Raises:
            InputError: malformed angles, field or options.
        """
        from tentacle_core.physics.base import check_design

        t0 = time.perf_counter()
        b = as_field(field_tesla)
        phi, _ = check_design(scene, phi_rad, b.tesla)
        refuse_boundary_extras(self.name, scene)
        opts = self.options(options)
        rod = self.rod_for(scene, int(opts["mesh_level"]), float(opts["poisson_ratio"]))
        settings = SolverSettings(
            rtol=float(opts["rtol"]),
            max_newton_total=int(opts["max_newton_total"]),
            initial_steps=int(opts["initial_steps"]),
        )
        result = solve_design(
            self.name,
            rod,
            scene,
            phi,
            b,
            settings,
            imperfection=float(opts["imperfection"]),
            check_stability=bool(opts["check_stability"]),
            predictor=elastica_predictor if opts["predictor"] == "elastica" else None,
        )
        result.diagnostics["mesh_level"] = int(opts["mesh_level"])
        result.solve_time_s = time.perf_counter() - t0
        return result

    def solve_batch(self, scene: Scene, phi_rad: np.ndarray, field_tesla: FieldLike, **options: Any) -> BatchResult:
        """One design after another (BatchResult); the FEM does not batch."""
        from tentacle_core.physics.base import solve_batch_by_loop

        return solve_batch_by_loop(self, scene, phi_rad, field_tesla, **options)
