"""The design solver: desired PoI deflections -> magnetisation angles, verified in the physics model.

Pipeline of ``method="surrogate+physics"`` (the default, "auto", when a surrogate exists):

1. **Screen** every grid design of the babble dataset (exact physics at the grid points) by its
   distance to the request; keep the best ``n_starts`` that lie in distinct basins (more than
   ``basin_separation_deg`` apart in some angle, on the circle).
2. **Refine on the surrogate**: Levenberg-Marquardt on |f(phi) - d|^2, batched over the starts, with
   exact 3x3 Jacobians of the network in numpy (forward mode, ``Surrogate.dx_and_jacobian``).
3. **Refine on the physics model**: every candidate (the best ``physics_candidates``, and the extra
   ones when robust) is verified from zero field in one ``solve_batch`` call (converged, stable);
   those that miss the request by more than a fifth of the tolerance get a few LM steps, the
   Jacobians by forward differences, all candidates and perturbations in one batch per step (Newton
   started from the shapes already solved), and are verified from zero field again.
4. **Expected error**: the scene's fabrication tolerances (angle and core-length spread) propagated
   through the elastica to the raw MAPE tentacles made to a design will show (:mod:`.robust`): for
   every design that reaches the request when robust (the default), for the nearest one otherwise.
5. **Decide**: a design reaches the request when its verified error is at most
   max(feasible_abs_m, feasible_rel * |d|). Robust, the reaching design of lowest expected p50 is
   chosen (the nearest solution when it is within ``robust.nearest_tie_relative`` of it; among designs
   within ``robust.tie_relative`` of it, the one nearer its grid design); not robust
   (``robust=False``, the service's ``no_robust``), the nearest solution. Robust, more grid basins are
   screened (``robust.n_starts``) and every surrogate optimum (up to ``robust.candidates``) goes to the
   physics, since requests have several exact designs (up to 2^K: each segment's angle on one of two
   branches) that fabrication spoils very differently. The other reaching designs are returned as
   alternatives. The chosen design is probed at a slightly stronger field: a jump in deflection or a
   loss of stability flags it as near a bifurcation.

Several requests (:meth:`DesignSolver.design_many`, what the service does with concurrent ones) go
through these steps together: every surrogate and elastica call is batched over the candidates of
all of them, and each request is then decided on its own.

Reachability (which the paper left manual): when infeasible, the result is (a) the nearest reachable
shape and its design (the minimiser above), (b) the best match up to scale (min over phi and s of
|s f(phi) - d|, reported as ``scale`` and ``shape_phi_rad``) and (c) the smallest field on the
configured levels, up to the coil limit, at which the request becomes reachable. For (c) we chose one
babble dataset per field level (exact physics at grid points, ~seconds each) followed by physics LM
refinement, rather than a field-conditioned surrogate: every answer stays verified and no extra
network must reach 1 % accuracy at every field. Negative fields reuse the positive ones exactly:
dx(phi, -B) = dx(phi + pi, B) since the torque m x B is unchanged when m and B both flip.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from threadpoolctl import ThreadpoolController

from tentacle_core.config import CONFIG_DIR
from tentacle_core.design.compiled import distinct_indices, squared_distances
from tentacle_core.design.levenberg_marquardt import LMConfig, physics_lm, surrogate_lm
from tentacle_core.design.paper_baseline import PaperBaseline, mape
from tentacle_core.design.robust import DEFAULTS as ROBUST_DEFAULTS
from tentacle_core.design.robust import (
    ExpectedError,
    ShapePair,
    Shapes,
    expected_errors_grouped,
    least_sensitive,
    solve_designs,
    solve_warm,
)
from tentacle_core.design.surrogate import Surrogate, SurrogateMismatchError
from tentacle_core.physics import get_model
from tentacle_core.physics.base import ForwardModel
from tentacle_core.physics.dataset import BabbleDataset, BabbleError, grid_angles_rad
from tentacle_core.physics.sweep import load_or_run_babble
from tentacle_core.scene import Scene
from tentacle_core.values import real_array, real_number

DEFAULT_DESIGN_FILE = CONFIG_DIR / "design.yaml"
#: trained surrogates shipped with the configuration (``make demo`` on a fresh clone trains nothing): one is
#: used only when its scene fingerprint, field and training settings match; otherwise it is trained anew
SHIPPED_DIR = CONFIG_DIR / "trained"
#: BLAS threads are limited to one inside a design: its matrices are small (16 starts x 128 units), and
#: multi-threaded OpenBLAS on a loaded 2-core machine made one surrogate evaluation of 16 starts 80 ms
_BLAS = ThreadpoolController()
#: the robust search's elastica calls start Newton from an earlier shape when no angle moved more than this (rad)
WARM_START_RAD = 0.5
#: a surrogate LM start whose accepted step lowers its squared error by less than this fraction has
#: arrived at its basin's minimum (the physics LM finishes what is left)
SURROGATE_STALL_REL = 1e-3
METHODS = ("auto", "surrogate", "surrogate+physics", "grid", "grid+physics", "paper_baseline")


class DesignRequestError(ValueError):
    """A design request that cannot be served as asked; the message names the problem."""


def load_design_config(path: str | Path | None = None) -> dict[str, Any]:
    """The solver settings of ``config/design.yaml`` (sections babble, surrogate, paper_baseline, solver)."""
    file = Path(path) if path is not None else DEFAULT_DESIGN_FILE
    data = yaml.safe_load(file.read_text()) or {}
    for section in ("babble", "surrogate", "paper_baseline", "solver"):
        if not isinstance(data.get(section), dict):
            raise ValueError(f"{file}: missing section '{section}'")
    return data


@dataclass(frozen=True)
class DesignRequest:
    """One single-shape request, as :meth:`DesignSolver.design` takes it."""

    desired_dx_m: Sequence[float]
    field_tesla: float | None = None
    method: str = "auto"
    robust: bool = True


@dataclass
class DesignResult:
    """The answer to one design request (SI units; angles in radians)."""

    phi_rad: np.ndarray
    predicted_dx_m: np.ndarray
    verified_dx_m: np.ndarray
    verified_by: str
    feasible: bool
    stable: bool
    solve_time_s: float
    grid_phi_rad: np.ndarray
    grid_predicted_dx_m: np.ndarray
    error_mape: float
    scale: float
    min_field_tesla: float
    method_used: str
    alternatives: list[np.ndarray] = field(default_factory=list)
    message: str = ""
    near_bifurcation: bool = False
    field_tesla: float = 0.0
    desired_dx_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    verified_dy_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    error_max_m: float = math.inf
    shape_phi_rad: np.ndarray = field(default_factory=lambda: np.zeros(0))
    shape_dx_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    min_field_phi_rad: np.ndarray = field(default_factory=lambda: np.zeros(0))
    alternatives_dx_m: list[np.ndarray] = field(default_factory=list)
    #: what tentacles made to this design with the scene's fabrication tolerances will show
    expected: ExpectedError | None = None
    #: the same for each alternative (None where not evaluated)
    alternatives_expected: list[ExpectedError | None] = field(default_factory=list)
    #: whether the least sensitive design was asked for (False: the nearest solution)
    robust: bool = True


@dataclass
class _Found:
    """The designs the refinement found at one field: angles, verified deflections, errors."""

    phi: np.ndarray  # (C, K)
    dx: np.ndarray  # (C, K) verified
    dy: np.ndarray
    valid: np.ndarray  # (C,) converged and stable
    err: np.ndarray  # (C,) max |dx - d|, inf where not valid
    reaches: np.ndarray  # (C,) valid and within the tolerance
    shapes: Shapes | None = None  # the elastica's verification (with its shapes), when it verified
    n_plain: int = 0  # the first n_plain are the search without robustness (its answer: the nearest)


def _max_error(shapes: Shapes, d: np.ndarray) -> np.ndarray:
    """(N,) max |dx - d| of verified single-pair shapes, inf where not a stable equilibrium."""
    return np.where(shapes.valid, np.max(np.abs(shapes.dx[:, 0] - d), axis=1), np.inf)


class _WarmPhysics:
    """``(phi (N, K), field) -> (dx, dy, valid)`` by the elastica, Newton started from the shape of the
    nearest design solved before (within ``WARM_START_RAD`` in every angle) instead of the ramp from
    zero: the LM's finite-difference perturbations and trial steps stay on their branch and cost a
    few Newton steps. Designs with no such neighbour are solved from zero first. The LM's answer is
    verified from zero field afterwards, so a warm start that found another equilibrium shows there.

    ``owners`` names the request of each LM start (several requests refined at once): a design starts
    only from shapes of its own request, so what one request gets never depends on another's. The
    LM's calls hold whole blocks of its starts (the trial points, then each perturbation), so row i
    of a call belongs to start i modulo the number of starts.
    """

    def __init__(self, scene: Scene, owners: np.ndarray) -> None:
        self.scene = scene
        self.model = get_model("elastica")
        self.owners = np.asarray(owners)
        self.known_phi = np.zeros((0, scene.n_segments))
        self.known_owner = np.zeros(0, dtype=self.owners.dtype)
        self.known_theta: np.ndarray | None = None

    def _owner_of_rows(self, n: int) -> np.ndarray:
        if n % self.owners.size:
            raise ValueError(f"a call of {n} designs is not whole blocks of the {self.owners.size} LM starts")
        return np.tile(self.owners, n // self.owners.size)

    def _nearest(self, phi: np.ndarray, owner: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Index of the nearest known design of each row's own request and its largest angle difference."""
        if self.known_phi.shape[0] == 0:
            return np.zeros(phi.shape[0], dtype=int), np.full(phi.shape[0], np.inf)
        gap = np.max(np.abs(phi[:, None, :] - self.known_phi[None, :, :]), axis=2)
        gap[owner[:, None] != self.known_owner[None, :]] = np.inf
        return np.argmin(gap, axis=1), np.min(gap, axis=1)

    def remember(self, phi: np.ndarray, theta: np.ndarray, owner: np.ndarray) -> None:
        """Shapes solved elsewhere (on this scene's mesh, at the field of the calls to come), by request."""
        self.known_phi = np.concatenate([self.known_phi, phi])
        self.known_owner = np.concatenate([self.known_owner, owner])
        self.known_theta = theta if self.known_theta is None else np.concatenate([self.known_theta, theta])

    def _solve(
        self, phi: np.ndarray, owner: np.ndarray, b: float, warm: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if warm:
            nearest, _ = self._nearest(phi, owner)
            assert self.known_theta is not None
            dx, dy, valid, theta = solve_warm(self.scene, phi, b, self.known_theta[nearest])
        else:
            res = self.model.solve_batch(self.scene, phi, b)
            dx, dy = np.asarray(res.dx_m), np.asarray(res.dy_m)
            valid = np.asarray(res.converged & res.stable) & np.all(np.isfinite(res.dx_m), axis=1)
            theta = np.nan_to_num(np.asarray(res.diagnostics["theta_rad"]))
        self.remember(phi, theta, owner)
        return dx, dy, valid

    def __call__(self, phi_rad: np.ndarray, field_tesla: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        phi = np.atleast_2d(np.asarray(phi_rad, dtype=float))
        owner = self._owner_of_rows(phi.shape[0])
        dx, dy = np.full(phi.shape, np.nan), np.full(phi.shape, np.nan)
        valid = np.zeros(phi.shape[0], dtype=bool)
        _, gap = self._nearest(phi, owner)
        cold = np.flatnonzero(gap > WARM_START_RAD)
        if cold.size:  # leaders: one per cluster of new designs of one request, from zero field
            leaders = [
                int(i)
                for i in cold
                if all(np.max(np.abs(phi[i] - phi[j])) > WARM_START_RAD for j in cold if j < i and owner[j] == owner[i])
            ]
            dx[leaders], dy[leaders], valid[leaders] = self._solve(phi[leaders], owner[leaders], field_tesla, False)
            rest = np.setdiff1d(np.arange(phi.shape[0]), leaders)
        else:
            rest = np.arange(phi.shape[0])
        if rest.size:
            dx[rest], dy[rest], valid[rest] = self._solve(phi[rest], owner[rest], field_tesla, True)
        return dx, dy, valid


@dataclass
class _Level:
    """What the solver holds for one (positive) field."""

    field_tesla: float
    dataset: BabbleDataset
    surrogate: Surrogate | None = None

    def __post_init__(self) -> None:
        ok = self.dataset.valid
        self.phi = self.dataset.phi_rad[ok]
        self.dx = self.dataset.dx_m[ok]


class DesignSolver:
    """Inverse statics of one scene: datasets per field level, a surrogate at the design field."""

    def __init__(
        self,
        scene: Scene,
        field_tesla: float,
        dataset: BabbleDataset,
        surrogate: Surrogate | None,
        config: dict[str, Any] | None = None,
        model: str | ForwardModel = "elastica",
        cache_dir: Path | None = None,
        progress: Callable[[str], None] | None = None,
    ) -> None:
        self.scene = scene
        self.field_tesla = abs(float(field_tesla))
        self.config = config or load_design_config()
        self.cfg = self.config["solver"]
        self.model = get_model(model) if isinstance(model, str) else model
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self.progress = progress
        self.levels: dict[float, _Level] = {self._key(self.field_tesla): _Level(self.field_tesla, dataset, surrogate)}
        self.max_dx_m = float(np.max(np.abs(self.levels[self._key(self.field_tesla)].dx)))
        self.baseline: PaperBaseline | None = None
        section = self.config.get("robust") or {}
        unknown = set(section) - set(ROBUST_DEFAULTS)
        if unknown:
            raise ValueError(f"config/design.yaml robust: unknown key(s) {sorted(unknown)}")
        self.robust_cfg: dict[str, Any] = {**ROBUST_DEFAULTS, **section}

    # -- construction --------------------------------------------------------------------------------
    @staticmethod
    def _key(field_tesla: float) -> float:
        return round(abs(field_tesla), 7)

    @staticmethod
    def _stem(scene: Scene, field_tesla: float) -> str:
        return f"{scene.fingerprint()}_{abs(field_tesla) * 1e6:.0f}uT"

    @classmethod
    def load_or_build(
        cls,
        scene: Scene,
        field_tesla: float,
        cache_dir: Path,
        progress: Callable[[str], None] | None = None,
        config: dict[str, Any] | None = None,
        model: str | ForwardModel | None = None,
        prebuild_levels: bool = False,
        train_surrogate: bool = True,
    ) -> DesignSolver:
        """Load the dataset and surrogate for (scene, |field|) from ``cache_dir``, or build and cache them.

        Args:
            scene: the tentacle.
            field_tesla: the design field (its sign does not matter: see the module docstring).
            cache_dir: where datasets (``babble_<fingerprint>_<uT>uT.npz``) and surrogates live.
            progress: called with one line of text per step.
            config: solver settings (default ``config/design.yaml``).
            model: forward model (default: the config's ``babble.model``).
            prebuild_levels: also run the babble of every field level (for the minimum-field search).
            train_surrogate: train a surrogate when none is cached or shipped; False leaves the solver
                without one (method "auto" then designs by grid + physics: seconds, not minutes).
        """
        config = config or load_design_config()
        model = model or config["babble"]["model"]
        say = progress or (lambda _msg: None)
        cache_dir = Path(cache_dir)
        b = abs(float(field_tesla))
        if b == 0.0:
            raise DesignRequestError("the design field must be nonzero: at 0 T nothing deflects")
        dataset = cls._dataset(scene, b, cache_dir, config, model, say)
        name = f"surrogate_{cls._stem(scene, b)}.pt"
        surrogate_path = cache_dir / name
        settings = training_settings(config, model)
        surrogate = None
        for candidate, where in ((surrogate_path, "cached"), (SHIPPED_DIR / name, "shipped")):
            if surrogate is None and candidate.exists():
                try:
                    surrogate = load_surrogate(candidate, scene, b, settings)
                    say(f"loaded {where} surrogate {candidate}")
                except (SurrogateMismatchError, OSError, RuntimeError, KeyError) as exc:
                    say(f"not using the {where} surrogate: {exc}")
        if surrogate is None and not train_surrogate:
            say("no surrogate for this scene and train_surrogate is off: designs by grid + physics")
        elif surrogate is None:
            s = config["surrogate"]
            say(f"training surrogate on {int(dataset.valid.sum())} designs ({s['epochs']} epochs)")
            surrogate, report = Surrogate.train(
                dataset,
                hidden=s["hidden"],
                epochs=s["epochs"],
                batch_size=s["batch_size"],
                learning_rate=s["learning_rate"],
                val_fraction=s["val_fraction"],
                test_fraction=s["test_fraction"],
                seed=s["seed"],
                threads=s["threads"],
            )
            surrogate.meta["training"] = settings
            surrogate.save(surrogate_path)
            say(f"surrogate test MAPE {100 * report.test_mape_dx:.2f} % in {report.train_time_s:.0f} s")
        solver = cls(scene, b, dataset, surrogate, config, model, cache_dir, progress)
        if prebuild_levels:
            for level in solver.cfg["field_levels_tesla"]:
                solver._level(level)
        return solver

    @classmethod
    def _dataset(
        cls,
        scene: Scene,
        b: float,
        cache_dir: Path,
        config: dict[str, Any],
        model: str | ForwardModel,
        say: Callable[[str], None],
    ) -> BabbleDataset:
        path = cache_dir / f"babble_{cls._stem(scene, b)}.npz"
        name = model if isinstance(model, str) else str(model.name)
        if path.exists():
            try:
                data = BabbleDataset.load(path)
                if data.matches(scene, b, name):
                    say(f"loaded dataset {path}")
                    return data
            except BabbleError as exc:
                say(f"rebuilding dataset: {exc}")
        c = config["babble"]
        say(f"virtual motor babble at {b * 1e3:.1f} mT with {name}")
        return load_or_run_babble(
            scene,
            b,
            path,
            model=model,
            step_deg=c["step_deg"],
            chunk_size=c["chunk_size"],
            workers=c["workers"] or None,
            engine=c["engine"],
            dask_address=c["dask_address"] or None,
            progress=(lambda done, total: say(f"babble {done}/{total}")) if c["engine"] == "local" else None,
        )

    def warm_up(self) -> None:
        """Solve one design (a deflection of the dataset), so that the first request does not wait
        while the compiled kernels are loaded (physics/elastica_newton.py, design/compiled.py;
        compiled on the very first run of a checkout)."""
        level = self.levels[self._key(self.field_tesla)]
        if len(level.dx):
            self.design(level.dx[len(level.dx) // 2], search_min_field=False)

    def _level(self, field_tesla: float) -> _Level:
        key = self._key(field_tesla)
        if key not in self.levels:
            if self.cache_dir is None:
                raise DesignRequestError(f"no dataset at {abs(field_tesla) * 1e3:.2f} mT and no cache_dir to build one")
            data = self._dataset(
                self.scene,
                abs(field_tesla),
                self.cache_dir,
                self.config,
                self.model,
                self.progress or (lambda _m: None),
            )
            self.levels[key] = _Level(abs(field_tesla), data)
        return self.levels[key]

    # -- the fast model -----------------------------------------------------------------------------
    def predict(
        self, phi_rad: Sequence[float] | np.ndarray, field_tesla: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Deflections (dx_m, dy_m) of designs (K,) or (N, K) by the surrogate.

        Raises:
            DesignRequestError: wrong shape, NaN/inf, or no surrogate at that field.
        """
        phi = real_array(phi_rad, "magnetisation angles", DesignRequestError)
        if phi.ndim not in (1, 2) or phi.shape[-1] != self.scene.n_segments:
            raise DesignRequestError(
                f"expected {self.scene.n_segments} finite angles per design, got shape {phi.shape}"
            )
        b = self.field_tesla if field_tesla is None else real_number(field_tesla, "field", DesignRequestError)
        b = b or self.field_tesla
        level = self.levels.get(self._key(b))
        if level is None or level.surrogate is None:
            raise DesignRequestError(f"no surrogate at {b * 1e3:.2f} mT (have {self.field_tesla * 1e3:.2f} mT)")
        return level.surrogate.predict(phi + (math.pi if b < 0 else 0.0))

    def physics(self, phi_rad: np.ndarray, field_tesla: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(dx_m, dy_m, valid) of (N, K) designs at a positive field by the physics model."""
        res = self.model.solve_batch(self.scene, np.atleast_2d(phi_rad), float(field_tesla))
        valid = np.asarray(res.converged & res.stable) & np.all(np.isfinite(res.dx_m), axis=1)
        return np.asarray(res.dx_m), np.asarray(res.dy_m), valid

    # -- requests -----------------------------------------------------------------------------------
    def _check(self, desired_dx_m: Sequence[float], field_tesla: float | None, method: str) -> tuple[np.ndarray, float]:
        if method not in METHODS:
            raise DesignRequestError(f"unknown method '{method}': expected one of {', '.join(METHODS)}")
        d = real_array(desired_dx_m, "desired deflections", DesignRequestError)
        k = self.scene.n_segments
        if d.shape != (k,):
            raise DesignRequestError(
                f"expected {k} desired deflections (one per segment, shape ({k},)), got shape {d.shape}"
            )
        b = self.field_tesla if field_tesla is None else real_number(field_tesla, "field", DesignRequestError)
        b = b or self.field_tesla  # 0 means the solver's field (as in the service)
        lo, hi = self.cfg["field_range_tesla"]
        if not lo <= b <= hi:
            raise DesignRequestError(
                f"field {b * 1e3:.3f} mT outside the configured range [{lo * 1e3:g}, {hi * 1e3:g}] mT"
            )
        limit = self.cfg["absurd_factor"] * self.max_dx_m * max(1.0, abs(b) / self.field_tesla)
        if np.max(np.abs(d)) > limit:
            raise DesignRequestError(
                f"desired deflection {np.max(np.abs(d)) * 1e3:.2f} mm is far beyond anything reachable "
                f"(largest in the dataset {self.max_dx_m * 1e3:.2f} mm at {self.field_tesla * 1e3:.1f} mT)"
            )
        return d, b

    def _tolerance(self, d: np.ndarray) -> float:
        return max(self.cfg["feasible_abs_m"], self.cfg["feasible_rel"] * float(np.max(np.abs(d))))

    def _starts(self, level: _Level, d: np.ndarray, n: int) -> np.ndarray:
        dist = squared_distances(level.dx, d)  # np.sum((level.dx - d) ** 2, axis=1), compiled
        top = np.argpartition(dist, min(len(dist) - 1, 50 * n))[: 50 * n]
        order = top[np.argsort(dist[top])]
        return distinct_rows(level.phi[order], np.deg2rad(self.cfg["basin_separation_deg"]), n)

    def design(
        self,
        desired_dx_m: Sequence[float],
        field_tesla: float | None = None,
        method: str = "auto",
        search_min_field: bool = True,
        robust: bool = True,
    ) -> DesignResult:
        """Design the magnetisation angles that produce ``desired_dx_m`` (m, one per segment).

        Args:
            desired_dx_m: requested PoI deflections.
            field_tesla: signed design field (None or 0: the solver's field).
            method: "auto", "surrogate", "surrogate+physics", "grid", "grid+physics" or "paper_baseline".
            search_min_field: for an infeasible request, search the field levels for the smallest
                field that makes it reachable (costs a babble per level the first time).
            robust: among the designs that reach the request return the one with the lowest expected
                raw MAPE for the scene's fabrication tolerances (``design/robust.py``); False: the
                nearest solution. Both report the chosen design's expected error.

        Raises:
            DesignRequestError: wrong number of segments, NaN/inf, absurd deflection, unknown method,
                field outside the configured range, or a surrogate method at a field without one.
        """
        result = self.design_many([DesignRequest(desired_dx_m, field_tesla, method, robust)], search_min_field)[0]
        if isinstance(result, Exception):
            raise result
        return result

    def design_many(
        self, requests: Sequence[DesignRequest], search_min_field: bool = True
    ) -> list[DesignResult | DesignRequestError]:
        """Several single-shape requests at once: those at the same field strength, method and
        robustness are solved together (every surrogate and elastica call batched over all their
        candidates), each by the same computation as :meth:`design` alone; what one request gets
        never depends on the others (no step compares across requests; the answers agree to the
        rounding of a larger batch).

        Returns:
            One entry per request, in order: its result, or the :class:`DesignRequestError` that
            :meth:`design` would raise for it.
        """
        with _BLAS.limit(limits=1, user_api="blas"):
            return self._design_many(requests, search_min_field)

    def _design_many(
        self, requests: Sequence[DesignRequest], search_min_field: bool
    ) -> list[DesignResult | DesignRequestError]:
        t0 = time.perf_counter()
        out: list[DesignResult | DesignRequestError | None] = [None] * len(requests)
        groups: dict[tuple[float, str, bool], list[tuple[int, np.ndarray, float]]] = {}
        for i, req in enumerate(requests):
            try:
                d, b, method = self._prepare(req)
            except DesignRequestError as exc:
                out[i] = exc
                continue
            groups.setdefault((self._key(b), method, req.robust), []).append((i, d, b))
        for (_, method, robust), members in groups.items():
            level = self._level(members[0][2])
            solved = self._solve_many(level, [d for _, d, _ in members], method, robust)
            for (i, d, b), result in zip(members, solved):
                out[i] = self._finish(result, d, b, robust, search_min_field, t0)
        return [r for r in out if r is not None]

    def _prepare(self, req: DesignRequest) -> tuple[np.ndarray, float, str]:
        """A request checked: the request, its signed field and the method it resolves to."""
        d, b = self._check(req.desired_dx_m, req.field_tesla, req.method)
        level = self._level(b)
        method = req.method
        if method == "auto":
            method = "surrogate+physics" if level.surrogate is not None else "grid+physics"
        if method.startswith("surrogate") and level.surrogate is None:
            raise DesignRequestError(f"no surrogate at {abs(b) * 1e3:.2f} mT: use method 'auto' or 'grid+physics'")
        return d, b, method

    def _finish(
        self, result: DesignResult, d: np.ndarray, b: float, robust: bool, search_min_field: bool, t0: float
    ) -> DesignResult:
        """The reachability answer, the message, and the angles flipped back for a negative field."""
        result.robust = robust
        if not result.feasible and search_min_field:
            self._min_field(d, abs(b), result)
        result.field_tesla = b
        result.message = self._message(result, self._tolerance(d))
        if b < 0:
            for arr in [
                result.phi_rad,
                result.grid_phi_rad,
                result.shape_phi_rad,
                result.min_field_phi_rad,
                *result.alternatives,
            ]:
                if arr.size:
                    arr[:] = np.mod(arr + math.pi, 2 * math.pi)
            result.min_field_tesla = -result.min_field_tesla
        result.solve_time_s = time.perf_counter() - t0
        return result

    def _solve_many(self, level: _Level, ds: list[np.ndarray], method: str, robust: bool) -> list[DesignResult]:
        """The named steps of the module docstring, for requests at one positive field."""
        robust = robust and method.endswith("physics")  # only a refining method finds alternatives
        candidates = self._candidates(level, ds, method, robust)
        founds = self._refine_on_physics(level, ds, method, candidates)
        expected = self._expected_errors(founds, ds, level.field_tesla, robust)
        results = []
        for d, found, exp in zip(ds, founds, expected):
            best = self._choose(level, found, exp, robust)
            results.append((found, best, self._result(level, d, method, found, best, exp)))
        self._near_bifurcations(level, results)
        for d, (_, _, result) in zip(ds, results):
            if not result.feasible:
                self._shape_match(level, d, result)
        return [result for _, _, result in results]

    def _candidates(
        self, level: _Level, ds: list[np.ndarray], method: str, robust: bool
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """Steps 1 and 2: grid starts in distinct basins, refined on the surrogate where the method says
        (the starts of every request in one batched LM).

        Returns for each request the candidates of the search without robustness and, robust, the
        extra ones: more basins screened (``robust.n_starts``) and refined, the best of them distinct
        in angle from each other and from the first (up to ``robust.candidates`` in all). The first
        part is exactly the search without robustness, so its answer (the nearest solution) is among
        them.
        """
        cfg, sur = self.cfg, level.surrogate
        none = np.zeros((0, self.scene.n_segments))
        if method == "paper_baseline":
            return [(self._baseline().predict_phi(d[None, :]), none) for d in ds]
        n_starts = 1 if method == "grid" else cfg["n_starts"]
        keep = cfg["physics_candidates"]
        starts = [
            self._starts(level, d, max(n_starts, self.robust_cfg["n_starts"]) if robust else n_starts) for d in ds
        ]
        if method.startswith("surrogate"):
            refined = self._surrogate_refine(sur, ds, starts, n_starts)
        out = []
        for i in range(len(ds)):
            if method.startswith("surrogate"):
                phi, err = refined[i]
                # converged starts rank equal, in the order of their grid starts (nearest basin first):
                # errors below the LM's tolerance are rounding, and must not decide which design is kept
                err = np.maximum(err, self._tolerance(ds[i]) * 1e-2)
                n = min(n_starts, phi.shape[0])
                plain = phi[:n][np.argsort(err[:n], kind="stable")][: keep if method == "surrogate+physics" else 1]
                pool = np.concatenate([plain, phi[n:][np.argsort(err[n:], kind="stable")]])
            elif method == "grid+physics":
                plain, pool = starts[i][:keep], starts[i]
            else:
                out.append((starts[i], none))
                continue
            if not robust or pool.shape[0] == plain.shape[0]:
                out.append((plain, none))
                continue
            out.append((plain, self._extra(plain, pool)))
        return out

    def _surrogate_refine(
        self, sur: Surrogate | None, ds: list[np.ndarray], starts: list[np.ndarray], n_plain: int
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """One batched LM on the surrogate for the starts of every request (each start is independent);
        the extra starts get half the iterations: they only need to land in their basin, the physics
        finishes them. Returns each request's refined starts and their errors."""
        n_iter = int(self.cfg["surrogate_iterations"])
        rows = [s.shape[0] for s in starts]
        budget = np.concatenate([np.where(np.arange(n) < n_plain, n_iter, max(1, n_iter // 2)) for n in rows])
        target = np.concatenate([np.broadcast_to(d, (n, d.size)) for d, n in zip(ds, rows)])
        tol = np.concatenate([np.full(n, self._tolerance(d) * 1e-2) for d, n in zip(ds, rows)])
        phi, err = surrogate_lm(
            sur, np.concatenate(starts), target, n_iter, tol, iterations_per_start=budget, stall_rel=SURROGATE_STALL_REL
        )
        bounds = np.cumsum([0, *rows])
        return [(phi[lo:hi], err[lo:hi]) for lo, hi in zip(bounds[:-1], bounds[1:])]

    def _extra(self, plain: np.ndarray, pool: np.ndarray) -> np.ndarray:
        """Rows of the pool beyond the plain ones that are distinct from them and from each other."""
        separation = np.deg2rad(self.cfg["alternative_separation_deg"])
        distinct = distinct_rows(pool, separation, pool.shape[0])
        extra = [row for row in distinct if circular_distance_to(row, plain) > separation]
        n_extra = max(0, self.robust_cfg["candidates"] - plain.shape[0])
        return np.array(extra[:n_extra]).reshape(-1, self.scene.n_segments)

    def _refine_on_physics(
        self, level: _Level, ds: list[np.ndarray], method: str, candidates: list[tuple[np.ndarray, np.ndarray]]
    ) -> list[_Found]:
        """Step 3: LM on the physics model (methods ``*+physics``), else one verification call, for the
        candidates of every request together.

        In the elastica every candidate (those of the plain search first, then the extra ones) is
        verified from zero field in one batched call; only those that miss their request by more than
        a fifth of the tolerance (where the LM would stop anyway) go through the LM, whose elastica
        calls start Newton from the shapes already solved (:class:`_WarmPhysics`), and are verified
        from zero field again (the better of the two verified designs is kept).
        """
        b, cfg = level.field_tesla, self.cfg
        refine = method.endswith("physics")
        parts = [np.concatenate([plain, extra]) if refine else plain for plain, extra in candidates]
        rows = [p.shape[0] for p in parts]
        phi = np.concatenate(parts)
        d = np.concatenate([np.broadcast_to(di, (n, di.size)) for di, n in zip(ds, rows)])
        tol = np.concatenate([np.full(n, self._tolerance(di)) for di, n in zip(ds, rows)])
        shapes = None
        if not refine or self.model.name != "elastica":
            if refine:  # no shapes to start from: the LM from the ramp, as it always was
                phi, dx, dy, valid = physics_lm(
                    self.physics, phi, d, b, cfg["physics_iterations"], cfg["fd_step_rad"], tol * 0.2
                )
            else:
                dx, dy, valid = self.physics(phi, b)
        else:
            pair = [ShapePair(np.zeros(self.scene.n_segments), b)]  # the solve does not depend on the request
            shapes = solve_designs(self.scene, phi, pair)
            err = _max_error(shapes, d)
            todo = np.flatnonzero(shapes.valid & (err > 0.2 * tol))
            if todo.size:
                owner = np.repeat(np.arange(len(rows)), rows)[todo]
                warm = _WarmPhysics(self.scene, owner)
                warm.remember(phi[todo], shapes.theta[0][todo], owner)
                moved, _, _, _ = physics_lm(
                    warm, phi[todo], d[todo], b, cfg["physics_iterations"], cfg["fd_step_rad"], tol[todo] * 0.2
                )
                again = solve_designs(self.scene, moved, pair)
                better = _max_error(again, d[todo]) < err[todo]
                phi = phi.copy()
                phi[todo[better]] = moved[better]
                shapes = shapes.replace(todo[better], again.subset(np.flatnonzero(better)))
            dx, dy, valid = shapes.dx[:, 0], shapes.dy[:, 0], shapes.valid
        err = np.where(valid, np.max(np.abs(dx - d), axis=1), np.inf)
        bounds = np.cumsum([0, *rows])
        out = []
        for (plain, _), lo, hi in zip(candidates, bounds[:-1], bounds[1:]):
            r = np.arange(lo, hi)
            sub = shapes.subset(r) if shapes is not None else None
            out.append(
                _Found(phi[r], dx[r], dy[r], valid[r], err[r], valid[r] & (err[r] <= tol[r]), sub, plain.shape[0])
            )
        return out

    def _expected_errors(
        self, founds: list[_Found], ds: list[np.ndarray], b: float, robust: bool
    ) -> list[list[ExpectedError | None]]:
        """Step 4: the fabrication tolerances propagated to every design that reaches its request
        (robust) or only to the nearest one (not robust), for every request in the same batched
        calls; None for a design not evaluated."""
        outs: list[list[ExpectedError | None]] = []
        groups, where = [], []
        for found, d in zip(founds, ds):
            outs.append([None] * found.phi.shape[0])
            which = np.flatnonzero(found.reaches) if robust else np.array([], dtype=int)
            if which.size == 0:  # nothing reaches (or not robust): the nearest design alone
                which = np.array([int(np.argmin(found.err))]) if np.any(np.isfinite(found.err)) else which
            if which.size == 0:
                continue
            nominal = found.shapes.subset(which) if found.shapes is not None else None
            groups.append((found.phi[which], [ShapePair(d, b)], nominal))
            where.append((len(outs) - 1, which))
        if not groups:
            return outs
        cfg = {k: v for k, v in self.robust_cfg.items() if k in ROBUST_DEFAULTS}
        for (i, which), errors in zip(where, expected_errors_grouped(self.scene, groups, cfg)):
            for j, e in zip(which, errors):
                outs[i][int(j)] = e
        return outs

    def _near_bifurcations(self, level: _Level, solved: list[tuple[_Found, int, DesignResult]]) -> None:
        """Flag each chosen design that a field ``bifurcation_field_step`` stronger jumps or loses: Newton
        from the design's shape (the field raised quasi-statically) where the elastica verified it,
        else the field ramped from zero; every request's design in one call."""
        b, step = level.field_tesla, self.cfg["bifurcation_field_step"]
        chosen = [(f, best, r) for f, best, r in solved if f.valid[best]]
        if not chosen:
            return
        phi = np.stack([f.phi[best] for f, best, _ in chosen])
        dx = np.stack([f.dx[best] for f, best, _ in chosen])
        if all(f.shapes is not None for f, _, _ in chosen):
            theta = np.stack([f.shapes.theta[0][best] for f, best, _ in chosen if f.shapes is not None])
            dx2, _, ok, _ = solve_warm(self.scene, phi, b * (1 + step), theta)
        else:
            dx2, _, ok = self.physics(phi, b * (1 + step))
        sensitivity = np.max(np.abs(dx2 - dx), axis=1) / step
        floor = np.maximum(np.max(np.abs(dx), axis=1), self.cfg["feasible_abs_m"])
        jumps = ~ok | ~(sensitivity <= self.cfg["bifurcation_gain"] * floor)
        for (_, _, result), flag in zip(chosen, jumps):
            result.near_bifurcation = bool(flag)

    def _choose(self, level: _Level, found: _Found, expected: list[ExpectedError | None], robust: bool) -> int:
        """Step 5: robust, the reaching design of lowest expected raw MAPE; otherwise, or when none
        reaches, the nearest solution. The nearest solution is kept when its expected p50 is within
        ``robust.nearest_tie_relative`` of the lowest (less than 40-60 made tentacles resolve); designs
        within ``robust.tie_relative`` of the lowest are a tie, won by the design nearer its grid design
        (one field here: the issue's lower-field rule has nothing to choose)."""
        if not robust:
            return int(np.argmin(found.err)) if np.any(np.isfinite(found.err)) else 0
        # the nearest solution: what the search without robustness finds (its candidates come first,
        # solved exactly as there), not the smallest error overall, which among exact designs is a
        # matter of micrometres
        first = found.err[: max(1, found.n_plain)]
        nearest = int(np.argmin(first)) if np.any(np.isfinite(first)) else int(np.argmin(found.err))
        reaching = [int(i) for i in np.flatnonzero(found.reaches) if expected[i] is not None]
        if not reaching:
            return nearest
        errors = [expected[i] for i in reaching]
        pick = least_sensitive(
            [e for e in errors if e is not None],
            self._grid_gaps(found.phi[reaching]),
            float(self.robust_cfg["tie_relative"]),
            reaching.index(nearest) if nearest in reaching else -1,
            float(self.robust_cfg["nearest_tie_relative"]),
        )
        return int(reaching[pick]) if pick >= 0 else nearest

    def _result(
        self,
        level: _Level,
        d: np.ndarray,
        method: str,
        found: _Found,
        best: int,
        expected: list[ExpectedError | None],
    ) -> DesignResult:
        """The answer around design ``best``: its grid design, prediction, alternatives, expected error."""
        phi, dx, b, sur = found.phi, found.dx, level.field_tesla, level.surrogate
        grid_phi, grid_dx = self._grid_design(level, phi[best])
        predicted = sur.predict(phi[best])[0] if sur is not None and method != "grid" else grid_dx
        if method == "grid":
            predicted = dx[best]
        feasible = bool(found.reaches[best])
        others = distinct_rows_idx(phi, found.reaches, best, np.deg2rad(self.cfg["alternative_separation_deg"]))
        return DesignResult(
            phi_rad=np.mod(phi[best].copy(), 2 * math.pi),
            predicted_dx_m=np.asarray(predicted, float),
            verified_dx_m=dx[best].copy(),
            verified_by=self.model.name,
            feasible=feasible,
            stable=bool(found.valid[best]),
            solve_time_s=0.0,
            grid_phi_rad=grid_phi,
            grid_predicted_dx_m=grid_dx,
            error_mape=mape(dx[best], d),
            scale=shape_scale(dx[best], d),
            min_field_tesla=b if feasible else 0.0,
            method_used=method,
            alternatives=[np.mod(phi[i].copy(), 2 * math.pi) for i in others],
            desired_dx_m=d.copy(),
            verified_dy_m=found.dy[best].copy(),
            error_max_m=float(found.err[best]),
            field_tesla=b,
            alternatives_dx_m=[dx[i].copy() for i in others],
            expected=expected[best],
            alternatives_expected=[expected[i] for i in others],
        )

    def _grid_design(self, level: _Level, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The nearest grid design and its deflection from the dataset (exact physics)."""
        grid, idx = self._nearest_grid(phi)
        n = grid_angles_rad(self.config["babble"]["step_deg"]).size
        flat = int(np.ravel_multi_index(tuple(idx), (n,) * idx.size))
        data = level.dataset
        if flat < len(data) and np.allclose(data.phi_rad[flat], grid):
            return grid, data.dx_m[flat].copy()
        return grid, np.full(idx.size, np.nan)

    def _grid_gaps(self, phi: np.ndarray) -> list[float]:
        """The largest angle (on the circle) between each design of ``phi`` (R, K) and its nearest grid
        design: :func:`circular_distance` row by row (the robust choice's tie-break)."""
        grid, _ = self._nearest_grid(phi)
        return [float(g) for g in np.max(np.abs(np.mod(phi - grid + math.pi, 2 * math.pi) - math.pi), axis=1)]

    def _nearest_grid(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The nearest grid design of each design in ``phi`` (..., K) and its indices on the grid axis."""
        axis = grid_angles_rad(self.config["babble"]["step_deg"])
        n = axis.size
        idx = np.mod(np.rint(np.mod(phi, 2 * math.pi) / (2 * math.pi / n)).astype(int), n)
        return axis[idx], idx

    def _shape_match(self, level: _Level, d: np.ndarray, result: DesignResult) -> None:
        """(b) of the reachability answer: min over phi, s of |s f(phi) - d|."""
        unit = d / max(np.linalg.norm(d), 1e-300)
        cos = (level.dx @ unit) / np.maximum(np.linalg.norm(level.dx, axis=1), 1e-300)
        start = level.phi[int(np.argmax(cos))][None, :]
        if level.surrogate is not None:
            start, _ = surrogate_lm(level.surrogate, start, d, self.cfg["surrogate_iterations"], 0.0, shape=True)
        phi, dx, _, valid = physics_lm(
            self.physics, start, d, level.field_tesla, 2, self.cfg["fd_step_rad"], 0.0, shape=True
        )
        if valid[0]:
            result.shape_phi_rad = np.mod(phi[0], 2 * math.pi)
            result.shape_dx_m = dx[0]
            result.scale = shape_scale(dx[0], d)

    def _min_field(self, d: np.ndarray, b: float, result: DesignResult) -> None:
        """(c): the smallest field level (up to the coil limit) at which ``d`` is reachable."""
        tol = self._tolerance(d)
        limit = self.cfg["coil_limit_tesla"]
        for level_b in sorted(abs(x) for x in self.cfg["field_levels_tesla"]):
            if level_b > limit + 1e-12 or self._key(level_b) == self._key(b):
                continue
            level = self._level(level_b)
            starts = self._starts(level, d, self.cfg["physics_candidates"])
            phi, dx, _, valid = physics_lm(
                self.physics, starts, d, level_b, self.cfg["physics_iterations"], self.cfg["fd_step_rad"], tol * 0.2
            )
            err = np.where(valid, np.max(np.abs(dx - d), axis=1), np.inf)
            if np.min(err) <= tol:
                result.min_field_tesla = level_b
                result.min_field_phi_rad = np.mod(phi[int(np.argmin(err))], 2 * math.pi)
                return

    def _message(self, r: DesignResult, tol: float) -> str:
        def mm(values: Sequence[float] | np.ndarray) -> str:
            return "(" + ", ".join(f"{1e3 * x:.2f}" for x in values) + ") mm"

        if r.feasible:
            text = f"reachable: verified {mm(r.verified_dx_m)}, max error {r.error_max_m * 1e3:.3f} mm"
        elif not r.stable:
            text = "no stable verified design found near the request"
        else:
            text = (
                f"not reachable at {r.field_tesla * 1e3:.1f} mT: nearest reachable "
                f"{mm(r.verified_dx_m)} (max error {r.error_max_m * 1e3:.2f} mm > {tol * 1e3:.2f} mm); "
                f"best shape match needs scale {r.scale:.2f}"
            )
            if r.min_field_tesla:
                text += f"; reachable at {abs(r.min_field_tesla) * 1e3:.1f} mT"
            else:
                text += "; no field level up to the coil limit reaches it"
        if r.near_bifurcation:
            text += "; WARNING: near a bifurcation (small field changes jump the shape)"
        if r.expected is not None and r.expected.valid:
            e = r.expected
            choice = (
                f"least sensitive of {1 + len(r.alternatives)} reaching design(s)"
                if r.robust and r.feasible
                else "nearest solution"
            )
            text += (
                f"; expected on made tentacles ({choice}, {e.method}): raw MAPE p50 "
                f"{100 * e.raw_mape_p50:.1f} %, p90 {100 * e.raw_mape_p90:.1f} %"
            )
        return text

    # -- the paper's method --------------------------------------------------------------------------
    def _baseline(self) -> PaperBaseline:
        if self.baseline is None:
            level = self.levels[self._key(self.field_tesla)]
            path = (
                self.cache_dir / f"paper_baseline_{self._stem(self.scene, self.field_tesla)}.pt"
                if self.cache_dir
                else None
            )
            if path is not None and path.exists():
                try:
                    self.baseline = PaperBaseline.load(path)
                    return self.baseline
                except (ValueError, OSError, RuntimeError, KeyError):
                    pass
            c = self.config["paper_baseline"]
            lm = LMConfig(
                max_epochs=int(c["max_epochs"]),
                max_fail=int(c["max_fail"]),
                mu_initial=float(c["mu_initial"]),
                mu_decrease=float(c["mu_decrease"]),
                mu_increase=float(c["mu_increase"]),
                mu_max=float(c["mu_max"]),
            )
            if self.progress:
                self.progress("training the paper baseline (Levenberg-Marquardt)")
            self.baseline, _, _ = PaperBaseline.train(
                level.phi, level.dx, c["theta_max_deg"], c["hidden_layers"], c["hidden_width"], lm, c["seed"]
            )
            if path is not None:
                self.baseline.save(path)
        return self.baseline


def training_settings(config: dict[str, Any], model: str | ForwardModel) -> dict[str, Any]:
    """What a trained surrogate depends on besides scene and field: the babble that made its data and
    the training settings of ``config`` (``threads`` only changes the speed)."""
    s, c = config["surrogate"], config["babble"]
    return {
        "babble_model": model if isinstance(model, str) else str(model.name),
        "step_deg": float(c["step_deg"]),
        "hidden": [int(h) for h in s["hidden"]],
        **{key: float(s[key]) for key in ("learning_rate", "val_fraction", "test_fraction")},
        **{key: int(s[key]) for key in ("epochs", "batch_size", "seed")},
    }


def load_surrogate(path: Path, scene: Scene, field_tesla: float, settings: dict[str, Any]) -> Surrogate:
    """A saved surrogate, if it was trained for this scene, field and these :func:`training_settings`.

    Raises:
        SurrogateMismatchError: another scene, field, format or training settings.
    """
    surrogate = Surrogate.load(path, scene.fingerprint(), field_tesla)
    trained = surrogate.meta.get("training")
    if trained != settings:
        changed = sorted(k for k in settings if not isinstance(trained, dict) or trained.get(k) != settings[k])
        raise SurrogateMismatchError(f"{path}: trained with other settings ({', '.join(changed) or 'none recorded'})")
    return surrogate


def circular_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Largest per-segment angle between two designs, on the circle (radians, 0..pi)."""
    diff = np.mod(np.asarray(a) - np.asarray(b) + math.pi, 2 * math.pi) - math.pi
    return float(np.max(np.abs(diff)))


def distinct_rows(phi: np.ndarray, separation_rad: float, n: int) -> np.ndarray:
    """The first ``n`` rows of ``phi`` (in order) that are farther than ``separation_rad`` apart.

    Greedy in order: a row is picked exactly when it is farther than ``separation_rad`` (on the
    circle, in its largest angle) from every row picked before it (compiled:
    :func:`tentacle_core.design.compiled.distinct_indices`).
    """
    return phi[distinct_indices(phi, separation_rad, n)]


def shape_scale(reached_dx_m: np.ndarray, desired_dx_m: np.ndarray) -> float:
    """The s minimising |s r - d| (the paper's normalised shape): s = r.d / r.r (nan when r = 0)."""
    r, d = np.asarray(reached_dx_m, float), np.asarray(desired_dx_m, float)
    rr = float(r @ r)
    return float(r @ d) / rr if rr > 0 else math.nan


def circular_distance_to(row: np.ndarray, others: np.ndarray) -> float:
    """Smallest :func:`circular_distance` from ``row`` to any row of ``others`` (inf when none)."""
    if others.shape[0] == 0:
        return math.inf
    gaps = np.mod(others - row + math.pi, 2 * math.pi) - math.pi
    return float(np.min(np.max(np.abs(gaps), axis=1)))


def distinct_rows_idx(phi: np.ndarray, mask: np.ndarray, best: int, separation_rad: float) -> list[int]:
    """Indices (other than ``best``) of masked rows farther than ``separation_rad`` from each other and best."""
    # the greedy pick of distinct_rows with best first (best itself, at distance 0, is never picked again)
    rows = np.concatenate([[best], np.flatnonzero(mask)])
    return [int(rows[i]) for i in distinct_indices(phi[rows], separation_rad, rows.size)[1:]]


def ship_surrogate(cache_dir: Path, progress: Callable[[str], None] | None = print) -> Path:
    """Build (or load from ``cache_dir``) the surrogate of the shipped scene and ``config/design.yaml`` at the
    scene's default field and copy it into :data:`SHIPPED_DIR`, where a fresh clone finds it."""
    import shutil

    from tentacle_core.scene import load_scene

    scene = load_scene()
    field_tesla = abs(scene.default_field_tesla)
    DesignSolver.load_or_build(scene, field_tesla, cache_dir, progress=progress)
    name = f"surrogate_{DesignSolver._stem(scene, field_tesla)}.pt"
    source = Path(cache_dir) / name
    if not source.exists():  # the cache had none: the shipped one matched and was loaded
        return SHIPPED_DIR / name
    SHIPPED_DIR.mkdir(parents=True, exist_ok=True)
    for stale in SHIPPED_DIR.glob("surrogate_*.pt"):  # one scene, one shipped surrogate
        stale.unlink()
    shutil.copyfile(source, SHIPPED_DIR / name)
    return SHIPPED_DIR / name


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m tentacle_core.design.inverse --ship``: refresh the shipped surrogate after a scene change."""
    import argparse

    from tentacle_core.config import CACHE_DIR

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument(
        "--ship", action="store_true", help="train (or take from the cache) and copy to config/trained/"
    )
    parser.add_argument("--cache-dir", type=Path, default=CACHE_DIR)
    args = parser.parse_args(argv)
    if not args.ship:
        parser.print_help()
        return 2
    print(f"shipped {ship_surrogate(args.cache_dir)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
