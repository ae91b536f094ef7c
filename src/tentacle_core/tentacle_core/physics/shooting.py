"""An independent check of the elastica: shooting on the boundary value problem (scipy solve_ivp).

The same physics as :mod:`.elastica`, written as the Euler-Lagrange ODE of its energy:

    theta' = M / EI,     M' = -m (Bx cos(theta + phi) + By sin(theta + phi)) + W(s) sin(theta),
    x' = sin(theta),     y' = -cos(theta),

(the field's components (Bx, By) in ``tentacle_base`` as they are, not through the phi - alpha
identity the elastica uses, so that the two check each other at any field angle; for the scalar B
along -y, (Bx, By) = (0, -B) and the couple is m B sin(theta + phi)),
with W(s) the weight of the rod beyond s plus the tip mass's weight m_tip g, a clamp of compliance c
(theta(0) = c M(0); c = 0: rigid) and free (M(L) = 0: a point weight at the tip carries no couple). The unknown
clamp moment M(0) is found by the secant method on M(L) = 0; the ODE is integrated piece by piece
between the core ends (where m, phi, EI and w jump) with DOP853 at tight tolerances. Core centroids
come from the integrals of x and y over each core. Used by the tests; not registered in get_model.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import newton

from tentacle_core.physics.base import STATUS_NOT_CONVERGED, STATUS_OK, ForwardResult, InputError, check_inputs
from tentacle_core.physics.field import FieldLike, FieldVector, as_field
from tentacle_core.scene import Scene


class ShootingModel:
    """Single shooting on M(0); continuation in the field for the initial guess."""

    name = "shooting"

    def __init__(self, rtol: float = 1e-12, atol: float = 1e-15, max_abs_theta_rad: float = 4 * np.pi) -> None:
        self.rtol, self.atol, self.max_abs_theta_rad = rtol, atol, max_abs_theta_rad

    def _pieces(self, scene: Scene, phi: np.ndarray) -> list[tuple[float, float, float, float, float, int]]:
        """(start, end, EI, w, m, segment) of each uniform piece of the rod, with its phi."""
        length = scene.length_m
        breaks = np.unique(np.concatenate([[0.0, length], scene.segment_bounds_m().ravel()]))
        pieces = []
        for a, b in zip(breaks[:-1], breaks[1:]):
            if b - a <= 1e-12 * length:
                continue
            p = scene.section_properties(np.array([0.5 * (a + b)]))
            seg = int(p.segment_index[0])
            pieces.append(
                (
                    float(a),
                    float(b),
                    float(p.bending_stiffness_n_m2[0]),
                    float(p.weight_n_per_m[0]),
                    float(p.magnetic_moment_a_m[0]),
                    seg,
                )
            )
        return pieces

    def _clamp_and_tip(self, scene: Scene) -> tuple[float, float]:
        """(clamp compliance rad/(N m), tip weight N) of the rod solved: the scene's."""
        return scene.clamp_compliance_rad_per_nm, scene.tip_weight_n

    def integrate(
        self, scene: Scene, phi: np.ndarray, field_tesla: FieldLike, clamp_moment_n_m: float, dense: bool = False
    ) -> dict[str, Any]:
        """Integrate from the clamp with M(0) = ``clamp_moment_n_m``; return the end state and integrals."""
        bx, by, _bz = as_field(field_tesla).components_tesla
        pieces = self._pieces(scene, phi)
        compliance, tip_weight = self._clamp_and_tip(scene)
        weights = [w * (b - a) for a, b, _, w, _, _ in pieces]
        # weight beyond each piece's end (the tip mass hangs beyond all of them)
        beyond_end = np.cumsum(weights[::-1])[::-1] - np.array(weights) + tip_weight
        theta0 = compliance * clamp_moment_n_m  # the clamp turns with the moment it carries
        state = np.array([theta0, clamp_moment_n_m, 0.0, 0.0, 0.0, 0.0])  # theta, M, x, y, int x, int y
        marks = [state.copy()]
        s_out, xy_out = [np.zeros(1)], [np.zeros((1, 2))]
        for (a, b, ei, w, m, seg), w_end in zip(pieces, beyond_end):
            phi_k = float(phi[seg]) if seg >= 0 else 0.0

            def rhs(
                s: float,
                u: np.ndarray,
                ei: float = ei,
                w: float = w,
                m: float = m,
                phi_k: float = phi_k,
                b: float = b,
                w_end: float = w_end,
            ) -> np.ndarray:
                th = u[0]
                beyond = w_end + w * (b - s)
                return np.array(
                    [
                        u[1] / ei,
                        -m * (bx * np.cos(th + phi_k) + by * np.sin(th + phi_k)) + beyond * np.sin(th),
                        np.sin(th),
                        -np.cos(th),
                        u[2],
                        u[3],
                    ]
                )

            def wound_up(s: float, u: np.ndarray) -> float:
                return self.max_abs_theta_rad - abs(u[0])

            wound_up.terminal = True  # type: ignore[attr-defined]
            sol = solve_ivp(
                rhs, (a, b), state, method="DOP853", rtol=self.rtol, atol=self.atol, dense_output=dense, events=wound_up
            )
            if sol.status != 0:
                raise RuntimeError(
                    f"solve_ivp stopped on [{a}, {b}] m: {sol.message} (|theta| > "
                    f"{self.max_abs_theta_rad} rad means a wrong clamp moment)"
                )
            state = sol.y[:, -1].copy()
            marks.append(state.copy())
            if dense:
                ss = np.linspace(a, b, 33)[1:]
                s_out.append(ss)
                xy_out.append(sol.sol(ss)[2:4].T)
        return {
            "end": state,
            "marks": marks,
            "pieces": pieces,
            "s": np.concatenate(s_out),
            "xy": np.concatenate(xy_out),
        }

    def solve(
        self,
        scene: Scene,
        phi_rad: Any,
        field_tesla: FieldLike,
        initial_moment_n_m: float | None = None,
        n_steps: int = 16,
        **options: Any,
    ) -> ForwardResult:
        """Equilibrium of one design by shooting.

        Args:
            initial_moment_n_m: guess for the clamp moment at the full field (e.g. from elastica);
                without it the field is ramped in ``n_steps`` steps, each starting from the last.
        Raises:
            InputError: malformed angles or field.
        """
        t0 = time.perf_counter()
        field_vector = as_field(field_tesla)
        phi, _ = check_inputs(scene, phi_rad, field_vector.tesla)
        if phi.ndim != 1:
            raise InputError(f"shooting solves one design, got angles of shape {phi.shape}")
        scale = scene.bending_stiffness(True) / scene.length_m

        def residual(m0: float, b: FieldVector) -> float:
            return self.integrate(scene, phi, b, m0)["end"][1] / scale

        converged = True
        try:
            if initial_moment_n_m is not None:
                fields, m0 = [field_vector], float(initial_moment_n_m)
            else:
                fields, m0 = [field_vector.scaled(t) for t in np.linspace(0.0, 1.0, n_steps + 1)[1:]], 0.0
            for b in fields:
                m0 = float(
                    newton(residual, m0, x1=m0 + 1e-3 * scale, args=(b,), tol=1e-14 * scale, rtol=1e-13, maxiter=100)
                )
            converged = abs(residual(m0, field_vector)) < 1e-9
        except (RuntimeError, OverflowError, FloatingPointError):
            converged = False
        k = scene.n_segments
        if converged:
            out = self.integrate(scene, phi, field_vector, m0, dense=True)
            poi = np.zeros((k, 2))
            for (_a, _b, *_rest, seg), before, after in zip(out["pieces"], out["marks"][:-1], out["marks"][1:]):
                if seg >= 0:
                    poi[seg] += (after[4:6] - before[4:6]) / scene.cores.length_m
            straight = np.stack([np.zeros(k), -np.asarray(scene.cores.centres_m)], axis=1)
            d = poi - straight
            s, xy = out["s"], out["xy"]
        else:
            poi = d = np.full((k, 2), np.nan)
            s, xy = np.zeros(1), np.full((1, 2), np.nan)
        return ForwardResult(
            model=self.name,
            s_m=s,
            centreline_m=xy,
            poi_xy_m=poi,
            dx_m=d[:, 0],
            dy_m=d[:, 1],
            converged=converged,
            stable=False,
            status=STATUS_OK if converged else STATUS_NOT_CONVERGED,
            message="" if converged else "shooting did not converge (secant on M(L) = 0 failed)",
            diagnostics={
                "clamp_moment_n_m": m0 if converged else float("nan"),
                "stability": "not checked by shooting (use elastica's Hessian)",
                **field_vector.describe(),
            },
            solve_time_s=time.perf_counter() - t0,
        )


MODEL = ShootingModel()
