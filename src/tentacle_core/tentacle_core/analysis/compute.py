"""Analysis of trial bags: measured deflections per setpoint, MAPE (raw and normalised), Table I.

No rclpy. Everything is computed from message contents only (header stamps, event order, numbers),
never from receive times, so a replayed and re-recorded bag gives the same report to the last digit.

A trial's measurement at a setpoint is the per-segment median of the valid ``/vision/deflections``
whose header stamp lies in ``[settled, next setpoint/end/error)``. The paper's errors (docs/analysis.md):

* raw MAPE = sum|d - r| / sum|r| over segments and scenarios;
* normalised MAPE: the same after scaling each measured scenario by sum|r| / sum|d|.

A multi-shape trial (one design through several (shape, field) pairs, metadata ``shapes``) gives one
:class:`ShapeResult` per pair: the window of setpoint j is shape j's measurement, and its MAPE is
reported per shape; in the totals across trials each shape counts as a scenario.

Everything a report shows is computed here; :mod:`tentacle_core.analysis.report` only lays it out and
draws it (``tentacle analyze BAG... [-o DIR]`` does both).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tentacle_core.bags import read_messages
from tentacle_core.values import float_list, json_safe

TOPIC_EVENTS = "/trial/events"
TOPIC_DESIGN = "/trial/design"
TOPIC_DEFLECTIONS = "/vision/deflections"
TOPIC_GROUND_TRUTH = "/sim_camera/ground_truth"
TOPIC_SHAPE = "/sim_camera/shape"
ANALYSIS_TOPICS = (TOPIC_EVENTS, TOPIC_DESIGN, TOPIC_DEFLECTIONS, TOPIC_GROUND_TRUTH, TOPIC_SHAPE)
#: events that end a measurement window
WINDOW_END_EVENTS = ("setpoint", "end", "error")
#: scenario names of single-segment calibration trials (Fig. 8)
SINGLE_SCENARIOS = ("single-ramp", "single")
#: models drawn against the single-segment measurements, cheapest first
FIG8_MODELS = ("linear", "elastica")


class AnalysisError(ValueError):
    """A bag cannot be analysed (not a trial bag, no events); the message says what is missing."""


def stamp_ns(msg: Any) -> int:
    """A message's header stamp in nanoseconds."""
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


#: deflections of several scenarios, one row (sequence or array) per scenario
Scenarios = Sequence[Sequence[float]] | Sequence[np.ndarray] | np.ndarray


# -- the error measures -------------------------------------------------------------------------
def mape_raw(measured: Scenarios, requested: Scenarios) -> float:
    """sum|d - r| / sum|r| over all segments of all scenarios (a fraction, not %).

    Raises:
        AnalysisError: shapes differ, or every requested value is zero.
    """
    d = [np.asarray(x, dtype=float) for x in measured]
    r = [np.asarray(x, dtype=float) for x in requested]
    if len(d) != len(r) or any(a.shape != b.shape for a, b in zip(d, r)):
        raise AnalysisError("measured and requested deflections must have the same shape per scenario")
    den = math.fsum(float(np.sum(np.abs(b))) for b in r)
    if den == 0.0:
        raise AnalysisError("MAPE is undefined: every requested deflection is zero")
    return math.fsum(float(np.sum(np.abs(a - b))) for a, b in zip(d, r)) / den


def normalise_scenario(measured: Sequence[float] | np.ndarray, requested: Sequence[float] | np.ndarray) -> np.ndarray:
    """The measured scenario scaled by sum|r| / sum|d| (the paper's shape normalisation)."""
    d, r = np.asarray(measured, dtype=float), np.asarray(requested, dtype=float)
    total = float(np.sum(np.abs(d)))
    return d if total == 0.0 else d * (float(np.sum(np.abs(r))) / total)


def mape_normalised(measured: Scenarios, requested: Scenarios) -> float:
    """MAPE after scaling each measured scenario by sum|r| / sum|d|."""
    return mape_raw([normalise_scenario(d, r) for d, r in zip(measured, requested)], requested)


# -- per-trial extraction -----------------------------------------------------------------------
@dataclass
class SetpointWindow:
    """The measurement at one setpoint (medians over the settled window)."""

    index: int
    field_tesla: float
    start_ns: int
    end_ns: int | None  # None: the bag ends inside the window
    n_valid: int
    n_invalid: int
    dx_m: list[float] | None
    dy_m: list[float] | None
    y_m: list[float] | None
    tip_dx_m: float | None
    ground_truth_dx_m: list[float] | None = None


@dataclass
class ShapeResult:
    """One (shape, field) pair of a multi-shape trial: requested, verified and measured, and the errors."""

    index: int
    field_tesla: float
    field_angle_rad: float
    requested_dx_m: list[float]
    numerical_dx_m: list[float] | None
    measured_dx_m: list[float] | None
    mape_raw: float | None
    mape_normalised: float | None
    numerical_mape: float | None


def shape_results(metadata: dict[str, Any], design: Any, windows: Sequence[SetpointWindow]) -> list[ShapeResult]:
    """Per-shape results of a multi-shape trial (empty for any other trial).

    Shape j is measured in the last settled window of setpoint j; its verified deflections come
    from the design message's ``verified_dx_per_shape``.
    """
    specs = metadata.get("shapes") or []
    flat = list(getattr(design, "verified_dx_per_shape", [])) if design is not None else []
    out = []
    for j, spec in enumerate(specs):
        requested = float_list(spec.get("requested_dx_m", []))
        k = len(requested)
        numerical = float_list(flat[j * k : (j + 1) * k]) if k and len(flat) >= (j + 1) * k else None
        measured = next((w.dx_m for w in reversed(windows) if w.index == j and w.dx_m is not None), None)

        def error(d: list[float] | None, normalised: bool = False, r: list[float] = requested) -> float | None:
            if d is None or len(d) != len(r) or not any(r):
                return None
            return (mape_normalised if normalised else mape_raw)([d], [r])

        out.append(
            ShapeResult(
                index=j,
                field_tesla=float(spec.get("field_tesla", 0.0)),
                field_angle_rad=float(spec.get("field_angle_rad", 0.0)),
                requested_dx_m=requested,
                numerical_dx_m=numerical,
                measured_dx_m=measured,
                mape_raw=error(measured),
                mape_normalised=error(measured, True),
                numerical_mape=error(numerical),
            )
        )
    return out


@dataclass
class TrialAnalysis:
    """One trial bag, analysed."""

    path: str
    trial_id: str
    scenario: str
    complete: bool
    field_tesla: float | None
    phi_rad: list[float] | None
    requested_dx_m: list[float] | None
    numerical_dx_m: list[float] | None
    predicted_dx_m: list[float] | None
    verified_by: str
    measured_dx_m: list[float] | None
    measured_y_m: list[float] | None
    setpoints: list[SetpointWindow]
    mape_raw: float | None
    mape_normalised: float | None
    numerical_mape: float | None
    shape_xy_m: list[list[float]] | None = None  # ground-truth centreline at the design field
    metadata: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    shapes: list[ShapeResult] = field(default_factory=list)  # a multi-shape trial's pairs, in order

    @property
    def is_single(self) -> bool:
        """A single-segment calibration trial (Fig. 8), not a shape scenario."""
        return self.scenario in SINGLE_SCENARIOS

    @property
    def bag_damage(self) -> str:
        """What the shared bag reader recovered and lost from a damaged bag ("" for a whole one)."""
        return "" if self.complete else (self.warnings[0] if self.warnings else "the bag is damaged")


def _median(rows: Sequence[Sequence[float]]) -> list[float] | None:
    if not rows or any(len(r) != len(rows[0]) for r in rows) or not len(rows[0]):
        return None
    return float_list(np.median(np.asarray(rows, dtype=float), axis=0))


def _windows(events: list[Any], deflections: list[Any], truths: list[Any]) -> list[SetpointWindow]:
    windows = []
    for i, ev in enumerate(events):
        if ev.event != "settled":
            continue
        start = stamp_ns(ev)
        end = next((stamp_ns(e) for e in events[i + 1 :] if e.event in WINDOW_END_EVENTS), None)

        def inside(m: Any, start: int = start, end: int | None = end) -> bool:
            return start <= stamp_ns(m) and (end is None or stamp_ns(m) < end)

        frames = [m for m in deflections if inside(m)]
        good = [m for m in frames if m.valid]
        tips = [float(m.tip_dx) for m in good if math.isfinite(float(m.tip_dx))]
        gt = [list(m.dx) for m in truths if inside(m) and m.valid]
        windows.append(
            SetpointWindow(
                index=int(ev.setpoint_index),
                field_tesla=float(ev.field_tesla),
                start_ns=start,
                end_ns=end,
                n_valid=len(good),
                n_invalid=len(frames) - len(good),
                dx_m=_median([list(m.dx) for m in good]),
                dy_m=_median([list(m.dy) for m in good]),
                y_m=_median([list(m.y) for m in good]),
                tip_dx_m=float(np.median(tips)) if tips else None,
                ground_truth_dx_m=_median(gt),
            )
        )
    return windows


def _same_field(read_back_tesla: float, setpoint_tesla: float) -> bool:
    """Whether a settled read-back belongs to a setpoint: the read-back jitters by a few uT (the coil
    driver's measurement); a trial's design field and identification levels lie at least 1 mT apart."""
    return abs(read_back_tesla - setpoint_tesla) <= 2e-5 + 1e-2 * abs(setpoint_tesla)


@dataclass
class _TrialTopics:
    """A trial bag's analysis topics, decoded, each in header-stamp order (ties: publication order)."""

    events: list[Any]
    deflections: list[Any]
    truths: list[Any]
    designs: list[Any]
    shapes: list[Any]
    complete: bool
    warnings: list[str]


def _read_trial_topics(path: str | Path) -> _TrialTopics:
    """Read and decode the analysis topics (a truncated bag reads up to its damage, with a warning).

    Raises:
        AnalysisError: no trial events in the bag.
    """
    contents = read_messages(path, topics=ANALYSIS_TOPICS, tolerant=True)
    decoded: dict[str, list[Any]] = {t: [] for t in ANALYSIS_TOPICS}
    for m in contents.messages:
        decoded[m.topic].append(m.decode())
    by_stamp = {t: sorted(msgs, key=stamp_ns) for t, msgs in decoded.items()}  # a stable sort
    if not by_stamp[TOPIC_EVENTS]:
        raise AnalysisError(f"{path}: no {TOPIC_EVENTS} messages: is this a trial bag?")
    return _TrialTopics(
        events=by_stamp[TOPIC_EVENTS],
        deflections=by_stamp[TOPIC_DEFLECTIONS],
        truths=by_stamp[TOPIC_GROUND_TRUTH],
        designs=by_stamp[TOPIC_DESIGN],
        shapes=by_stamp[TOPIC_SHAPE],
        complete=contents.complete,
        warnings=[contents.warning] if contents.warning else [],
    )


def _trial_metadata(events: list[Any], warnings: list[str]) -> tuple[Any, dict[str, Any]]:
    """The 'start' event (None if missing) and its JSON metadata; notes a missing end and error events."""
    start = next((e for e in events if e.event == "start"), None)
    metadata: dict[str, Any] = {}
    if start is None:
        warnings.append("no 'start' event: trial metadata unknown")
    else:
        try:
            metadata = json.loads(start.detail_json or "{}")
        except json.JSONDecodeError as exc:
            warnings.append(f"the 'start' event's detail_json is not JSON ({exc.msg})")
    if not any(e.event == "end" for e in events):
        warnings.append("no 'end' event: the trial was interrupted; the analysis is partial")
    warnings.extend(f"trial error event: {e.detail_json}" for e in events if e.event == "error")
    return start, metadata


def _design_request(
    metadata: dict[str, Any], design: Any
) -> tuple[list[float] | None, float | None, list[float] | None]:
    """The requested dx (m), design field (T) and design angles (rad): the start event's metadata
    first, the recorded design message where the metadata lacks them."""
    requested = metadata.get("requested_dx_m")
    if requested is None and design is not None and len(design.desired_dx):
        requested = list(design.desired_dx)
    field_tesla = metadata.get("field_tesla", design.field_tesla if design is not None else None)
    phi = metadata.get("phi_rad", list(design.phi) if design is not None else None)
    return (
        float_list(requested) if requested is not None else None,
        float(field_tesla) if field_tesla is not None else None,
        float_list(phi) if phi is not None else None,
    )


def _design_field_window(
    setpoints: list[SetpointWindow], multishape: bool, field_tesla: float | None
) -> SetpointWindow | None:
    """The last settled window measured at the design field (a multi-shape trial: shape 1's, by index,
    since its field may have an angle)."""
    chosen = [w for w in setpoints if w.dx_m is not None]
    if multishape:
        chosen = [w for w in chosen if w.index == 0]
    elif field_tesla is not None:
        chosen = [w for w in chosen if _same_field(w.field_tesla, field_tesla)]
    return chosen[-1] if chosen else None


def _plant_centreline_at(shapes: list[Any], field_tesla: float | None) -> list[list[float]] | None:
    """The plant's last valid centreline [x, y] (m) at the design field (simulation only)."""
    if field_tesla is None:
        return None
    at_field = [s for s in shapes if s.valid and _same_field(float(s.field_tesla), field_tesla)]
    return [float_list(at_field[-1].x), float_list(at_field[-1].y)] if at_field else None


def _scenario_mape(d: list[float] | None, requested: list[float] | None, normalised: bool = False) -> float | None:
    """One scenario's MAPE against the request (None where either is missing or the request is zero)."""
    if d is None or requested is None or len(d) != len(requested) or not any(requested):
        return None
    return (mape_normalised if normalised else mape_raw)([d], [requested])


def _window_warnings(
    scenario: str,
    design_window: SetpointWindow | None,
    setpoints: list[SetpointWindow],
    pairs: list[ShapeResult],
) -> list[str]:
    """What the measurement lacks: the design field, a setpoint's frames, a shape's window."""
    out = []
    if design_window is None and scenario not in SINGLE_SCENARIOS:
        out.append("no valid vision measurement at the design field")
    out += [
        f"setpoint {w.index} ({w.field_tesla * 1e3:.3g} mT): no valid frame in its window"
        for w in setpoints
        if w.n_valid == 0
    ]
    out += [f"shape {p.index + 1}: no valid vision measurement at its field" for p in pairs if p.measured_dx_m is None]
    return out


def analyze_bag(path: str | Path) -> TrialAnalysis:
    """Analyse one trial bag (a truncated bag gives a partial analysis with warnings).

    The steps: read the topics, take the trial's metadata and request, cut the deflections into
    settled windows, pick the design field's window, and compare it with the request.

    Raises:
        AnalysisError: the bag holds no trial events.
        BagError: the bag is unreadable.
    """
    topics = _read_trial_topics(path)
    warnings = topics.warnings
    start, metadata = _trial_metadata(topics.events, warnings)
    scenario = (start.scenario if start is not None else "") or str(metadata.get("scenario", ""))
    trial_id = (start.trial_id if start is not None else "") or topics.events[0].trial_id
    design = topics.designs[-1] if topics.designs else None
    requested, field_tesla, phi = _design_request(metadata, design)

    setpoints = _windows(topics.events, topics.deflections, topics.truths)
    pairs = shape_results(metadata, design, setpoints)
    window = _design_field_window(setpoints, bool(pairs), field_tesla)
    measured = window.dx_m if window is not None else None
    warnings += _window_warnings(scenario, window, setpoints, pairs)

    numerical = float_list(design.verified_dx) if design is not None and len(design.verified_dx) else None
    return TrialAnalysis(
        path=str(path),
        trial_id=trial_id,
        scenario=scenario,
        complete=topics.complete,
        field_tesla=field_tesla,
        phi_rad=phi,
        requested_dx_m=requested,
        numerical_dx_m=numerical,
        predicted_dx_m=float_list(design.predicted_dx) if design is not None else None,
        verified_by=design.verified_by if design is not None else "",
        measured_dx_m=measured,
        measured_y_m=window.y_m if window is not None else None,
        setpoints=setpoints,
        mape_raw=_scenario_mape(measured, requested),
        mape_normalised=_scenario_mape(measured, requested, normalised=True),
        numerical_mape=_scenario_mape(numerical, requested),
        shape_xy_m=_plant_centreline_at(topics.shapes, field_tesla),
        metadata=metadata,
        warnings=warnings,
        shapes=pairs,
    )


# -- model curves for Fig. 8 ---------------------------------------------------------------------
def single_segment_curves(trial: TrialAnalysis, models: Iterable[str] = FIG8_MODELS) -> dict[str, list[float | None]]:
    """Each model's tip deflection (m) on the single specimen at the trial's setpoint fields."""
    return model_tip_curves(trial.phi_rad, [w.field_tesla for w in trial.setpoints], models, trial.warnings)


def model_tip_curves(
    phi_rad: Sequence[float] | None,
    fields_tesla: Sequence[float],
    models: Iterable[str] = FIG8_MODELS,
    warnings: list[str] | None = None,
) -> dict[str, list[float | None]]:
    """Each model's tip deflection (m) on the single specimen at ``fields_tesla``.

    A model that is not available is left out (with a line in ``warnings``); an invalid solve gives
    None at that field.
    """
    try:
        from tentacle_core.physics import get_model
        from tentacle_core.scene import load_scene
    except ImportError:
        return {}
    scene = load_scene("single")
    phi = phi_rad if phi_rad and len(phi_rad) == scene.n_segments else [math.pi / 2]
    curves: dict[str, list[float | None]] = {}
    for name in models:
        try:
            model = get_model(name)
            values: list[float | None] = []
            for b in fields_tesla:
                r = model.solve(scene, np.asarray(phi), b)
                values.append(float(r.tip_dx_m) if r.valid else None)
        except (ImportError, ValueError, ArithmeticError) as exc:
            if warnings is not None:
                warnings.append(f"model '{name}' left out of Fig. 8 ({exc})")
            continue
        curves[name] = values
    return curves


def dense_tip_curves(
    trial: TrialAnalysis, models: Iterable[str] = FIG8_MODELS, n: int = 41
) -> dict[str, list[float | None]]:
    """Each model's tip deflection at ``n`` fields spanning the trial's setpoints (Fig. 8's smooth curves)."""
    fields = [w.field_tesla for w in trial.setpoints]
    if not fields:
        return {}
    dense = [float(b) for b in np.linspace(min(fields), max(fields), n)]
    curves: dict[str, list[float | None]] = {"field_tesla": list(dense)}
    curves.update(model_tip_curves(trial.phi_rad, dense, models))
    return curves


def numerical_centreline(trial: TrialAnalysis) -> list[list[float]] | None:
    """The centreline (m) of the trial's design by its verifying model (elastica when unknown), in the
    scene it was designed in (a campaign's calibrated scene file, recorded as ``design_scene``)."""
    if trial.phi_rad is None or trial.field_tesla is None:
        return None
    try:
        from tentacle_core.physics import get_model
        from tentacle_core.scene import load_scene

        scene = load_scene(str(trial.metadata.get("design_scene") or "tentacle"))
        name = trial.verified_by if trial.verified_by in ("linear", "elastica") else "elastica"
        result = get_model(name).solve(scene, np.asarray(trial.phi_rad), trial.field_tesla)
    except (ImportError, ValueError, ArithmeticError):
        return None
    return np.asarray(result.centreline_m).tolist() if result.valid else None


def _core_centres_m() -> list[float]:
    from tentacle_core.scene import load_scene

    return [float(c) for c in load_scene("tentacle").cores.centres_m]


# -- the report ----------------------------------------------------------------------------------
@dataclass
class AnalysisReport:
    """Trials analysed together: Table I, the errors across scenarios, the figure data."""

    trials: list[TrialAnalysis]
    mape_raw: float | None
    mape_normalised: float | None
    numerical_mape: float | None
    fig8_curves: dict[str, dict[str, list[float | None]]]  # trial_id -> model -> tip dx (m)
    #: trial_id -> {"field_tesla": dense fields, model: tip dx (m) at each}: Fig. 8's smooth curves
    fig8_dense: dict[str, dict[str, list[float | None]]] = field(default_factory=dict)
    #: trial_id -> the design's centreline [[x, y], ...] (m) by its verifying model: Fig. 9
    fig9_centrelines: dict[str, list[list[float]] | None] = field(default_factory=dict)
    #: the scene's core centres (m), where a trial recorded no measured y
    core_centres_m: list[float] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def shape_trials(self) -> list[TrialAnalysis]:
        """The shape scenarios (A, B, C, custom), in report order."""
        return [t for t in self.trials if not t.is_single]

    def to_json(self) -> dict[str, Any]:
        """Plain data (NaN/inf become None); ``json.dumps`` of it is the report.json."""
        return json_safe(
            {
                "mape_raw": self.mape_raw,
                "mape_normalised": self.mape_normalised,
                "numerical_mape": self.numerical_mape,
                "trials": [asdict(t) for t in self.trials],
                "fig8_curves": self.fig8_curves,
                "fig8_dense": self.fig8_dense,
                "fig9_centrelines": self.fig9_centrelines,
                "core_centres_m": self.core_centres_m,
                "warnings": self.warnings,
            }
        )


def analyze(paths: Iterable[str | Path], models: Iterable[str] = FIG8_MODELS) -> AnalysisReport:
    """Analyse trial bags together (order: scenario name, then trial id).

    Raises:
        AnalysisError: no bag given, or one holds no trial events.
        BagError: a bag is unreadable.
    """
    trials = [analyze_bag(p) for p in paths]
    if not trials:
        raise AnalysisError("no bag given: pass one or more trial bag folders")
    trials.sort(key=lambda t: (t.scenario, t.trial_id, t.path))
    pairs = [
        (t.measured_dx_m, t.requested_dx_m)
        for t in trials
        if not t.is_single and not t.shapes and t.mape_raw is not None
    ]
    pairs += [(s.measured_dx_m, s.requested_dx_m) for t in trials for s in t.shapes if s.mape_raw is not None]
    numerical = [
        (t.numerical_dx_m, t.requested_dx_m)
        for t in trials
        if not t.is_single and not t.shapes and t.numerical_mape is not None
    ]
    numerical += [
        (s.numerical_dx_m, s.requested_dx_m) for t in trials for s in t.shapes if s.numerical_mape is not None
    ]
    report = AnalysisReport(
        trials=trials,
        mape_raw=mape_raw(*zip(*pairs)) if pairs else None,
        mape_normalised=mape_normalised(*zip(*pairs)) if pairs else None,
        numerical_mape=mape_raw(*zip(*numerical)) if numerical else None,
        fig8_curves={t.trial_id: single_segment_curves(t, models) for t in trials if t.is_single},
        fig8_dense={t.trial_id: dense_tip_curves(t, models) for t in trials if t.is_single},
        fig9_centrelines={t.trial_id: numerical_centreline(t) for t in trials if not t.is_single},
        core_centres_m=_core_centres_m(),
    )
    report.warnings = [f"{t.trial_id or t.path}: {w}" for t in trials for w in t.warnings]
    return report
