"""Multi-shape design: one magnetisation that makes shape S_j at field B_j for every pair j.

The problem is the single-shape one (:mod:`.inverse`) with the residuals of all pairs stacked, each
divided by its own tolerance so that a 1 mm shape counts as much as a 10 mm one:

    min over phi of  sum_j | (dx(phi, B_j) - d_j) / tol_j |^2.

Every field enters through the identity of :mod:`tentacle_core.physics.field`: a field of signed
strength b at angle alpha on the magnetisation phi is the one-axis field |b| on phi - a with
a = alpha (+ pi when b < 0). So the grid dataset and the surrogate of one strength serve every angle
and sign, and all pairs of one strength verify in ONE batched elastica call.

Steps (each a function below):

1. **screen** every grid design at every pair (the babble dataset, re-indexed by the angle shift;
   exact for angles on the grid, the nearest grid shift otherwise) and keep distinct basins;
2. **refine on the surrogate** (stacked Levenberg-Marquardt) when every pair's strength has one,
   then **on the physics** (stacked, batched, forward-difference Jacobians), both the
   :mod:`.levenberg_marquardt` routines of the single-shape solver;
3. **verify**: converged and stable at every field; per-shape and worst errors;
4. **walk the path**: the coil moves the field along the straight line from B_j to B_(j+1); the
   equilibrium is followed along it (Newton warm-started from the previous sample) and must stay a
   stable minimum without a jump (a jump that does not shrink when the step is halved is a
   snap-through) and must arrive at the shape verified at B_(j+1) (else the order of the fields
   matters: the trial would see another shape);
5. **decide**: feasible when every pair is within its tolerance; otherwise each pair is also tried
   alone (is it the pair or the combination that cannot be made?), the limiting pair is the one with
   the largest error / tolerance among those unreachable alone (among all when each is reachable
   alone), and the verified deflections are the nearest reachable set. Robust (the default), every
   candidate within tolerance at every pair is evaluated for the scene's fabrication tolerances
   (:mod:`.robust`; one made tentacle is the same at every field) and the least sensitive is the one
   verified; the result carries its expected error, per shape and for the set.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from threadpoolctl import ThreadpoolController

from tentacle_core.design.inverse import (
    DesignRequest,
    DesignRequestError,
    DesignResult,
    DesignSolver,
    distinct_rows,
)
from tentacle_core.design.levenberg_marquardt import physics_lm, surrogate_lm
from tentacle_core.design.paper_baseline import mape
from tentacle_core.design.robust import DEFAULTS as ROBUST_DEFAULTS
from tentacle_core.design.robust import ExpectedError, ShapePair, expected_errors, least_sensitive
from tentacle_core.physics import get_model
from tentacle_core.physics.dataset import grid_angles_rad
from tentacle_core.physics.elastica import follow_field_path
from tentacle_core.physics.field import FieldVector, as_field

#: defaults of the ``multishape`` section of config/design.yaml
DEFAULTS: dict[str, Any] = {
    "max_shapes": 8,  # more pairs than this in one request are refused
    "n_starts": 16,  # distinct grid basins refined on the surrogate (a set's landscape is sharper than one shape's)
    "surrogate_iterations": 12,  # LM steps on the stacked surrogate (the physics LM finishes the job)
    "physics_candidates_without_surrogate": 6,  # grid starts taken to the physics where no surrogate exists
    "physics_iterations_without_surrogate": 12,  # LM steps on the physics from grid starts
    "path_samples": 10,  # samples of each straight field path B_j -> B_(j+1)
    "path_jump_rad": 0.15,  # a larger change of any tangent angle between samples is examined
    "path_refinements": 5,  # ... by halving the step this often; a jump that survives is a snap
    "path_match_rad": 1.0e-3,  # the path must end this close to the shape verified at B_(j+1)
}


#: BLAS threads are limited to one inside a design: its matrices are small (16 starts x 6 residuals
#: x 128 units), and multi-threaded OpenBLAS on a shared 2-core machine turned a 0.1 ms product into
#: 2 ms (measured), the surrogate LM from 30 ms into 1.7 s
_BLAS = ThreadpoolController()

#: LM evaluations warm-start from the previous shapes when no angle moved more than this (rad)
WARM_START_RAD = 0.5


@dataclass(frozen=True)
class ShapeRequest:
    """One (shape, field) pair: desired deflection per segment (m) at a field."""

    desired_dx_m: np.ndarray
    field: FieldVector

    @property
    def shift_rad(self) -> float:
        """a of the module docstring: the one-axis equivalent of this field is phi - a at |b|."""
        return self.field.angle_rad + (math.pi if self.field.tesla < 0 else 0.0)


@dataclass
class PathCheck:
    """What following the equilibrium along the field path found."""

    stable: bool
    message: str
    n_solves: int = 0
    max_step_change_rad: float = 0.0  # largest tangent-angle change between accepted samples
    legs: list[dict[str, Any]] = field(default_factory=list)


@dataclass
class MultiShapeResult:
    """The answer to one multi-shape request (SI units, angles in radians, arrays shape by shape)."""

    phi_rad: np.ndarray  # (K,)
    fields: list[FieldVector]
    desired_dx_m: np.ndarray  # (S, K)
    verified_dx_m: np.ndarray  # (S, K)
    verified_dy_m: np.ndarray  # (S, K)
    predicted_dx_m: np.ndarray  # (S, K) by the surrogate (the verified ones where none was used)
    error_max_m: np.ndarray  # (S,)
    error_mape: np.ndarray  # (S,)
    tolerance_m: np.ndarray  # (S,)
    feasible: bool
    stable: bool  # converged and stable at every field
    path: PathCheck
    limiting_shape: int  # -1 when feasible
    feasible_per_shape: np.ndarray  # (S,) each pair alone (only searched when the set is infeasible)
    grid_phi_rad: np.ndarray
    method_used: str
    verified_by: str
    message: str = ""
    solve_time_s: float = 0.0
    #: what tentacles made to it with the scene's fabrication tolerances will show, per shape and in all
    expected: ExpectedError | None = None
    #: whether the least sensitive of the designs that reach every pair was asked for
    robust: bool = True
    #: the expected error of the other designs that reached every pair in the search
    alternatives_expected: list[ExpectedError] = field(default_factory=list)

    @property
    def n_shapes(self) -> int:
        return len(self.fields)

    @property
    def worst_error_m(self) -> float:
        return float(np.max(self.error_max_m))


class MultiShapeDesigner:
    """Multi-shape inverse statics on top of a :class:`~.inverse.DesignSolver` (its datasets,
    surrogate, physics model, checks and tolerances)."""

    def __init__(self, solver: DesignSolver, config: dict[str, Any] | None = None) -> None:
        self.solver = solver
        section = config if config is not None else solver.config.get("multishape", {})
        unknown = set(section) - set(DEFAULTS)
        if unknown:
            raise ValueError(f"config/design.yaml multishape: unknown key(s) {sorted(unknown)}")
        self.cfg = {**DEFAULTS, **section}
        self.elastica = get_model("elastica")
        self._shifted_rows: dict[tuple[float, int], np.ndarray] = {}

    # -- requests --------------------------------------------------------------------------------
    def requests(
        self, desired_dx_m: Sequence[Sequence[float]] | np.ndarray, fields: Sequence[float | FieldVector]
    ) -> list[ShapeRequest]:
        """Validated pairs.

        Raises:
            DesignRequestError: no pair, too many, lengths that do not match, a zero or out-of-range
                field, NaN/inf, an absurd deflection.
        """
        try:
            d = np.asarray(desired_dx_m, dtype=float)
        except (TypeError, ValueError) as exc:
            raise DesignRequestError(f"desired deflections must be numbers, got {desired_dx_m!r}") from exc
        k = self.solver.scene.n_segments
        n = len(fields)
        if n == 0:
            raise DesignRequestError("a multi-shape request needs at least one (shape, field) pair")
        if n > self.cfg["max_shapes"]:
            raise DesignRequestError(f"{n} shapes requested; at most {self.cfg['max_shapes']} per design")
        if d.size != n * k:
            raise DesignRequestError(f"{n} field(s) need {n} x {k} = {n * k} desired deflections, got {d.size}")
        out = []
        for j, (row, raw) in enumerate(zip(d.reshape(n, k), fields)):
            try:
                f = as_field(raw)
            except ValueError as exc:
                raise DesignRequestError(f"shape {j + 1}: {exc}") from exc
            if f.tesla == 0.0:
                raise DesignRequestError(f"shape {j + 1}: its field is 0 T (a multi-shape request names every field)")
            checked, _ = self.solver._check(row.tolist(), f.tesla, "auto")
            out.append(ShapeRequest(checked, f))
        return out

    def design(
        self,
        desired_dx_m: Sequence[Sequence[float]] | np.ndarray,
        fields: Sequence[float | FieldVector],
        robust: bool = True,
    ) -> MultiShapeResult:
        """One magnetisation for every pair (``desired_dx_m`` (S, K) or flat, ``fields`` S scalars
        or FieldVectors); see the module docstring. ``robust``: of the designs that reach every pair,
        the one with the lowest expected raw MAPE on made tentacles (False: the nearest).

        Raises:
            DesignRequestError: as :meth:`requests`.
        """
        with _BLAS.limit(limits=1, user_api="blas"):
            return self._design(desired_dx_m, fields, robust)

    def _design(
        self,
        desired_dx_m: Sequence[Sequence[float]] | np.ndarray,
        fields: Sequence[float | FieldVector],
        robust: bool,
    ) -> MultiShapeResult:
        t0 = time.perf_counter()
        pairs = self.requests(desired_dx_m, fields)
        tol = np.array([self.solver._tolerance(p.desired_dx_m) for p in pairs])
        starts = self.screen(pairs, tol)
        use_surrogate = all(self.solver._level(abs(p.field.tesla)).surrogate is not None for p in pairs)
        robust_keep = int(self.solver.robust_cfg["candidates"]) if robust else 0
        if use_surrogate:
            candidates = self.refine_on_surrogate(pairs, tol, starts, robust_keep)
            iterations, method = int(self.solver.cfg["physics_iterations"]), "surrogate+physics"
        else:
            candidates = starts[: max(robust_keep, int(self.cfg["physics_candidates_without_surrogate"]))]
            iterations, method = int(self.cfg["physics_iterations_without_surrogate"]), "grid+physics"
        target = np.concatenate([p.desired_dx_m / t for p, t in zip(pairs, tol)])
        phi, scaled, _, valid = physics_lm(
            self._stacked_physics(pairs, tol, warm=True),
            candidates,
            target,
            0.0,
            iterations,
            self.solver.cfg["fd_step_rad"],
            0.2,
        )
        worst = np.where(valid, np.max(np.abs(scaled - target), axis=1), np.inf)
        phi = np.mod(phi, 2 * math.pi)
        best, expected, others = self.least_sensitive(pairs, phi, worst, robust)
        result = self.verify(pairs, tol, phi[best], method, use_surrogate)
        result.expected, result.robust, result.alternatives_expected = expected, robust, others
        if expected is not None and expected.valid:
            result.message += (
                f"; expected on made tentacles ({'least sensitive' if robust else 'nearest'}, {expected.method}): "
                f"raw MAPE p50 {100 * expected.raw_mape_p50:.1f} %, p90 {100 * expected.raw_mape_p90:.1f} %"
            )
        result.solve_time_s = time.perf_counter() - t0
        return result

    def least_sensitive(
        self, pairs: list[ShapeRequest], phi: np.ndarray, worst: np.ndarray, robust: bool
    ) -> tuple[int, ExpectedError | None, list[ExpectedError]]:
        """The design to verify, its expected error and the other reaching designs' (robust design).

        Robust, every candidate within tolerance at every pair (``worst`` <= 1) is evaluated for the
        scene's fabrication tolerances (:mod:`.robust`) and the lowest expected p50 wins (the nearest
        candidate within ``robust.nearest_tie_relative`` of it, else ties to the one nearer its grid
        design); otherwise, or when none reaches, the nearest candidate alone.
        """
        # the nearest: what the search without robustness verifies, the best of its first candidates
        first = worst[: int(self.solver.cfg["physics_candidates"])]
        nearest = int(np.argmin(first)) if robust and np.any(np.isfinite(first)) else int(np.argmin(worst))
        shape_pairs = [ShapePair(p.desired_dx_m, abs(p.field.tesla), p.shift_rad) for p in pairs]
        cfg = {k: v for k, v in self.solver.robust_cfg.items() if k in ROBUST_DEFAULTS}
        reaching = np.flatnonzero(worst <= 1.0)
        if reaching.size:
            keep = distinct_rows(
                phi[reaching], math.radians(self.solver.cfg["alternative_separation_deg"]), phi.shape[0]
            )
            reaching = np.array([int(np.flatnonzero(np.all(phi == row, axis=1))[0]) for row in keep])
        if not robust or reaching.size < 2:
            return nearest, expected_errors(self.solver.scene, phi[nearest][None], shape_pairs, cfg)[0], []
        errors = expected_errors(self.solver.scene, phi[reaching], shape_pairs, cfg)
        gaps = self.solver._grid_gaps(phi[reaching])
        cfg_r = self.solver.robust_cfg
        preferred = int(np.flatnonzero(reaching == nearest)[0]) if nearest in reaching else -1
        pick = least_sensitive(
            errors, gaps, float(cfg_r["tie_relative"]), preferred, float(cfg_r["nearest_tie_relative"])
        )
        if pick < 0:
            return nearest, None, []
        return int(reaching[pick]), errors[pick], [e for i, e in enumerate(errors) if i != pick]

    # -- the steps -------------------------------------------------------------------------------
    def screen(self, pairs: list[ShapeRequest], tol: np.ndarray) -> np.ndarray:
        """Distinct grid designs with the smallest stacked, tolerance-scaled error (step 1).

        Raises:
            DesignRequestError: a dataset that does not hold the whole grid.
        """
        step = math.radians(self.solver.config["babble"]["step_deg"])
        n_axis = grid_angles_rad(self.solver.config["babble"]["step_deg"]).size
        k = self.solver.scene.n_segments
        cost: np.ndarray | None = None
        grid_phi = np.zeros((0, k))
        for p, t in zip(pairs, tol):
            data = self.solver._level(abs(p.field.tesla)).dataset
            if len(data) != n_axis**k:
                raise DesignRequestError(
                    f"the dataset at {abs(p.field.tesla) * 1e3:.2f} mT holds {len(data)} "
                    f"designs, not the whole {n_axis}^{k} grid: rebuild the cache"
                )
            grid_phi = data.phi_rad
            shift = int(round(p.shift_rad / step)) % n_axis
            key = (self.solver._key(abs(p.field.tesla)), shift)
            if key not in self._shifted_rows:  # the grid row of each design's one-axis equivalent
                index = np.mod(np.rint(np.mod(data.phi_rad, 2 * math.pi) / step).astype(int), n_axis)
                self._shifted_rows[key] = np.ravel_multi_index(tuple(np.mod(index - shift, n_axis).T), (n_axis,) * k)
            flat = self._shifted_rows[key]
            err = np.sum(((data.dx_m[flat] - p.desired_dx_m) / t) ** 2, axis=1)
            err = np.where(data.valid[flat], err, np.inf)
            cost = err if cost is None else cost + err
        assert cost is not None
        n = int(self.cfg["n_starts"])
        top = np.argpartition(cost, min(cost.size - 1, 20 * n))[: 20 * n]
        order = top[np.argsort(cost[top])]
        return distinct_rows(grid_phi[order], math.radians(self.solver.cfg["basin_separation_deg"]), n)

    def refine_on_surrogate(
        self, pairs: list[ShapeRequest], tol: np.ndarray, starts: np.ndarray, keep_at_least: int = 0
    ) -> np.ndarray:
        """Stacked LM on the surrogate(s); the best ``physics_candidates`` (at least ``keep_at_least``,
        distinct in angle: the robust design compares them) (step 2, first half)."""
        target = np.concatenate([p.desired_dx_m / t for p, t in zip(pairs, tol)])
        stacked = _StackedSurrogate(self.solver, pairs, tol)
        # tolerance-scaled residuals: stop when every start is within a tenth of its tolerance
        phi, err = surrogate_lm(stacked, starts, target, int(self.cfg["surrogate_iterations"]), 0.1)
        keep = int(self.solver.cfg["physics_candidates"])
        if keep_at_least > keep:
            return distinct_rows(
                phi[np.argsort(err)], math.radians(self.solver.cfg["alternative_separation_deg"]), keep_at_least
            )
        return phi[np.argsort(err)][:keep]

    def _stacked_physics(self, pairs: list[ShapeRequest], tol: np.ndarray, warm: bool = False) -> Any:
        """``(phi (N, K), _) -> (scaled dx (N, S K), dy (N, S K), valid (N,))``: every pair of one
        strength in one batched call of the solver's physics model.

        With ``warm`` (the LM iterations) an elastica call starts Newton from the previous call's
        shapes where the designs moved less than ``WARM_START_RAD`` (the LM's steps and its
        finite-difference perturbations), which is 2-3 times faster than the ramp from zero; the
        answer is always verified with ``warm=False``, so a warm start that found another
        equilibrium shows as an error there, never as a wrong design.
        """
        by_strength: dict[float, list[int]] = {}
        for j, p in enumerate(pairs):
            by_strength.setdefault(abs(p.field.tesla), []).append(j)
        k = self.solver.scene.n_segments
        use_warm = warm and self.solver.model.name == "elastica"
        previous: dict[float, tuple[np.ndarray, np.ndarray]] = {}

        def solve(batch: np.ndarray, strength: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            if not use_warm:
                return self.solver.physics(batch, strength)
            last = previous.get(strength)
            start = None
            if last is not None and last[0].shape == batch.shape and np.max(np.abs(batch - last[0])) < WARM_START_RAD:
                start = np.nan_to_num(last[1])
            res = self.elastica.solve_batch(self.solver.scene, batch, strength, initial_theta=start)
            previous[strength] = (batch.copy(), res.diagnostics["theta_rad"])
            ok = np.asarray(res.converged & res.stable) & np.all(np.isfinite(res.dx_m), axis=1)
            return np.asarray(res.dx_m), np.asarray(res.dy_m), ok

        def physics(phi: np.ndarray, _field: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            n = phi.shape[0]
            dx = np.empty((n, len(pairs) * k))
            dy = np.empty_like(dx)
            valid = np.ones(n, dtype=bool)
            for strength, members in by_strength.items():
                batch = np.concatenate([phi - pairs[j].shift_rad for j in members])
                bdx, bdy, bvalid = solve(batch, strength)
                for i, j in enumerate(members):
                    rows = slice(i * n, (i + 1) * n)
                    dx[:, j * k : (j + 1) * k] = bdx[rows] / tol[j]
                    dy[:, j * k : (j + 1) * k] = bdy[rows]
                    valid &= bvalid[rows]
            return dx, dy, valid

        return physics

    def verify(
        self, pairs: list[ShapeRequest], tol: np.ndarray, phi: np.ndarray, method: str, used_surrogate: bool
    ) -> MultiShapeResult:
        """Steps 3 to 5 for the chosen design."""
        k = self.solver.scene.n_segments
        scaled, dy, valid = self._stacked_physics(pairs, tol)(phi[None, :], 0.0)
        dx = scaled.reshape(len(pairs), k) * tol[:, None]
        dy = dy.reshape(len(pairs), k)
        desired = np.stack([p.desired_dx_m for p in pairs])
        err = np.max(np.abs(dx - desired), axis=1)
        stable = bool(valid[0])
        if not stable:
            err = np.full(len(pairs), np.inf)
        ratio = err / tol
        feasible = stable and bool(np.all(ratio <= 1.0))
        predicted = dx.copy()
        if used_surrogate:
            sur = _StackedSurrogate(self.solver, pairs, tol)
            predicted = sur.dx_and_jacobian(phi[None, :])[0].reshape(len(pairs), k) * tol[:, None]
        path = self.walk_path(pairs, phi) if stable else PathCheck(False, "not checked: no stable design")
        alone = np.ones(len(pairs), dtype=bool)
        limiting = -1
        if not feasible:
            alone = np.array(
                [
                    self.solver.design(
                        p.desired_dx_m.tolist(), p.field.tesla, search_min_field=False, robust=False
                    ).feasible
                    for p in pairs
                ]
            )
            # a pair out of reach on its own limits the set whatever the compromise sacrificed; among
            # those (or among all, when each is reachable alone) the largest error / tolerance
            score = np.nan_to_num(ratio, posinf=np.finfo(float).max)
            limiting = int(np.argmax(np.where(~alone, score, -1.0))) if not alone.all() else int(np.argmax(score))
        grid_phi, _ = self.solver._grid_design(self.solver.levels[self.solver._key(self.solver.field_tesla)], phi)
        result = MultiShapeResult(
            phi_rad=phi,
            fields=[p.field for p in pairs],
            desired_dx_m=desired,
            verified_dx_m=dx,
            verified_dy_m=dy,
            predicted_dx_m=predicted,
            error_max_m=err,
            error_mape=np.array([mape(dx[j], desired[j]) if stable else math.inf for j in range(len(pairs))]),
            tolerance_m=tol,
            feasible=feasible,
            stable=stable,
            path=path,
            limiting_shape=limiting,
            feasible_per_shape=alone,
            grid_phi_rad=grid_phi,
            method_used=method,
            verified_by=str(self.solver.model.name),
        )
        result.message = self._message(result)
        return result

    def walk_path(self, pairs: list[ShapeRequest], phi: np.ndarray) -> PathCheck:
        """Follow the equilibrium along the straight field path between consecutive pairs (step 4)."""
        check = PathCheck(True, "")
        scene = self.solver.scene
        notes = []
        start = self.elastica.solve_batch(scene, phi[None, :], pairs[0].field)
        check.n_solves += 1
        if not bool(start.valid[0]):
            return PathCheck(False, f"shape 1: no stable equilibrium at its field ({start.status[0]})", 1)
        if str(start.status[0]) == "branch_switch":
            notes.append("shape 1 is reached from zero field through a branch switch or snap-through")
        theta = start.diagnostics["theta_rad"]
        for j in range(len(pairs) - 1):
            a, b = pairs[j].field.components_tesla, pairs[j + 1].field.components_tesla
            leg = self._leg(phi, theta, a, b, check)
            check.legs.append(leg)
            end = self.elastica.solve_batch(scene, phi[None, :], pairs[j + 1].field)
            check.n_solves += 1
            if not leg["stable"]:
                check.stable = False
                notes.append(f"shapes {j + 1} -> {j + 2}: {leg['problem']}")
                break
            miss = float(np.max(np.abs(leg["theta_end"] - end.diagnostics["theta_rad"])))
            leg["end_mismatch_rad"] = miss
            if not np.isfinite(miss) or miss > self.cfg["path_match_rad"]:
                check.stable = False
                notes.append(
                    f"shapes {j + 1} -> {j + 2}: the path arrives at another equilibrium than the one "
                    f"verified at shape {j + 2} (tangents differ by up to {miss:.3g} rad): the shape "
                    "depends on the field's history"
                )
                break
            theta = leg["theta_end"]
        for leg in check.legs:
            leg.pop("theta_end", None)
        check.message = (
            "; ".join(notes)
            if notes
            else (
                f"stable and continuous along {len(pairs) - 1} field path(s) ({check.n_solves} solves, "
                f"largest tangent change between samples {check.max_step_change_rad:.3f} rad)"
            )
        )
        return check

    def _leg(
        self, phi: np.ndarray, theta: np.ndarray, a: np.ndarray, b: np.ndarray, check: PathCheck
    ) -> dict[str, Any]:
        """One straight leg a -> b (field components), adaptive where the tangent jumps."""
        scene = self.solver.scene
        jump, depth_max = float(self.cfg["path_jump_rad"]), int(self.cfg["path_refinements"])

        def solve(t: float, warm: np.ndarray) -> tuple[np.ndarray | None, str]:
            bx, by, bz = (1.0 - t) * a + t * b
            res = follow_field_path(scene, phi, [FieldVector.from_components(bx, by, bz)], warm)
            check.n_solves += 1
            where = f"{t:.3f} of the way ({bx * 1e3:+.2f}, {by * 1e3:+.2f}) mT"
            if not bool(res["converged"][0]):
                # Newton from the last shape found no equilibrium there: the followed one ended at a fold
                return None, f"the equilibrium followed is lost at {where}: it ends at a fold (snap-through)"
            if int(res["negative_eigenvalues"][0]) > 0:
                return None, f"the equilibrium followed becomes unstable at {where}"
            return np.asarray(res["theta_rad"][0]), ""

        def advance(t0: float, t1: float, warm: np.ndarray, depth: int) -> tuple[np.ndarray | None, str]:
            th, problem = solve(t1, warm)
            if th is None:
                if depth < depth_max:  # a lost warm start may be a too-long step: halve it first
                    mid, p2 = advance(t0, 0.5 * (t0 + t1), warm, depth + 1)
                    return (None, p2) if mid is None else advance(0.5 * (t0 + t1), t1, mid, depth + 1)
                return None, problem
            change = float(np.max(np.abs(th - warm)))
            if change > jump:
                if depth >= depth_max:
                    return None, (
                        f"snap-through at {t1:.3f} of the way: the tangent jumps {change:.3f} rad "
                        f"within a step of {t1 - t0:.2g} of the path"
                    )
                mid, p2 = advance(t0, 0.5 * (t0 + t1), warm, depth + 1)
                return (None, p2) if mid is None else advance(0.5 * (t0 + t1), t1, mid, depth + 1)
            check.max_step_change_rad = max(check.max_step_change_rad, change)
            return th, ""

        samples = np.linspace(0.0, 1.0, int(self.cfg["path_samples"]) + 1)
        current = np.asarray(theta, dtype=float)
        for t0, t1 in zip(samples[:-1], samples[1:]):
            nxt, problem = advance(float(t0), float(t1), current, 0)
            if nxt is None:
                return {"stable": False, "problem": problem, "theta_end": current}
            current = nxt
        return {"stable": True, "problem": "", "theta_end": current}

    def _message(self, r: MultiShapeResult) -> str:
        def mm(values: np.ndarray) -> str:
            return "(" + ", ".join(f"{1e3 * x:.2f}" for x in values) + ") mm"

        def at(f: FieldVector) -> str:
            angle = f" at {math.degrees(f.angle_rad):.0f} deg" if f.angle_rad else ""
            return f"{f.tesla * 1e3:+.1f} mT{angle}"

        if not r.stable:
            text = "no design stable at every field found near the request"
        elif r.feasible:
            text = f"reachable: {r.n_shapes} shapes with one magnetisation, worst error {r.worst_error_m * 1e3:.3f} mm"
        else:
            j = r.limiting_shape
            text = (
                f"not reachable as a set: shape {j + 1} ({at(r.fields[j])}) limits it, max error "
                f"{r.error_max_m[j] * 1e3:.2f} mm > {r.tolerance_m[j] * 1e3:.2f} mm; nearest reachable set "
                + "; ".join(f"{mm(r.verified_dx_m[i])} at {at(r.fields[i])}" for i in range(r.n_shapes))
            )
            lone = [str(i + 1) for i in range(r.n_shapes) if not r.feasible_per_shape[i]]
            text += (
                f"; shape(s) {', '.join(lone)} unreachable even alone"
                if lone
                else "; each shape is reachable alone, not together"
            )
        if r.stable and not r.path.stable:
            text += f"; WARNING field path: {r.path.message}"
        return text


class _StackedSurrogate:
    """The surrogate(s) of every pair behind the ``dx_and_jacobian`` that :func:`surrogate_lm` wants:
    dx of pair j is f_|b_j|(phi - a_j) / tol_j, its Jacobian the same shift (scaled)."""

    def __init__(self, solver: DesignSolver, pairs: list[ShapeRequest], tol: np.ndarray) -> None:
        self.parts = []
        for p, t in zip(pairs, tol):
            surrogate = solver._level(abs(p.field.tesla)).surrogate
            assert surrogate is not None
            self.parts.append((surrogate, p.shift_rad, float(t)))

    def dx_and_jacobian(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        dxs, jacs = [], []
        for surrogate, shift, t in self.parts:
            dx, jac = surrogate.dx_and_jacobian(np.asarray(phi) - shift)
            dxs.append(np.asarray(dx) / t)
            jacs.append(np.asarray(jac) / t)
        return np.concatenate(dxs, axis=1), np.concatenate(jacs, axis=1)


def design_one_shape(
    solver: DesignSolver,
    desired_dx_m: Sequence[float],
    field: FieldVector,
    method: str = "auto",
    robust: bool = True,
) -> DesignResult:
    """A single-shape design at a field with an angle: the one-axis design at the signed strength,
    every angle then turned by the field's angle (the identity of physics/field.py; the deflections,
    errors and reachability answer are the one-axis ones, exactly). The "nearest grid design" is
    then on the 15-degree grid turned by that angle, and its deflection is the dataset's.

    Raises:
        DesignRequestError: as :meth:`DesignSolver.design`.
    """
    result = solver.design(desired_dx_m, field_tesla=field.tesla, method=method, robust=robust)
    return turned_by_field_angle(result, field.angle_rad)


def design_one_shape_many(
    solver: DesignSolver, items: Sequence[tuple[Sequence[float], FieldVector, str, bool]]
) -> list[DesignResult | DesignRequestError]:
    """:func:`design_one_shape` of several ``(desired_dx_m, field, method, robust)`` requests, solved
    together (:meth:`DesignSolver.design_many`: each gets what it would get alone).

    Returns:
        Per request its result or the :class:`DesignRequestError` :func:`design_one_shape` would raise.
    """
    requests = [DesignRequest(d, field.tesla, method, robust) for d, field, method, robust in items]
    return [
        r if isinstance(r, Exception) else turned_by_field_angle(r, field.angle_rad)
        for r, (_, field, _, _) in zip(solver.design_many(requests), items)
    ]


def turned_by_field_angle(result: DesignResult, angle_rad: float) -> DesignResult:
    """A one-axis design turned by the field's angle (every angle it returns; see :func:`design_one_shape`)."""
    if angle_rad:
        for arr in [
            result.phi_rad,
            result.grid_phi_rad,
            result.shape_phi_rad,
            result.min_field_phi_rad,
            *result.alternatives,
        ]:
            if arr.size:
                arr[:] = np.mod(arr + angle_rad, 2 * math.pi)
        result.message += f" (field at {math.degrees(angle_rad):.1f} deg: angles turned by it)"
    return result
