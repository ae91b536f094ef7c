"""multifidelity: the elastica plus a learned correction towards fem3d, at the elastica's speed.

The elastica is tens of micrometres (5.8 % of the largest deflection at worst over the designs of
the shipped 5 mT dataset, the worst near antiparallel: config/model_accuracy.yaml) away from fem3d,
and that gap is the rod model's form (a Kirchhoff rod against a 3D solid with round cores), not its
discretisation; fem3d costs ~6-60 s a design. This model learns the gap from a fem3d dataset:

    y_fem3d(phi) = y_elastica(phi) + r(phi),   y = (dx_1..dx_K, dy_1..dy_K),

each output of r being a least-squares part in (1, sin phi_k, cos phi_k, y_elastica, s_elastica)
plus a Gaussian process on what is left, where s_elastica = dy_elastica / dln|B| is the elastica's
sensitivity to the field (one tridiagonal solve at its equilibrium: :func:`field_sensitivity`). Much of the gap is a
stiffness the rod model gets slightly wrong, and a stiffness error acts as a field error: its effect
on a design is that design's sensitivity times a small factor. Near antiparallel (a tip core close to
buckling) the sensitivity grows tenfold over a few degrees, which a kernel on the angles alone cannot
follow (8-fold cross-validated worst on the 176 shipped designs: 0.83 % on the angles alone,
0.16 % with the sensitivity). The GP's inputs
are the angles, through exp(-1/2 sum_k 4 sin^2(dphi_k / 2) / l_k^2) (a product of periodic kernels,
so the correction is the same at phi and phi + 2 pi), and the elastica's outputs and sensitivities
in mm, through a squared exponential with a length scale each (automatic relevance: a length at its
upper bound switches an input off). Each output has its own length scales, nugget and signal
variance, fitted by the marginal likelihood. The predictive standard deviation is the uncertainty of
each prediction (``diagnostics["residual_std_m"]``).

Data: fem3d (mesh level 1, the reference of ``auto``) solved on a scrambled Sobol sample of the
three angles (space-filling over the periodic cube [0, 2 pi)^K) plus an independent uniform sample
held out for the error, all at the design field, by the sweep on Dask (``multifidelity_build``). The
dataset file ``config/datasets/fem3d_<scene fingerprint>_<field uT>uT.npz`` is bound to the scene
and field; the model answers only there (at another strength the answer is the elastica's, with
status ``outside_validity``, and ``auto`` moves on). The centreline is the elastica's: only the points
of interest are corrected.

Rebuild the dataset (resumes chunk by chunk; ``--engine dask`` on a LocalCluster, or
``--dask-address`` for a lab's cluster)::

    python -m tentacle_core.physics.multifidelity_build build --workers 1
    python -m tentacle_core.physics.multifidelity_build fit      # hyperparameters and held-out error
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tentacle_core.config import CONFIG_DIR
from tentacle_core.physics.base import BatchResult, ForwardResult
from tentacle_core.physics.dataset import BabbleDataset, BabbleError
from tentacle_core.physics.field import FieldLike
from tentacle_core.scene import Scene

DATASET_DIR = CONFIG_DIR / "datasets"
#: the fidelity the correction is learned towards, and its options (auto's reference level)
TARGET_MODEL = "fem3d"
TARGET_OPTIONS: dict[str, Any] = {"mesh_level": 1}
#: the dataset's sample: Sobol training designs, every HELD_OUT_EVERY-th design an independent one.
#: The size is what one worker solved in 60 minutes on the shared 2-core machine (about 60 s a fem3d
#: design under that load); a longer list starts with the same designs, so a bigger build extends it
N_TRAIN = 112
N_HELD_OUT = 16
HELD_OUT_EVERY = 8
SOBOL_SEED = 0
HELD_OUT_SEED = 1
#: the extension where the correction was weakest: on the first 128 designs the five worst
#: cross-validated errors (0.65 %, 0.56 %, 0.50 %, 0.49 %, 0.48 %) all have the tip core within 30 deg
#: of antiparallel to the field (small deflections near the tip's buckling). Designs with the tip core
#: within ANTIPARALLEL_WINDOW_DEG of antiparallel, appended after the space-filling ones (every
#: HELD_OUT_EVERY-th again an independent held-out design). 32 of them ship (51 min on one worker
#: under a load average of 20-27); they raised the cross-validated worst case near antiparallel from
#: 0.65 % to 1.50 % instead of lowering it: sampling the region found harder designs (a tip core near
#: buckling, 1-3 mm deflections) than the first 128 held, so the figure is now the more honest one
#: 16 more (n_antiparallel 48, 9 min on one worker at load 8) were solved after the model took the
#: elastica's field sensitivity as an input; fitted on the first 160 designs, it predicted them to
#: 0.12 % at worst (the model on angles alone: 0.56 %)
N_ANTIPARALLEL = 48
ANTIPARALLEL_SOBOL_SEED = 2
ANTIPARALLEL_HELD_OUT_SEED = 3
#: the regime table's window (physics.regime), repeated here so the sampling needs no scene
ANTIPARALLEL_WINDOW_DEG = 30.0
CHUNK_SIZE = 8
FIT_FORMAT_VERSION = 2
#: bounds of the length scales (rad for the angles, mm for the elastica's outputs and sensitivities)
LENGTH_BOUNDS = (0.05, 50.0)


def dataset_path(scene: Scene, field_tesla: float, directory: Path = DATASET_DIR) -> Path:
    """Where the fem3d dataset of ``scene`` at ``field_tesla`` lives."""
    return Path(directory) / f"{TARGET_MODEL}_{scene.fingerprint()}_{abs(field_tesla) * 1e6:.0f}uT.npz"


def dataset_designs(
    n_segments: int,
    n_train: int = N_TRAIN,
    n_held_out: int = N_HELD_OUT,
    held_out_every: int = HELD_OUT_EVERY,
    n_antiparallel: int = N_ANTIPARALLEL,
) -> tuple[np.ndarray, np.ndarray]:
    """The designs of the dataset, in the order they are solved, and which of them are held out.

    Training designs are a scrambled Sobol sequence over [0, 2 pi)^K (space-filling in every
    projection, and the periodic cube has no boundary to under-sample); held-out designs are uniform
    random from another seed. Every ``held_out_every``-th design is a held-out one, so any prefix of
    the list (a build cut short) still has both kinds. Then ``n_antiparallel`` designs with the tip
    core near antiparallel (:func:`antiparallel_designs`), laid out the same way: the list with an extension
    starts with the list without, so a build extends the dataset it finds.

    Returns:
        (N, K) angles in radians, (N,) bool held-out mask.
    """
    n_extra_held = n_antiparallel // held_out_every
    base, base_mask = _interleave(
        _sobol_angles(n_segments, n_train, SOBOL_SEED),
        np.random.default_rng(HELD_OUT_SEED).uniform(0.0, 2.0 * math.pi, size=(n_held_out, n_segments)),
        held_out_every,
    )
    extra, extra_mask = _interleave(
        antiparallel_designs(n_segments, n_antiparallel - n_extra_held, ANTIPARALLEL_SOBOL_SEED),
        antiparallel_designs(n_segments, n_extra_held, ANTIPARALLEL_HELD_OUT_SEED, sobol=False),
        held_out_every,
    )
    return np.concatenate([base, extra.reshape(-1, n_segments)]), np.concatenate([base_mask, extra_mask])


def _sobol_angles(n_segments: int, n: int, seed: int) -> np.ndarray:
    """The first ``n`` points of a scrambled Sobol sequence over [0, 2 pi)^K."""
    from scipy.stats import qmc

    # drawn as a power of 2, where Sobol's balance holds; the first points do not depend on how many
    n_sobol = 1 << max(0, math.ceil(math.log2(max(n, 1))))
    return np.asarray(2.0 * math.pi * qmc.Sobol(d=n_segments, scramble=True, seed=seed).random(n_sobol)[:n])


def antiparallel_designs(n_segments: int, n: int, seed: int, sobol: bool = True) -> np.ndarray:
    """``n`` designs with the tip core within ``ANTIPARALLEL_WINDOW_DEG`` of antiparallel (pi, at the
    dataset's field along the scene's axis) and the other cores anywhere: a scrambled Sobol sequence
    (or uniform random, for held-out designs) over that box, so the region is filled evenly."""
    window = math.radians(ANTIPARALLEL_WINDOW_DEG)
    if sobol:
        unit = _sobol_angles(n_segments, n, seed) / (2.0 * math.pi)
    else:
        unit = np.random.default_rng(seed).uniform(0.0, 1.0, size=(n, n_segments))
    points = 2.0 * math.pi * unit
    points[:, -1] = math.pi + (2.0 * unit[:, -1] - 1.0) * window
    return np.asarray(points)


def _interleave(train: np.ndarray, held: np.ndarray, held_out_every: int) -> tuple[np.ndarray, np.ndarray]:
    """Training and held-out designs in one list, every ``held_out_every``-th a held-out one."""
    designs: list[np.ndarray] = []
    mask: list[bool] = []
    ti = hi = 0
    while ti < len(train) or hi < len(held):
        take_held = hi < len(held) and (len(designs) % held_out_every == held_out_every - 1 or ti >= len(train))
        if take_held:
            designs.append(held[hi])
            hi += 1
        else:
            designs.append(train[ti])
            ti += 1
        mask.append(take_held)
    return np.array(designs), np.array(mask, dtype=bool)


# -- the residual model ---------------------------------------------------------------------------
class ModelDataError(RuntimeError):
    """The dataset or fit file is missing, corrupt or made for another scene or field."""


@dataclass(frozen=True)
class DesignInputs:
    """What the correction of N designs is a function of: the angles (N, K) in rad (at the dataset's
    one-axis field), the elastica's outputs (dx | dy) and their sensitivities dy / dln|B|, (N, 2K) in m."""

    phi_rad: np.ndarray
    elastica_m: np.ndarray
    sensitivity_m: np.ndarray

    def __len__(self) -> int:
        return int(self.phi_rad.shape[0])

    def take(self, rows: np.ndarray) -> DesignInputs:
        """The inputs of a subset of the designs (boolean mask or indices)."""
        return DesignInputs(self.phi_rad[rows], self.elastica_m[rows], self.sensitivity_m[rows])

    def physics_mm(self) -> np.ndarray:
        """(N, 4K) the elastica's outputs and sensitivities in mm (the GP's non-angle inputs)."""
        return np.concatenate([self.elastica_m, self.sensitivity_m], axis=1) * 1e3


def _kernel_terms(a: DesignInputs, b: DesignInputs) -> np.ndarray:
    """(K + 4K, Na, Nb) squared distances per input: the chords 4 sin^2((a_k - b_k) / 2) of the
    angles (= |(cos, sin)(a_k) - (cos, sin)(b_k)|^2, periodic), then the squared differences of the
    elastica's outputs and sensitivities in mm."""
    chords = 4.0 * np.sin(0.5 * (a.phi_rad.T[:, :, None] - b.phi_rad.T[:, None, :])) ** 2
    pa, pb = a.physics_mm(), b.physics_mm()
    return np.concatenate([chords, (pa.T[:, :, None] - pb.T[:, None, :]) ** 2])


def _kernel(terms: np.ndarray, length: np.ndarray) -> np.ndarray:
    """exp(-1/2 sum_i d_i / l_i^2): a squared exponential with a length scale per input."""
    return np.asarray(np.exp(-0.5 * np.tensordot(1.0 / length**2, terms, axes=1)))


def _features(inputs: DesignInputs) -> np.ndarray:
    """The features of the linear part of the correction: 1, sin phi_k, cos phi_k, the elastica's
    outputs and its sensitivities (in mm, for conditioning): much of the gap is a rescaling of the
    elastica's shape (the first core comes out ~4 % further in the elastica on every design) and a
    stiffness error, which moves each design along its field sensitivity."""
    phi = inputs.phi_rad
    return np.concatenate([np.ones((phi.shape[0], 1)), np.sin(phi), np.cos(phi), inputs.physics_mm()], axis=1)


def _fit_one(terms: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
    """Length scales and nugget of one output (standardised ``y``) by the marginal likelihood, the
    signal variance profiled out; analytic gradients."""
    from scipy.optimize import minimize

    k, n = terms.shape[0], y.size

    def objective(theta: np.ndarray) -> tuple[float, np.ndarray]:
        length, nugget = np.exp(theta[:k]), math.exp(theta[k])
        r = _kernel(terms, length)
        c = r + nugget * np.eye(n)
        try:
            chol = np.linalg.cholesky(c)
        except np.linalg.LinAlgError:
            return 1e30, np.zeros(k + 1)
        alpha = _cho_solve(chol, y)
        q = max(float(y @ alpha), 1e-300)
        c_inv = _cho_solve(chol, np.eye(n))
        value = 0.5 * n * math.log(q / n) + float(np.sum(np.log(np.diag(chol))))
        # dC/dlog l_k = R * d_k / l_k^2, dC/dlog g = g I
        w = c_inv - (n / q) * np.outer(alpha, alpha)
        grad = [0.5 * float(np.sum(w * r * terms[j])) / length[j] ** 2 for j in range(k)]
        grad.append(0.5 * nugget * float(np.trace(w)))
        return value, np.array(grad)

    bounds = [(math.log(LENGTH_BOUNDS[0]), math.log(LENGTH_BOUNDS[1]))] * k + [(math.log(1e-10), math.log(0.5))]
    best = None
    for start in (0.7, 2.0):
        x0 = np.array([math.log(start)] * k + [math.log(1e-4)])
        res = minimize(objective, x0, jac=True, method="L-BFGS-B", bounds=bounds)
        if best is None or res.fun < best.fun:
            best = res
    assert best is not None
    return np.exp(best.x[:k]), float(math.exp(best.x[k]))


@dataclass
class ResidualGP:
    """Gaussian processes on the residual fem3d - elastica of the 2K outputs (dx then dy per core).

    The prior mean is a least-squares fit in the features of :func:`_features`; one GP per output
    models what is left (its own length scale per input of :func:`_kernel_terms`, nugget and signal
    variance).
    """

    inputs: DesignInputs  # the N training designs
    residual_m: np.ndarray  # (N, M)
    length: np.ndarray  # (M, K + 2M): rad for the angles, mm for the elastica's outputs and sensitivities
    nugget: np.ndarray  # (M,)
    mean_coef: np.ndarray = field(init=False)
    scale_m: np.ndarray = field(init=False)
    signal_var: np.ndarray = field(init=False)
    alpha: np.ndarray = field(init=False)
    chol_inv: np.ndarray = field(init=False)  # (M, N, N) inverse Cholesky factors: variances by one product

    def __post_init__(self) -> None:
        y = self._standardised()
        terms = _kernel_terms(self.inputs, self.inputs)
        n, m = y.shape
        self.chol_inv = np.empty((m, n, n))
        self.alpha = np.empty((m, n))
        for j in range(m):
            c = _kernel(terms, self.length[j]) + self.nugget[j] * np.eye(n)
            chol = np.linalg.cholesky(c)
            self.alpha[j] = _cho_solve(chol, y[:, j])
            self.chol_inv[j] = _solve_lower(chol, np.eye(n))
        self.signal_var = np.einsum("nm,mn->m", y, self.alpha) / n

    def _standardised(self) -> np.ndarray:
        h = _features(self.inputs)
        self.mean_coef = np.linalg.lstsq(h, self.residual_m, rcond=None)[0]
        rest = self.residual_m - h @ self.mean_coef
        self.scale_m = np.maximum(rest.std(axis=0), 1e-12)
        return np.asarray(rest / self.scale_m)

    @classmethod
    def fit(cls, inputs: DesignInputs, residual_m: np.ndarray) -> ResidualGP:
        """Hyperparameters of every output by its marginal likelihood."""
        from threadpoolctl import threadpool_limits

        terms = _kernel_terms(inputs, inputs)
        m = residual_m.shape[1]
        probe = cls(inputs, residual_m, np.ones((m, terms.shape[0])), np.full(m, 1e-2))
        y = probe._standardised()
        # hundreds of small factorisations: BLAS threads only wait on each other (100x on a busy machine)
        with threadpool_limits(limits=1, user_api="blas"):
            fitted = [_fit_one(terms, y[:, j]) for j in range(m)]
        return cls(inputs, residual_m, np.array([f[0] for f in fitted]), np.array([f[1] for f in fitted]))

    def predict(self, inputs: DesignInputs) -> tuple[np.ndarray, np.ndarray]:
        """Mean and standard deviation of the residual at N designs, both (N, M) in m."""
        terms = _kernel_terms(inputs, self.inputs)
        mean = _features(inputs) @ self.mean_coef
        std = np.empty_like(mean)
        for j in range(self.alpha.shape[0]):
            kx = _kernel(terms, self.length[j])
            mean[:, j] += (kx @ self.alpha[j]) * self.scale_m[j]
            v = self.chol_inv[j] @ kx.T
            var = np.maximum(1.0 + self.nugget[j] - np.sum(v * v, axis=0), 0.0)
            std[:, j] = np.sqrt(var * self.signal_var[j]) * self.scale_m[j]
        return mean, std


def _solve_lower(chol: np.ndarray, b: np.ndarray) -> np.ndarray:
    from scipy.linalg import solve_triangular

    return np.asarray(solve_triangular(chol, b, lower=True, check_finite=False))


def _cho_solve(chol: np.ndarray, b: np.ndarray) -> np.ndarray:
    from scipy.linalg import cho_solve

    return np.asarray(cho_solve((chol, True), b, check_finite=False))


# -- data, fit and held-out error -------------------------------------------------------------------
def relative_errors(dx_m: np.ndarray, reference_dx_m: np.ndarray) -> np.ndarray:
    """Per design: max_k |dx_k - ref_k| / max_k |ref_k| (the metric of the accuracy table)."""
    scale = np.max(np.abs(reference_dx_m), axis=1)
    return np.asarray(np.max(np.abs(dx_m - reference_dx_m), axis=1) / np.where(scale > 0, scale, np.nan))


def fit_path(dataset_file: Path) -> Path:
    """The fit file next to a dataset: fitted hyperparameters and the held-out error."""
    return dataset_file.with_name(dataset_file.name.replace(f"{TARGET_MODEL}_", "multifidelity_", 1)).with_suffix(
        ".json"
    )


def _data_digest(data: BabbleDataset) -> str:
    import hashlib

    blob = b"".join(np.ascontiguousarray(a, dtype=float).tobytes() for a in (data.phi_rad, data.dx_m, data.dy_m))
    return hashlib.sha256(blob).hexdigest()[:16]


def field_sensitivity(scene: Scene, phi_rad: np.ndarray, field_tesla: FieldLike, theta_rad: np.ndarray) -> np.ndarray:
    """The elastica's sensitivity d(dx | dy) / dln|B| of N designs at their equilibria ``theta_rad``
    (N, n), (N, 2K) in m (NaN where the equilibrium is not a stable one).

    By the implicit function theorem at the equilibrium g(theta, B) = 0: the magnetic part of the
    gradient is linear in B, so dtheta / dln|B| = -H^-1 (B m h sin(theta + phi)), one tridiagonal
    solve, and the core centroids move along their (linear) kinematics; no Newton iterations.
    """
    from tentacle_core.physics import elastica
    from tentacle_core.physics.field import as_field

    vector = as_field(field_tesla)
    mesh = elastica.build_mesh(scene, elastica.DEFAULT_N_ELEMENTS)
    phi_el = elastica.element_angles(mesh, vector.equivalent_phi(np.atleast_2d(phi_rad)))
    theta = np.atleast_2d(theta_rad)
    known = np.all(np.isfinite(theta), axis=1)
    theta = np.nan_to_num(theta)
    field = np.full(theta.shape[0], vector.tesla)
    _, diag, off = elastica.gradient_hessian(mesh, theta, phi_el, field)
    stable = elastica.negative_eigenvalue_count(diag, off) == 0
    dtheta = -_tridiagonal_solve(diag, off, field[:, None] * mesh.magnetic_hm * np.sin(theta + phi_el))
    moved = np.zeros((theta.shape[0], mesh.n + 1, 2))
    moved[:, 1:, 0] = np.cumsum(mesh.length_m * np.cos(theta) * dtheta, axis=1)
    moved[:, 1:, 1] = np.cumsum(mesh.length_m * np.sin(theta) * dtheta, axis=1)
    centroids = elastica.core_centroids(mesh, moved, scene.n_segments)
    out = np.concatenate([centroids[..., 0], centroids[..., 1]], axis=1)
    out[~(known & stable)] = np.nan
    return np.asarray(out)


def _tridiagonal_solve(diag: np.ndarray, off: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """H x = rhs for N symmetric tridiagonal H (diagonals (N, n), off-diagonal (n-1,)), exactly
    (Thomas; stable without pivoting where H is positive definite, the only designs used): near
    buckling H is nearly singular, and there the sensitivity is large and must not be damped."""
    n = diag.shape[1]
    d = np.ascontiguousarray(diag.T, dtype=float).copy()
    z = np.ascontiguousarray(rhs.T, dtype=float).copy()
    for i in range(1, n):
        ratio = off[i - 1] / d[i - 1]
        d[i] -= ratio * off[i - 1]
        z[i] -= ratio * z[i - 1]
    x = np.empty_like(z)
    x[n - 1] = z[n - 1] / d[n - 1]
    for i in range(n - 2, -1, -1):
        x[i] = (z[i] - off[i] * x[i + 1]) / d[i]
    return np.asarray(x.T)


def elastica_inputs(scene: Scene, phi_rad: np.ndarray, field_tesla: float) -> tuple[DesignInputs, np.ndarray]:
    """The correction's inputs of designs at a one-axis field (elastica (dx | dy) and its field
    sensitivity, (N, 2K) each) and whether each is valid."""
    from tentacle_core.physics import elastica

    batch = elastica.MODEL.solve_batch(scene, phi_rad, field_tesla)
    y = np.concatenate([batch.dx_m, batch.dy_m], axis=1)
    sens = field_sensitivity(scene, phi_rad, field_tesla, batch.diagnostics["theta_rad"])
    ok = np.asarray(batch.valid, dtype=bool) & np.all(np.isfinite(sens), axis=1)
    return DesignInputs(np.asarray(phi_rad, dtype=float), y, sens), ok


def training_split(data: BabbleDataset) -> tuple[np.ndarray, np.ndarray]:
    """(train, held_out) masks over the dataset's designs (both only where fem3d was valid)."""
    held = np.zeros(len(data), dtype=bool)
    held[[i for i in data.header.get("held_out_index", []) if i < len(data)]] = True
    return data.valid & ~held, data.valid & held


def fit_and_evaluate(scene: Scene, data: BabbleDataset) -> tuple[ResidualGP, dict[str, Any]]:
    """Fit the correction on the training designs; its error on the held-out ones (and the elastica's)."""
    from tentacle_core.physics.regime import regime_of

    field_tesla = data.field_tesla
    train, held = training_split(data)
    inputs, el_ok = elastica_inputs(scene, data.phi_rad, field_tesla)
    y_el = inputs.elastica_m
    y_fem = np.concatenate([data.dx_m, data.dy_m], axis=1)
    train &= el_ok
    t0 = time.perf_counter()
    gp = ResidualGP.fit(inputs.take(train), (y_fem - y_el)[train])
    fit_s = time.perf_counter() - t0
    k = scene.n_segments
    held &= el_ok
    mean, std = gp.predict(inputs.take(held))
    pred = y_el[held] + mean
    ref = y_fem[held]
    err = relative_errors(pred[:, :k], ref[:, :k])
    err_el = relative_errors(y_el[held][:, :k], ref[:, :k])
    # how often the truth lies within 2 predicted standard deviations (a check on the uncertainty)
    covered = float(np.mean(np.abs(pred[:, :k] - ref[:, :k]) <= 2.0 * std[:, :k])) if held.any() else math.nan
    by_regime: dict[str, float] = {}
    for p, e in zip(data.phi_rad[held], err):
        name = regime_of(scene, p, field_tesla)
        by_regime[name] = max(by_regime.get(name, 0.0), float(e))
    report = {
        "n_train": int(train.sum()),
        "n_held_out": int(held.sum()),
        "n_invalid_fem3d": int((~data.valid).sum()),
        "held_out_max_rel_error": float(np.max(err)) if err.size else None,
        "held_out_median_rel_error": float(np.median(err)) if err.size else None,
        "elastica_held_out_max_rel_error": float(np.max(err_el)) if err.size else None,
        "elastica_held_out_median_rel_error": float(np.median(err_el)) if err.size else None,
        "held_out_errors_by_regime": by_regime,
        "held_out_within_2_std": covered,
        "held_out_rel_errors": err.tolist(),
        "fit_time_s": fit_s,
        **cross_validation(scene, field_tesla, inputs.take(train | held), y_fem[train | held]),
        "metric": "max over designs of max_k |dx_k - fem3d_k| / max_k |fem3d_k|",
    }
    return gp, report


def cross_validation(
    scene: Scene, field_tesla: float, inputs: DesignInputs, fem3d_m: np.ndarray, folds: int = 8
) -> dict[str, Any]:
    """``folds``-fold cross-validation over every valid design (held-out ones included): a second,
    larger estimate of the worst case than the held-out set alone. Every fold is fitted afresh
    (hyperparameters included) without its designs."""
    from tentacle_core.physics.regime import regime_of

    n_segments = scene.n_segments
    phi_rad, elastica_m = inputs.phi_rad, inputs.elastica_m
    fold = np.arange(len(inputs)) % folds
    err = np.empty(len(inputs))
    for f in range(folds):
        test = fold == f
        gp = ResidualGP.fit(inputs.take(~test), (fem3d_m - elastica_m)[~test])
        mean, _ = gp.predict(inputs.take(test))
        err[test] = relative_errors((elastica_m[test] + mean)[:, :n_segments], fem3d_m[test][:, :n_segments])
    worst = int(np.argmax(err))
    by_regime: dict[str, float] = {}
    for p, e in zip(phi_rad, err):
        name = regime_of(scene, p, field_tesla)
        by_regime[name] = max(by_regime.get(name, 0.0), float(e))
    return {
        f"cv{folds}_errors_by_regime": by_regime,
        f"cv{folds}_max_rel_error": float(err[worst]),
        f"cv{folds}_median_rel_error": float(np.median(err)),
        f"cv{folds}_worst_design_deg": np.degrees(phi_rad[worst]).round(1).tolist(),
        f"cv{folds}_worst_design_largest_dx_m": float(np.max(np.abs(fem3d_m[worst, :n_segments]))),
        f"cv{folds}_n_designs": len(inputs),
    }


def write_fit(scene: Scene, dataset_file: Path) -> dict[str, Any]:
    """Fit on ``dataset_file`` and write the fit file (what the model loads)."""
    data = BabbleDataset.load(dataset_file)
    gp, report = fit_and_evaluate(scene, data)
    fit = {
        "format_version": FIT_FORMAT_VERSION,
        "dataset": dataset_file.name,
        "dataset_digest": _data_digest(data),
        "scene_fingerprint": data.header.get("scene_fingerprint"),
        "field_tesla": data.field_tesla,
        "target": f"{TARGET_MODEL} {TARGET_OPTIONS}",
        "length_scales": gp.length.tolist(),
        "length_scales_inputs": (
            [f"phi_{i + 1} (rad)" for i in range(scene.n_segments)]
            + [f"elastica {c}_{i + 1} (mm)" for c in ("dx", "dy") for i in range(scene.n_segments)]
            + [f"sensitivity {c}_{i + 1} (mm)" for c in ("dx", "dy") for i in range(scene.n_segments)]
        ),
        "nugget": gp.nugget.tolist(),
        "held_out": report,
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "refit": "python -m tentacle_core.physics.multifidelity_build fit",
    }
    path = fit_path(dataset_file)
    path.write_text(json.dumps(fit, indent=1) + "\n")
    return fit


# -- the forward model -----------------------------------------------------------------------------
@dataclass
class _Corrector:
    """A fitted correction and what it reports with every prediction."""

    gp: ResidualGP
    field_tesla: float
    held_out_max_rel_error: float | None
    source: str


class MultiFidelityModel:
    """``get_model("multifidelity")``: elastica + the learned fem3d correction, at the dataset's field."""

    name = "multifidelity"

    def __init__(self, directory: Path = DATASET_DIR) -> None:
        self.directory = Path(directory)
        self._loaded: dict[tuple[str, float], _Corrector | None] = {}

    def corrector(self, scene: Scene, field_tesla: float) -> _Corrector | None:
        """The correction for ``scene`` at |field| (cached), None where no dataset covers it.

        Raises:
            ModelDataError: a dataset exists but is unreadable, of another scene or field, or its fit
                file belongs to other data.
        """

        key = (scene.fingerprint(), round(abs(field_tesla), 9))
        if key not in self._loaded:
            path = dataset_path(scene, field_tesla, self.directory)
            if not path.is_file():
                self._loaded[key] = None
                return None
            try:
                data = BabbleDataset.load(path)
            except BabbleError as exc:
                raise ModelDataError(str(exc)) from exc
            if not data.matches(scene, abs(field_tesla), TARGET_MODEL):
                raise ModelDataError(
                    f"{path}: made for scene {data.header.get('scene_fingerprint')} at "
                    f"{data.header.get('field_tesla')} T; rebuild it ({data.header.get('rebuild')})"
                )
            fit = self._read_fit(path, data)
            train, _ = training_split(data)
            inputs, el_ok = elastica_inputs(scene, data.phi_rad, data.field_tesla)
            train &= el_ok
            residual = np.concatenate([data.dx_m, data.dy_m], axis=1) - inputs.elastica_m
            if fit is None:  # no fit file for these data: fit now (seconds), say so
                gp, report = fit_and_evaluate(scene, data)
                source = f"{path.name} (fitted at load: no matching {fit_path(path).name})"
            else:
                gp = ResidualGP(
                    inputs.take(train), residual[train], np.array(fit["length_scales"]), np.array(fit["nugget"])
                )
                report, source = fit["held_out"], f"{path.name} + {fit_path(path).name}"
            self._loaded[key] = _Corrector(gp, data.field_tesla, report.get("held_out_max_rel_error"), source)
        return self._loaded[key]

    @staticmethod
    def _read_fit(dataset_file: Path, data: BabbleDataset) -> dict[str, Any] | None:
        path = fit_path(dataset_file)
        if not path.is_file():
            return None
        try:
            fit = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise ModelDataError(f"{path}: unreadable ({exc}); refit: {fit_path.__module__} fit") from exc
        if fit.get("format_version") != FIT_FORMAT_VERSION or fit.get("dataset_digest") != _data_digest(data):
            return None
        return dict(fit)

    def correction(
        self, scene: Scene, phi_rad: np.ndarray, field_tesla: FieldLike, elastica_m: np.ndarray, theta_rad: np.ndarray
    ) -> tuple[np.ndarray | None, np.ndarray, dict[str, Any]]:
        """The predicted residual fem3d - elastica of (N, K) designs whose elastica outputs (dx | dy)
        are ``elastica_m`` (N, 2K) at the equilibria ``theta_rad`` (N, n): mean (None where no dataset
        covers this field) and standard deviation, both (N, 2K) in m, and what to report. A design
        without a stable elastica equilibrium gets NaN in both (its answer is the elastica's)."""
        from tentacle_core.physics.field import as_field

        vector = as_field(field_tesla)
        corrector = self.corrector(scene, vector.tesla) if vector.tesla != 0.0 else None
        covered = corrector is not None and math.isclose(abs(vector.tesla), corrector.field_tesla, rel_tol=1e-6)
        info: dict[str, Any] = {
            "corrected": bool(covered),
            "source": corrector.source if corrector else f"no {dataset_path(scene, vector.tesla, self.directory)}",
            "held_out_max_rel_error": corrector.held_out_max_rel_error if corrector else None,
            "dataset_field_tesla": corrector.field_tesla if corrector else None,
        }
        if not covered or corrector is None:
            return None, np.full((phi_rad.shape[0], 2 * scene.n_segments), np.nan), info
        # learned at +B along -y: another angle or sign is the same problem at the equivalent angles
        equivalent = vector.equivalent_phi(phi_rad) + (math.pi if vector.tesla < 0 else 0.0)
        sens = field_sensitivity(scene, phi_rad, vector, theta_rad)
        mean, std = corrector.gp.predict(DesignInputs(equivalent, elastica_m, np.nan_to_num(sens)))
        lost = ~np.all(np.isfinite(sens), axis=1)
        mean[lost], std[lost] = np.nan, np.nan
        return mean, std, info

    @staticmethod
    def _no_options(options: dict[str, Any]) -> None:
        from tentacle_core.physics.base import InputError

        if options:
            raise InputError(
                f"multifidelity takes no options (its correction is learned against the "
                f"default elastica), got {sorted(options)}"
            )

    def solve_batch(self, scene: Scene, phi_rad: Any, field_tesla: FieldLike, **options: Any) -> BatchResult:
        """Equilibria of N designs: the elastica's, corrected towards fem3d where a dataset covers the
        field (else the elastica's with status ``outside_validity``).

        Diagnostics: ``residual_std_m`` (N, 2K) the predicted standard deviation of (dx | dy),
        ``corrected`` (bool), ``source`` and the held-out error of the correction.

        Raises:
            InputError: malformed angles or field, or options (this model takes none).
        """
        from tentacle_core.physics import elastica
        from tentacle_core.physics.base import STATUS_OUTSIDE_VALIDITY

        t0 = time.perf_counter()
        self._no_options(options)
        batch = elastica.MODEL.solve_batch(scene, phi_rad, field_tesla)
        k = scene.n_segments
        mean, std, info = self.correction(
            scene,
            batch.phi_rad,
            field_tesla,
            np.concatenate([batch.dx_m, batch.dy_m], axis=1),
            batch.diagnostics["theta_rad"],
        )
        if mean is not None:
            lost = np.isnan(mean[:, 0]) & np.asarray(batch.valid, dtype=bool)
            mean = np.nan_to_num(mean)  # no stable equilibrium: the elastica's answer and status
            batch.dx_m = batch.dx_m + mean[:, :k]
            batch.dy_m = batch.dy_m + mean[:, k:]
            batch.status = np.where(lost, STATUS_OUTSIDE_VALIDITY, batch.status).astype(str)
        else:
            batch.status = np.where(batch.converged, STATUS_OUTSIDE_VALIDITY, batch.status).astype(str)
        batch.model = self.name
        batch.diagnostics = {**batch.diagnostics, **info, "residual_std_m": std}
        batch.solve_time_s = time.perf_counter() - t0
        return batch

    def solve(self, scene: Scene, phi_rad: Any, field_tesla: FieldLike, **options: Any) -> ForwardResult:
        """One design (see :meth:`solve_batch`); the centreline is the elastica's (only the points of
        interest are corrected), ``diagnostics["residual_std_m"]`` their uncertainty.

        Raises:
            InputError: malformed angles, field or options.
        """
        from tentacle_core.physics import elastica
        from tentacle_core.physics.base import STATUS_OUTSIDE_VALIDITY

        t0 = time.perf_counter()
        self._no_options(options)
        base = elastica.MODEL.solve(scene, phi_rad, field_tesla)
        k = scene.n_segments
        phi = np.asarray(phi_rad, dtype=float)[None, :]
        mean, std, info = self.correction(
            scene, phi, field_tesla, np.concatenate([base.dx_m, base.dy_m])[None, :], base.diagnostics["theta_rad"]
        )
        diagnostics = {key: value for key, value in base.diagnostics.items() if key != "theta_rad"}
        diagnostics.update(
            info,
            residual_std_m={"dx": std[0, :k].tolist(), "dy": std[0, k:].tolist()},
            centreline="elastica's (uncorrected); the points of interest are corrected",
        )
        if mean is not None and np.all(np.isfinite(mean)):
            dx, dy = base.dx_m + mean[0, :k], base.dy_m + mean[0, k:]
            status, message = base.status, base.message
        elif mean is not None:  # no stable elastica equilibrium to correct: its answer and status
            dx, dy = base.dx_m, base.dy_m
            status, message = base.status, f"{base.message} (uncorrected: no stable elastica equilibrium)"
        else:
            dx, dy = base.dx_m, base.dy_m
            status = STATUS_OUTSIDE_VALIDITY if base.converged else base.status
            at = info["dataset_field_tesla"]
            message = (
                f"no fem3d correction at this field ({info['source']}"
                + (f"; the dataset is at {at * 1e3:.3g} mT" if at else "")
                + "): the elastica's answer"
            )
        poi = base.poi_xy_m + np.stack([dx - base.dx_m, dy - base.dy_m], axis=1)
        return ForwardResult(
            model=self.name,
            s_m=base.s_m,
            centreline_m=base.centreline_m,
            poi_xy_m=poi,
            dx_m=dx,
            dy_m=dy,
            converged=base.converged,
            stable=base.stable,
            status=status,
            message=message,
            diagnostics=diagnostics,
            solve_time_s=time.perf_counter() - t0,
        )


MODEL = MultiFidelityModel()
