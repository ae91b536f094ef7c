"""What the calibrated model still misses on the lab's own trials, learned as a correction with its uncertainty.

No rclpy. After calibration the rod model (the elastica of the calibrated scene) still differs from
what the vision measured: the rig may do things the model has no parameter for, and each tentacle
made has its own random errors. This module learns the systematic part of that difference,

    measured(phi, B) = model(phi, B) + r(phi, B) + noise,   r = (dx_1..dx_K, dy_1..dy_K),

from every settled setpoint of the recorded trials, as a Gaussian process over the design's
magnetisation angles and the field: the kernel is exp(-1/2 (sum_k 4 sin^2(dphi_k / 2) / l_phi^2 +
(dB / l_B)^2)) (periodic in each angle: the same correction at phi and phi + 2 pi), one signal variance
per output (its mean square), a nugget for what does not repeat from tentacle to tentacle (their
own random errors, camera noise), the three hyperparameters fitted by the summed marginal likelihood.
The predictive standard deviation is the correction's uncertainty.

It is scored only on trials it was not fitted on (leave one trial out: :attr:`ResidualCorrection.held_out`
says how much of the residual of each unseen trial it removes, and how often the truth lay within
two standard deviations). A request away from the data (a field outside the recorded ones, or a
design so unlike every recorded one that the uncertainty is most of the prior's) is flagged
``extrapolated`` with the reason; there the correction falls back towards zero by construction.

:func:`learn_correction` fits it from :class:`~tentacle_core.analysis.calibrate.CalibrationData` and a
calibrated scene; :meth:`ResidualCorrection.write` and :func:`read_correction` keep it in a JSON file
(``tentacle calibrate --correction-out``), which the design node reads (``correction_file``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import minimize

from tentacle_core.analysis.calibrate import CalibrationData, TentacleRecord
from tentacle_core.physics import get_model
from tentacle_core.scene import Scene

FORMAT_VERSION = 1
#: a field this far outside the recorded ones is an extrapolation (T)
FIELD_MARGIN_TESLA = 5e-4
#: ... and so is a design whose predictive std is above this fraction of the prior's (for any output)
EXTRAPOLATION_STD_FRACTION = 0.8
#: bounds of the hyperparameters: angle length scale (rad), field length scale (T), noise / signal std
LENGTH_PHI_BOUNDS_RAD = (0.05, 20.0)
LENGTH_FIELD_BOUNDS_TESLA = (5e-4, 0.1)
NOISE_FRACTION_BOUNDS = (1e-3, 3.0)

#: the design node applies a correction only when it removes more than this share of the miss on held-out trials
MIN_HELD_OUT_CLOSED_FRACTION = 0.0

R = TypeVar("R")


class CorrectionError(ValueError):
    """A correction cannot be learned or read (no data, a mismatched scene, a corrupt file)."""


@dataclass
class CorrectionPrediction:
    """The learned correction at some requests: mean and std (M, 2K) in m, extrapolation per request."""

    mean_m: np.ndarray
    std_m: np.ndarray
    extrapolated: np.ndarray
    reasons: list[str]


def _kernel_terms(phi_a: np.ndarray, phi_b: np.ndarray) -> np.ndarray:
    """(A, B, K) 4 sin^2(dphi / 2): the squared chord between angles (periodic)."""
    return 4.0 * np.sin(0.5 * (phi_a[:, None, :] - phi_b[None, :, :])) ** 2


def _kernel(
    phi_a: np.ndarray, b_a: np.ndarray, phi_b: np.ndarray, b_b: np.ndarray, l_phi: float, l_b: float
) -> np.ndarray:
    """The unit-variance kernel matrix (A, B)."""
    chord = _kernel_terms(phi_a, phi_b).sum(axis=2) / l_phi**2
    return np.exp(-0.5 * (chord + ((b_a[:, None] - b_b[None, :]) / l_b) ** 2))


@dataclass
class _GP:
    """A fitted GP: standardised outputs, shared hyperparameters."""

    phi_rad: np.ndarray  # (n, K)
    field_tesla: np.ndarray  # (n,)
    scale_m: np.ndarray  # (2K,) each output's RMS (the prior's std)
    l_phi: float
    l_b: float
    noise: float  # nugget std / signal std
    alpha: np.ndarray  # (n, 2K)
    chol: tuple[np.ndarray, bool]

    def predict(self, phi: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and std (M, 2K) of the correction (without the nugget: the systematic part)."""
        ks = _kernel(phi, b, self.phi_rad, self.field_tesla, self.l_phi, self.l_b)
        mean = ks @ self.alpha
        v = cho_solve(self.chol, ks.T)
        var = np.clip(1.0 - np.einsum("ij,ji->i", ks, v), 0.0, None)
        return mean * self.scale_m, np.sqrt(var)[:, None] * self.scale_m


def _negative_log_likelihood(log_h: np.ndarray, phi: np.ndarray, b: np.ndarray, y: np.ndarray) -> float:
    """Summed negative log marginal likelihood of the standardised outputs (n, P)."""
    l_phi, l_b, noise = np.exp(log_h)
    k = _kernel(phi, b, phi, b, l_phi, l_b) + (noise**2 + 1e-8) * np.eye(b.size)
    try:
        chol = cho_factor(k, lower=True)
    except np.linalg.LinAlgError:
        return 1e12
    alpha = cho_solve(chol, y)
    log_det = 2.0 * np.log(np.diag(chol[0])).sum()
    return float(0.5 * (y * alpha).sum() + 0.5 * y.shape[1] * log_det)


def _fit_gp(
    phi: np.ndarray, b: np.ndarray, residual_m: np.ndarray, hyperparameters: dict[str, float] | None = None
) -> _GP:
    """Hyperparameters by the marginal likelihood (L-BFGS-B in log space, a few starts), or as given."""
    scale = np.sqrt(np.mean(residual_m**2, axis=0))
    scale = np.where(scale > 0, scale, 1e-9)
    y = residual_m / scale
    if hyperparameters is not None:
        l_phi, l_b = hyperparameters["length_phi_rad"], hyperparameters["length_field_tesla"]
        noise = hyperparameters["noise_fraction"]
        k = _kernel(phi, b, phi, b, l_phi, l_b) + (noise**2 + 1e-8) * np.eye(b.size)
        chol = cho_factor(k, lower=True)
        return _GP(phi, b, scale, l_phi, l_b, noise, cho_solve(chol, y), chol)
    bounds = [np.log(LENGTH_PHI_BOUNDS_RAD), np.log(LENGTH_FIELD_BOUNDS_TESLA), np.log(NOISE_FRACTION_BOUNDS)]
    best: tuple[float, np.ndarray] | None = None
    for start in ((1.0, 0.005, 0.3), (3.0, 0.02, 0.1), (0.5, 0.003, 1.0)):
        opt = minimize(
            _negative_log_likelihood,
            np.log(start),
            args=(phi, b, y),
            method="L-BFGS-B",
            bounds=[tuple(v) for v in bounds],
        )
        if best is None or opt.fun < best[0]:
            best = (float(opt.fun), opt.x)
    assert best is not None
    l_phi, l_b, noise = (float(v) for v in np.exp(best[1]))
    k = _kernel(phi, b, phi, b, l_phi, l_b) + (noise**2 + 1e-8) * np.eye(b.size)
    chol = cho_factor(k, lower=True)
    return _GP(phi, b, scale, l_phi, l_b, noise, cho_solve(chol, y), chol)


@dataclass
class ResidualCorrection:
    """The learned residual of a calibrated scene's model on recorded trials (see the module docstring).

    Attributes:
        scene_fingerprint: the calibrated scene it corrects (a correction answers only there).
        phi_rad, field_tesla, residual_m, labels: the training data, one row per settled setpoint.
        held_out: the leave-one-trial-out score (``gap_rms_m``, ``remaining_rms_m``, ``closed_fraction``,
            ``coverage_2sigma``, ``per_trial``), or ``{"scored": False, "reason": ...}`` with one trial.
    """

    scene_name: str
    scene_fingerprint: str
    phi_rad: np.ndarray
    field_tesla: np.ndarray
    residual_m: np.ndarray
    labels: list[str]
    held_out: dict[str, Any] = field(default_factory=dict)
    #: the GP's hyperparameters when known (a file read back); None: fitted by the marginal likelihood
    given_hyperparameters: dict[str, float] | None = None
    _gp: _GP | None = None

    def __post_init__(self) -> None:
        if self._gp is None:
            self._gp = _fit_gp(self.phi_rad, self.field_tesla, self.residual_m, self.given_hyperparameters)

    @property
    def n_segments(self) -> int:
        return int(self.phi_rad.shape[1])

    def earns_its_use(self) -> tuple[bool, str]:
        """Whether held-out trials show it helps (the design node applies it only then), and why (not)."""
        held = self.held_out
        if not held.get("scored"):
            return False, f"not scored on held-out trials ({held.get('reason', 'no score')})"
        closed = float(held.get("closed_fraction", math.nan))
        if not closed > MIN_HELD_OUT_CLOSED_FRACTION:
            return False, f"on held-out trials it removes {100 * closed:.0f} % of the miss (it does not help)"
        return True, f"on held-out trials it removes {100 * closed:.0f} % of the miss"

    @property
    def hyperparameters(self) -> dict[str, float]:
        gp = self._gp
        assert gp is not None
        return {"length_phi_rad": gp.l_phi, "length_field_tesla": gp.l_b, "noise_fraction": gp.noise}

    def predict(self, phi_rad: Any, field_tesla: Any) -> CorrectionPrediction:
        """The correction (to add to the calibrated model's dx, dy) at designs (M, K) and fields (M,) or one.

        Raises:
            CorrectionError: angles of the wrong shape, or non-finite input.
        """
        phi = np.atleast_2d(np.asarray(phi_rad, dtype=float))
        b = np.atleast_1d(np.asarray(field_tesla, dtype=float))
        if phi.shape[0] == 1 and b.size > 1:  # one design at several fields
            phi = np.repeat(phi, b.size, axis=0)
        if b.size == 1:
            b = np.repeat(b, phi.shape[0])
        if (
            phi.ndim != 2
            or phi.shape[1] != self.n_segments
            or b.shape != (phi.shape[0],)
            or not (np.all(np.isfinite(phi)) and np.all(np.isfinite(b)))
        ):
            raise CorrectionError(
                f"the correction takes finite angles of shape (M, {self.n_segments}) and finite fields, got {phi.shape}"
            )
        gp = self._gp
        assert gp is not None
        mean, std = gp.predict(phi, b)
        lo, hi = float(self.field_tesla.min()), float(self.field_tesla.max())
        extrapolated = np.zeros(phi.shape[0], dtype=bool)
        reasons = []
        for i in range(phi.shape[0]):
            why = []
            if not lo - FIELD_MARGIN_TESLA <= b[i] <= hi + FIELD_MARGIN_TESLA:
                why.append(f"field {b[i] * 1e3:+.2f} mT outside the recorded {lo * 1e3:+.2f}..{hi * 1e3:+.2f} mT")
            fraction = float(np.max(std[i] / gp.scale_m))
            if fraction > EXTRAPOLATION_STD_FRACTION:
                why.append(f"design unlike every recorded one (uncertainty {100 * fraction:.0f} % of the prior's)")
            extrapolated[i] = bool(why)
            reasons.append("; ".join(why))
        return CorrectionPrediction(mean, std, extrapolated, reasons)

    def to_json(self) -> dict[str, Any]:
        return {
            "format_version": FORMAT_VERSION,
            "scene_name": self.scene_name,
            "scene_fingerprint": self.scene_fingerprint,
            "phi_rad": self.phi_rad.tolist(),
            "field_tesla": self.field_tesla.tolist(),
            "residual_m": self.residual_m.tolist(),
            "labels": self.labels,
            "held_out": self.held_out,
            "hyperparameters": self.hyperparameters,
        }

    def write(self, path: str | Path) -> Path:
        """Write the correction as JSON (its data and hyperparameters); returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_json(), indent=1))
        return path


def read_correction(path: str | Path, scene: Scene | None = None) -> ResidualCorrection:
    """Read a correction file; with ``scene``, refuse one learned for another scene.

    Raises:
        CorrectionError: unreadable, malformed, or of another scene.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
        if data.get("format_version") != FORMAT_VERSION:
            raise CorrectionError(f"{path}: format_version {data.get('format_version')!r}, expected {FORMAT_VERSION}")
        phi = np.asarray(data["phi_rad"], dtype=float)
        fields = np.asarray(data["field_tesla"], dtype=float)
        residual = np.asarray(data["residual_m"], dtype=float)
        hyper = {
            k: float(data["hyperparameters"][k]) for k in ("length_phi_rad", "length_field_tesla", "noise_fraction")
        }
    except (OSError, ValueError, KeyError, TypeError) as exc:
        if isinstance(exc, CorrectionError):
            raise
        raise CorrectionError(f"{path}: not a readable correction file ({exc}); rerun `tentacle calibrate`") from exc
    n = fields.size
    if phi.ndim != 2 or phi.shape[0] != n or residual.shape != (n, 2 * phi.shape[1]) or n < 2:
        raise CorrectionError(f"{path}: inconsistent shapes {phi.shape}, {fields.shape}, {residual.shape}")
    if scene is not None and data["scene_fingerprint"] != scene.fingerprint():
        raise CorrectionError(
            f"{path}: learned for scene '{data['scene_name']}' ({data['scene_fingerprint']}), not for "
            f"'{scene.name}' ({scene.fingerprint()}): learn it again with that scene"
        )
    return ResidualCorrection(
        str(data["scene_name"]),
        str(data["scene_fingerprint"]),
        phi,
        fields,
        residual,
        [str(v) for v in data["labels"]],
        dict(data.get("held_out", {})),
        hyper,
    )


# -- learning ------------------------------------------------------------------------------------
def model_residuals(data: CalibrationData, scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
    """(phi (n, K), field (n,), measured - model (n, 2K), trial label per row) over every settled setpoint.

    The model is the elastica of ``scene`` at each design as designed (a tentacle's own angle errors
    do not carry over to the next one made, so they stay in the residual as noise). Setpoints the
    model cannot solve are left out.
    """
    model = get_model("elastica")
    phis, fields, residuals, labels = [], [], [], []
    for rec in data.tentacles:
        for i, b in enumerate(rec.fields_tesla):
            r = model.solve(scene, rec.phi_rad, float(b))
            if not r.valid:
                continue
            phis.append(rec.phi_rad)
            fields.append(float(b))
            residuals.append(np.concatenate([rec.dx_m[i] - r.dx_m, rec.dy_m[i] - r.dy_m]))
            labels.append(rec.label)
    if not residuals:
        raise CorrectionError("no setpoint the calibrated model can solve: nothing to learn")
    return np.array(phis), np.array(fields), np.array(residuals), labels


def _held_out_score(phi: np.ndarray, b: np.ndarray, residual: np.ndarray, labels: list[str]) -> dict[str, Any]:
    """Leave one trial out: fit on the others, predict it; how much of its residual is removed."""
    trials = list(dict.fromkeys(labels))
    if len(trials) < 2:
        return {"scored": False, "reason": "one trial: nothing to hold out (record two or more)"}
    lab = np.array(labels)
    before, after, inside, total = [], [], 0, 0
    per_trial = {}
    for t in trials:
        test = lab == t
        gp = _fit_gp(phi[~test], b[~test], residual[~test])
        mean, std = gp.predict(phi[test], b[test])
        miss = residual[test] - mean
        before.append(residual[test])
        after.append(miss)
        inside += int((np.abs(miss) <= 2.0 * np.hypot(std, gp.noise * gp.scale_m)).sum())
        total += miss.size
        per_trial[t] = {
            "gap_rms_m": float(np.sqrt(np.mean(residual[test] ** 2))),
            "remaining_rms_m": float(np.sqrt(np.mean(miss**2))),
        }
    gap = float(np.sqrt(np.mean(np.concatenate(before) ** 2)))
    remaining = float(np.sqrt(np.mean(np.concatenate(after) ** 2)))
    return {
        "scored": True,
        "gap_rms_m": gap,
        "remaining_rms_m": remaining,
        "closed_fraction": 1.0 - remaining / gap if gap > 0 else 0.0,
        "coverage_2sigma": inside / total,
        "per_trial": per_trial,
    }


def learn_correction(data: CalibrationData, scene: Scene) -> ResidualCorrection:
    """The correction of ``scene`` (the calibrated one) learned from ``data``, scored by trial.

    Raises:
        CorrectionError: fewer than two setpoints the model can solve.
    """
    phi, b, residual, labels = model_residuals(data, scene)
    if b.size < 2:
        raise CorrectionError(f"{b.size} setpoint: too few to learn a correction (record a trial with --identify)")
    return ResidualCorrection(
        scene.name, scene.fingerprint(), phi, b, residual, labels, _held_out_score(phi, b, residual, labels)
    )


# -- designing with it ---------------------------------------------------------------------------
def design_with_correction(
    design: Callable[[list[float]], R],
    phi_of: Callable[[R], np.ndarray],
    desired_dx_m: list[float],
    field_tesla: float,
    correction: ResidualCorrection,
    iterations: int = 2,
) -> tuple[R, str]:
    """Design so that model + correction meets the request: the model is asked for the request less the
    correction at the last design (a fixed point; the correction varies slowly with the design).

    Args:
        design: the design model's design function (desired dx -> result).
        phi_of: the result's angles.
        desired_dx_m: what the lab wants measured.
        iterations: redesigns after the first.

    Returns:
        The last result and a note (the correction applied, with its std; or why not: it does not help
        on held-out trials, or it would extrapolate, in which case the design is the model's alone or
        the last corrected one inside the recorded designs).
    """
    desired = np.asarray(desired_dx_m, dtype=float)
    k = desired.size
    result = design(list(desired))
    useful, why = correction.earns_its_use()
    if not useful:
        return result, f"learned correction: not applied, {why}"
    pred = correction.predict(phi_of(result), field_tesla)
    if pred.extrapolated[0]:
        return result, f"learned correction: not applied, it would extrapolate ({pred.reasons[0]})"
    note = "learned correction: not applied"
    for _ in range(iterations):
        shift = pred.mean_m[0, :k]
        candidate = design(list(desired - shift))
        after = correction.predict(phi_of(candidate), field_tesla)
        if after.extrapolated[0]:  # the corrected design left the data: keep the last one inside it
            note += f"; a further step left the recorded designs ({after.reasons[0]}): kept the last design"
            break
        result, pred = candidate, after
        note = (
            "learned correction applied: dx "
            + ", ".join(f"{1e3 * m:+.3f} +- {1e3 * s:.3f}" for m, s in zip(shift, pred.std_m[0, :k]))
            + " mm"
        )
    return result, note


def correction_summary(correction: ResidualCorrection) -> dict[str, Any]:
    """The figures a report shows: data size, hyperparameters, the held-out score."""
    rms = float(np.sqrt(np.mean(correction.residual_m**2)))
    return {
        "n_setpoints": int(correction.field_tesla.size),
        "n_trials": len(dict.fromkeys(correction.labels)),
        "residual_rms_m": rms if math.isfinite(rms) else None,
        "hyperparameters": correction.hyperparameters,
        "held_out": correction.held_out,
    }


def gap_report(
    record: TentacleRecord, nominal: Scene, calibrated: Scene | None, correction: ResidualCorrection | None
) -> dict[str, Any]:
    """How much of one trial's gap (measured - nominal model, RMS over its setpoints) the calibrated
    parameters closed and how much the learned correction closed on top, with ``calibrated`` and
    ``correction`` learned *without* this trial (a held-out trial: a campaign passes the previous round's)."""
    model = get_model("elastica")

    def rms_miss(scene: Scene, with_correction: bool) -> float:
        misses = []
        for i, b in enumerate(record.fields_tesla):
            r = model.solve(scene, record.phi_rad, float(b))
            if not r.valid:
                return math.nan
            miss = np.concatenate([record.dx_m[i] - r.dx_m, record.dy_m[i] - r.dy_m])
            if with_correction and correction is not None:
                miss = miss - correction.predict(record.phi_rad, float(b)).mean_m[0]
            misses.append(miss)
        return float(np.sqrt(np.mean(np.square(misses))))

    nominal_rms = rms_miss(nominal, False)
    out: dict[str, Any] = {"nominal_rms_m": nominal_rms, "calibrated_rms_m": None, "corrected_rms_m": None}
    if calibrated is not None:
        out["calibrated_rms_m"] = rms_miss(calibrated, False)
        out["closed_by_parameters"] = 1.0 - out["calibrated_rms_m"] / nominal_rms
        if correction is not None:
            out["corrected_rms_m"] = rms_miss(calibrated, True)
            out["closed_by_correction"] = (out["calibrated_rms_m"] - out["corrected_rms_m"]) / nominal_rms
            prediction = correction.predict(record.phi_rad, record.fields_tesla)
            out["correction_extrapolated"] = bool(prediction.extrapolated.any())
    return out
