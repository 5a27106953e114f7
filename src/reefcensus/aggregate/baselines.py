"""Peer baselines for the abundance estimate (issue 14): Stone Soup trackers and tracking
metrics, on the same detections as our aggregators.

- :func:`stonesoup_gmphd`: Stone Soup's GM-PHD filter (``PHDUpdater``, tagged components,
  ``GaussianMixtureReducer``) run image by image; its cardinality and its number of distinct
  confirmed tags.
- :func:`stonesoup_jpda`: Stone Soup's JPDA tracker (``JPDA`` associator,
  ``MultiTargetMixtureTracker`` loop, ``MultiMeasurementInitiator``); its confirmed tracks and
  which detection went to which track.
- :func:`tracking_metrics`: IDF1 and MOTA (motmetrics), HOTA with DetA and AssA (trackeval)
  and the adjusted Rand index of any detection -> individual assignment against the
  simulated truth.
- :func:`compare_on_seeds`: both baselines on :func:`~reefcensus.simulate.pointprocess.
  simulate_point_process` surveys, with the simulator's true parameters.

Both trackers use the thesis's motion model (DESIGN.md section 5): a 2-D Gaussian random walk,
``X_t ~ N(X_s, (t - s) sigma^2 I)`` (``RandomWalk`` per axis, state = position), and a linear
Gaussian measurement of the position with ``localisation_sd_m``.  One scan per image.

The camera sees only its footprint, so the detection probability depends on the state:
``p_detect`` inside the image's footprint, 0 outside.  Stone Soup (1.9.1, and its main branch
in 2026-08) takes one scalar detection probability per updater or hypothesiser (state-dependent
detection is an open pull request, dstl/Stone-Soup#1291), so both baselines give each
component or track its own probability ``P_D,j = p_detect * s_j`` with ``s_j`` the share of it
that the footprint sees (``detection_probability``): ``"mass"`` (default), the mass of its
predicted Gaussian inside the axis-aligned footprint (product of the two marginal masses), or
``"mean"``, 1 if its mean is inside and 0 if not (Vo and Ma's ``P_D(m_j)``).  Components or
tracks with ``P_D,j`` below ``min_detection_probability`` are left out of the scan
altogether, which is exactly the update with ``P_D = 0`` (the missed-detection term leaves
them unchanged) and keeps each scan small.  How each baseline passes ``P_D,j`` to the real
Stone Soup components is said in its docstring.  On the lobster preset "mass" is the better
rule for JPDA (fewer broken tracks at footprint edges); for GM-PHD neither is good, see
:func:`stonesoup_gmphd`.

Stone Soup and motmetrics are the ``bench`` extra, imported only when these functions run.
HOTA comes from ``trackeval`` (PyPI ``trackeval`` 1.3.0, packaged from kovalp/TrackEval, a
fork of the HOTA authors' TrackEval; motmetrics 1.4 has no HOTA).  Its metadata requires
``opencv-python``, which would clash with our ``opencv-python-headless``, but it imports
``cv2`` only inside its J&F metric, so ``make setup`` installs it with ``pip install
--no-deps`` (its import-time needs, numpy, scipy and tabulate, are in our dependencies and
the ``bench`` extra).  Without it the HOTA fields are NaN.
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import datetime, timedelta
from functools import cache
from typing import Any, Literal

import numpy as np
import pandas as pd
from scipy.special import ndtr

from reefcensus.errors import InputError, MissingDependencyError

_EPOCH = datetime(1970, 1, 1)  # Stone Soup wants datetimes; tables hold float seconds (UTC)
_MIN_CLUTTER_DENSITY = 1e-9  # per m^2: Stone Soup divides by it (PDA) or adds it (PHD)


# --------------------------------------------------------------------------- shared helpers
def _need(package: str, feature: str) -> None:
    try:
        __import__(package)
    except ImportError:
        raise MissingDependencyError(package, "bench", feature) from None


def _when(t: float) -> datetime:
    return _EPOCH + timedelta(seconds=float(t))


@dataclass(frozen=True)
class _Scan:
    time_s: float
    box: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax (m)
    detection_ids: np.ndarray  # (m,) int
    xy: np.ndarray  # (m, 2) float, metres


def _scans(det: pd.DataFrame, footprints: pd.DataFrame, p_detect: float) -> list[_Scan]:
    """One scan per footprint (image), in time order, with that image's detections."""
    if not 0 < p_detect <= 1:
        raise InputError(None, f"p_detect {p_detect}", field="p_detect", expected="0 < p <= 1")
    for name, table, cols in (
        ("detections", det, ("detection_id", "timestamp", "x", "y")),
        ("footprints", footprints, ("timestamp", "xmin", "ymin", "xmax", "ymax")),
    ):
        missing = [c for c in cols if c not in table]
        if missing:
            raise InputError(None, f"{name} table lacks {missing}", expected=", ".join(cols))
    foot = footprints.sort_values("timestamp", kind="stable")
    times = foot["timestamp"].to_numpy(float)
    if len(np.unique(times)) != len(times):
        raise InputError(
            None,
            "two footprints share a timestamp",
            field="timestamp",
            expected="one image per scan (one footprint per timestamp)",
        )
    det_t = det["timestamp"].to_numpy(float)
    orphan = ~np.isin(det_t, times)
    if orphan.any():
        raise InputError(
            None,
            f"{int(orphan.sum())} detections have no footprint at their timestamp "
            f"(first: detection {det['detection_id'].to_numpy()[orphan][0]})",
            field="timestamp",
            expected="each detection's timestamp equal to its image's",
        )
    order = np.argsort(det_t, kind="stable")
    ids = det["detection_id"].to_numpy(np.int64)[order]
    xy = det[["x", "y"]].to_numpy(float)[order]
    starts = np.searchsorted(det_t[order], times, side="left")
    stops = np.searchsorted(det_t[order], times, side="right")
    boxes = foot[["xmin", "ymin", "xmax", "ymax"]].to_numpy(float)
    return [
        _Scan(float(t), (b[0], b[1], b[2], b[3]), ids[a:z], xy[a:z])
        for t, b, a, z in zip(times, boxes, starts, stops, strict=True)
    ]


def _box_mass(
    mean: np.ndarray, var: np.ndarray, box: tuple[float, float, float, float]
) -> np.ndarray:
    """Mass inside ``box`` of Gaussians with the given means (n, 2) and marginal variances
    (n, 2); the product of the two marginal masses (exact for diagonal covariances)."""
    sd = np.sqrt(np.maximum(var, 1e-300))
    lo = np.array(box[:2])
    hi = np.array(box[2:])
    m = ndtr((hi - mean) / sd) - ndtr((lo - mean) / sd)
    return np.prod(m, axis=-1)


def _in_view(
    mean: np.ndarray,
    var: np.ndarray,
    box: tuple[float, float, float, float],
    rule: str,
) -> np.ndarray:
    """Share of each predicted Gaussian that the footprint sees: its mass inside the box
    (``"mass"``) or 1/0 for its mean inside/outside (``"mean"``, Vo and Ma's ``P_D(m_j)``)."""
    if rule == "mass":
        return _box_mass(mean, var, box)
    if rule == "mean":
        inside = (mean >= np.array(box[:2])) & (mean <= np.array(box[2:]))
        return inside.all(axis=-1).astype(float)
    raise InputError(None, f"detection_probability {rule!r}", expected='"mass" or "mean"')


def _models(sigma2_m2_per_s: float, localisation_sd_m: float):
    from stonesoup.models.measurement.linear import LinearGaussian
    from stonesoup.models.transition.linear import (
        CombinedLinearGaussianTransitionModel,
        RandomWalk,
    )

    if localisation_sd_m <= 0:
        raise InputError(None, "localisation_sd_m must be > 0", expected="a noise s.d. in metres")
    transition = CombinedLinearGaussianTransitionModel(
        [RandomWalk(sigma2_m2_per_s), RandomWalk(sigma2_m2_per_s)]
    )
    measurement = LinearGaussian(
        ndim_state=2, mapping=(0, 1), noise_covar=np.eye(2) * localisation_sd_m**2
    )
    return transition, measurement


def _stonesoup_detections(scan: _Scan, measurement_model) -> list:
    from stonesoup.types.detection import Detection

    when = _when(scan.time_s)
    return [
        Detection(
            np.array([[x], [y]]),
            timestamp=when,
            measurement_model=measurement_model,
            metadata={"detection_id": int(i)},
        )
        for i, (x, y) in zip(scan.detection_ids, scan.xy, strict=True)
    ]


def _clutter_density(false_alarms_per_image: float, box: tuple[float, ...]) -> float:
    area = (box[2] - box[0]) * (box[3] - box[1])
    return max(false_alarms_per_image / area, _MIN_CLUTTER_DENSITY)


class _UndetectedIntensity:
    """Expected number per m^2 of individuals not yet detected, on a grid over the region.

    Starts at the birth density everywhere; each image multiplies it by ``1 - p_detect``
    inside its footprint.  Motion of the undetected individuals is ignored."""

    def __init__(self, region: tuple[float, float, float, float], density: float, res: float):
        x0, y0, x1, y1 = region
        self.xc = np.arange(x0 + res / 2, x1, res)
        self.yc = np.arange(y0 + res / 2, y1, res)
        self.cell_area = res * res
        self.u = np.full((len(self.yc), len(self.xc)), float(density))

    def _slice(self, lo: float, hi: float, centres: np.ndarray) -> slice:
        return slice(
            int(np.searchsorted(centres, lo, "left")), int(np.searchsorted(centres, hi, "right"))
        )

    def mass(self, box: tuple[float, float, float, float]) -> float:
        rows = self._slice(box[1], box[3], self.yc)
        cols = self._slice(box[0], box[2], self.xc)
        return float(self.u[rows, cols].sum() * self.cell_area)

    def seen(self, box: tuple[float, float, float, float], p_detect: float) -> None:
        rows = self._slice(box[1], box[3], self.yc)
        cols = self._slice(box[0], box[2], self.xc)
        self.u[rows, cols] *= 1.0 - p_detect


def _region_of(footprints: pd.DataFrame, region) -> tuple[float, float, float, float]:
    if region is None:
        return (
            float(footprints["xmin"].min()),
            float(footprints["ymin"].min()),
            float(footprints["xmax"].max()),
            float(footprints["ymax"].max()),
        )
    r = tuple(float(v) for v in region)
    if len(r) == 2:  # (region_x_m, region_y_m), as in PointProcessConfig
        return (0.0, 0.0, r[0], r[1])
    if len(r) != 4:
        raise InputError(
            None, f"region {region!r}", expected="(x_m, y_m) or (xmin, ymin, xmax, ymax)"
        )
    return (r[0], r[1], r[2], r[3])


# --------------------------------------------------------------------------- GM-PHD
def stonesoup_gmphd(
    det: pd.DataFrame,
    footprints: pd.DataFrame,
    *,
    sigma2_m2_per_s: float,
    p_detect: float,
    false_alarms_per_image: float,
    birth_density_per_m2: float,
    localisation_sd_m: float = 0.05,
    region: tuple[float, ...] | None = None,
    birth_cell_m: float = 0.4,
    gate_mahalanobis: float = 3.0,
    merge_threshold: float = 5.0,
    prune_threshold: float = 1e-8,
    confirm_weight: float = 0.5,
    min_detection_probability: float = 1e-3,
    detection_probability: Literal["mass", "mean"] = "mass",
) -> dict[str, Any]:
    """Stone Soup's GM-PHD filter over a survey, one scan per image.

    Components are Stone Soup ``TaggedWeightedGaussianState``; each scan runs the
    ``GaussianMixtureHypothesiser`` (over a ``DistanceHypothesiser`` gated at
    ``gate_mahalanobis``), the ``PHDUpdater`` and the ``GaussianMixtureReducer``, as in Stone
    Soup's GM-PHD tutorial, on the components the image can see and the birth components.

    Footprint-dependent detection: the ``PHDUpdater`` takes one ``prob_detection``
    (``p_detect``).  A component with its own ``P_D,j`` (module docstring) enters the update
    with weight ``w_j P_D,j / p_detect``, so that the detected terms (``p_detect`` times that)
    and the normalisers are those of the state-dependent filter; its missed-detection
    component, which Stone Soup would give ``(1 - p_detect) w_j P_D,j / p_detect``, is then
    set to the right ``(1 - P_D,j) w_j``.  Components out of view are not touched; they keep
    their weight and their last time, and are predicted (covariance grown) when seen again.

    Birth: each image's footprint is tiled with cells of about ``birth_cell_m``; each cell is
    a birth component (tag ``"birth"``) centred on it with s.d. half the cell's sides and with
    weight the expected number of not-yet-detected individuals in it: ``birth_density_per_m2``
    times the newly seen area when ``p_detect = 1``; in general the mass of an intensity that
    starts at the birth density and is multiplied by ``1 - p_detect`` under each footprint
    (so individuals missed on earlier images can still be born).  Motion of undetected
    individuals is ignored.

    Clutter density: ``false_alarms_per_image`` / footprint area (per m^2).

    Parameters
    ----------
    det : DataFrame
        ``detection_id, timestamp, x, y`` (s, m), e.g. ``survey.detections``.
    footprints : DataFrame
        ``timestamp, xmin, ymin, xmax, ymax`` per image (m), e.g. ``survey.footprints``;
        every detection's timestamp must be an image's.
    sigma2_m2_per_s, p_detect, false_alarms_per_image, birth_density_per_m2 : float
        Random-walk variance rate, detection probability in the footprint, mean false
        alarms per image, density of individuals (m^-2).
    localisation_sd_m : float
        Measurement noise s.d. per axis (must be > 0).
    region : (x_m, y_m) or (xmin, ymin, xmax, ymax), optional
        Extent of the undetected-intensity grid; default the footprints' bounding box.
    birth_cell_m, gate_mahalanobis, merge_threshold, prune_threshold : float
        Birth tiling, association gate, squared-Mahalanobis merge threshold and prune weight
        (the last two as in Stone Soup's tutorial).
    confirm_weight : float
        A tag is confirmed on a scan where, after reduction, its component weighs more.
    min_detection_probability : float
        Components with a smaller ``P_D,j`` are out of view this scan.
    detection_probability : "mass" or "mean"
        How ``P_D,j`` is computed (module docstring).

    Returns
    -------
    dict
        ``distinct_estimate`` : int, tags confirmed (weight > ``confirm_weight``) on at least
        one scan: the filter's count of distinct individuals detected, the quantity
        comparable with our estimand (individuals detected at least once).
        ``distinct_estimate_min2`` : int, tags confirmed on at least two scans on which a
        detection updated them (the counterpart of a track confirmed at its second update).
        ``cardinality_final`` : float, sum of all weights after the last image (components
        out of view keep their weight, so this is meant as the expected number of individuals
        met in the survey, not in the last image).  With ``"mass"`` it falls far short: the
        PHD's missed-detection update lowers the whole weight of an individual whose uncertain
        position overlaps a later footprint that does not see it (a Poisson filter cannot move
        the mass out of the footprint instead).  With ``"mean"`` it comes near the truth, with
        false-alarm components in it too.
        ``cardinality_max`` : float, the largest such sum over the scans.

    Notes
    -----
    ``distinct_estimate`` overcounts: a false alarm on newly seen ground starts a component of
    weight ``p_detect u / (kappa + p_detect u)`` (``u`` the birth density, ``kappa`` the
    clutter density; about 0.7 for the lobster preset), and where a component is split at a
    footprint edge (its detected and missed parts too far apart to merge) Stone Soup's reducer
    gives the lighter part a new tag, which counts again once it weighs more than
    ``confirm_weight``.  ``distinct_estimate_min2`` is the fairer count.
        ``n_scans``, ``n_components_final`` : int; ``runtime_s`` : float; ``method``.
    """
    _need("stonesoup", "stonesoup_gmphd")
    from stonesoup.hypothesiser.distance import DistanceHypothesiser
    from stonesoup.hypothesiser.gaussianmixture import GaussianMixtureHypothesiser
    from stonesoup.measures import Mahalanobis
    from stonesoup.mixturereducer.gaussianmixture import GaussianMixtureReducer
    from stonesoup.predictor.kalman import KalmanPredictor
    from stonesoup.types.state import TaggedWeightedGaussianState
    from stonesoup.updater.kalman import KalmanUpdater
    from stonesoup.updater.pointprocess import PHDUpdater

    started = time.perf_counter()
    scans = _scans(det, footprints, p_detect)
    transition, measurement = _models(sigma2_m2_per_s, localisation_sd_m)
    kalman = KalmanUpdater(measurement)
    hypothesiser = GaussianMixtureHypothesiser(
        DistanceHypothesiser(
            KalmanPredictor(transition), kalman, Mahalanobis(), missed_distance=gate_mahalanobis
        ),
        order_by_detection=True,
    )
    reducer = GaussianMixtureReducer(
        prune_threshold=prune_threshold, pruning=True, merge_threshold=merge_threshold, merging=True
    )
    undetected = _UndetectedIntensity(
        _region_of(footprints, region), birth_density_per_m2, res=min(0.05, birth_cell_m / 4)
    )
    components: list = []
    confirmations: dict[str, int] = {}  # tag -> scans on which it weighed > confirm_weight
    detected: dict[str, int] = {}  # tag -> those of the scans on which a detection updated it
    cardinality_max = 0.0
    for scan in scans:
        when = _when(scan.time_s)
        xmin, ymin, xmax, ymax = scan.box
        updater = PHDUpdater(
            kalman,
            clutter_spatial_density=_clutter_density(false_alarms_per_image, scan.box),
            prob_detection=p_detect,
            prob_survival=1,
        )
        in_view, out_of_view, pd_j = [], [], []
        if components:
            mean = np.array([c.state_vector.ravel() for c in components], dtype=float)
            age = np.array([(when - c.timestamp).total_seconds() for c in components])
            var = np.array([np.diag(c.covar) for c in components], dtype=float)
            var = var + sigma2_m2_per_s * age[:, None]
            pd_all = p_detect * _in_view(mean, var, scan.box, detection_probability)
            for c, p in zip(components, pd_all, strict=True):
                if p > min_detection_probability:
                    in_view.append(c)
                    pd_j.append(float(p))
                else:
                    out_of_view.append(c)
        scaled = [
            TaggedWeightedGaussianState(
                state_vector=c.state_vector,
                covar=c.covar,
                weight=c.weight * p / p_detect,
                tag=c.tag,
                timestamp=c.timestamp,
            )
            for c, p in zip(in_view, pd_j, strict=True)
        ]
        births = []
        nx = max(1, round((xmax - xmin) / birth_cell_m))
        ny = max(1, round((ymax - ymin) / birth_cell_m))
        cw, ch = (xmax - xmin) / nx, (ymax - ymin) / ny
        for i in range(nx):
            for k in range(ny):
                cell = (xmin + i * cw, ymin + k * ch, xmin + (i + 1) * cw, ymin + (k + 1) * ch)
                w = undetected.mass(cell)
                if w > 1e-12:
                    births.append(
                        TaggedWeightedGaussianState(
                            state_vector=[[cell[0] + cw / 2], [cell[1] + ch / 2]],
                            covar=np.diag([(cw / 2) ** 2, (ch / 2) ** 2]),
                            weight=w,
                            tag=TaggedWeightedGaussianState.BIRTH,
                            timestamp=when,
                        )
                    )
        undetected.seen(scan.box, p_detect)
        detections = _stonesoup_detections(scan, measurement)
        if not scaled and not births:
            continue
        hypotheses = hypothesiser.hypothesise(scaled + births, detections, when)
        updated = list(updater.update(hypotheses).components)
        # PHDUpdater appends the missed-detection components last, in the order of the
        # non-birth predictions in the last MultipleHypothesis (= the order of `scaled`)
        n_missed = len(scaled)
        for comp, c, p in zip(updated[len(updated) - n_missed :], in_view, pd_j, strict=True):
            if comp.tag != c.tag:  # pragma: no cover - would mean Stone Soup changed order
                raise RuntimeError("unexpected component order from PHDUpdater")
            comp.weight = max(float(c.weight) * (1.0 - p), np.finfo(float).eps)
        detected_tags = {c.tag for c in updated[: len(updated) - n_missed]}
        reduced = list(reducer.reduce(updated))
        for comp in reduced:
            if comp.weight > confirm_weight:
                confirmations[comp.tag] = confirmations.get(comp.tag, 0) + 1
                if comp.tag in detected_tags:
                    detected[comp.tag] = detected.get(comp.tag, 0) + 1
        components = out_of_view + reduced
        cardinality_max = max(cardinality_max, float(sum(float(c.weight) for c in components)))
    return {
        "method": "stonesoup_gmphd",
        "distinct_estimate": sum(1 for n in confirmations.values() if n >= 1),
        "distinct_estimate_min2": sum(1 for n in detected.values() if n >= 2),
        "cardinality_final": float(sum(float(c.weight) for c in components)),
        "cardinality_max": cardinality_max,
        "n_scans": len(scans),
        "n_components_final": len(components),
        "runtime_s": time.perf_counter() - started,
    }


# --------------------------------------------------------------------------- JPDA
class _FootprintView:
    """The current image, shared by the JPDA tracker's footprint-aware components: each
    track's detection probability in it, and each track's evidence of absence."""

    def __init__(self, sigma2: float, p_detect: float, min_pd: float, rule: str) -> None:
        self.sigma2 = sigma2
        self.rule = rule
        self.p_detect = p_detect
        self.min_pd = min_pd
        self.when: datetime = _EPOCH
        self.box: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self.pd: dict = {}  # track -> P_D,j this scan
        self.log_miss: dict = {}  # track -> sum of log(1 - P_D,j) over misses since an update

    def detection_probability(self, track) -> float:
        state = track.state
        age = (self.when - state.timestamp).total_seconds()
        var = np.diag(state.covar)[None, :2] + self.sigma2 * age
        mean = np.asarray(state.state_vector, dtype=float).ravel()[None, :2]
        return self.p_detect * float(_in_view(mean, var, self.box, self.rule)[0])


@cache
def _jpda_components() -> tuple[type, type, type]:
    """Stone Soup subclasses, built on first use (Stone Soup is optional)."""
    from stonesoup.base import Property
    from stonesoup.dataassociator.probability import JPDA
    from stonesoup.deleter import Deleter
    from stonesoup.hypothesiser import Hypothesiser
    from stonesoup.hypothesiser.probability import PDAHypothesiser
    from stonesoup.predictor import Predictor
    from stonesoup.types.numeric import Probability
    from stonesoup.types.update import Update
    from stonesoup.updater import Updater

    class FootprintPDAHypothesiser(Hypothesiser):
        """Stone Soup's ``PDAHypothesiser`` with each track's own detection probability
        (``view.pd[track]``, set by :class:`InViewJPDA` for this scan)."""

        predictor: Predictor = Property(doc="Predicts tracks to the image time")
        updater: Updater = Property(doc="Gives the measurement prediction")
        clutter_spatial_density: float = Property(doc="False alarms per m^2")
        prob_gate: Probability = Property(default=Probability(0.99), doc="Gate probability")
        view: Any = Property(doc="The current footprint view")

        def hypothesise(self, track, detections, timestamp, **kwargs):
            return PDAHypothesiser(
                self.predictor,
                self.updater,
                clutter_spatial_density=self.clutter_spatial_density,
                prob_detect=Probability(self.view.pd[track]),
                prob_gate=self.prob_gate,
            ).hypothesise(track, detections, timestamp, **kwargs)

    class InViewJPDA(JPDA):
        """Stone Soup's ``JPDA`` over the tracks the current image can see (``P_D,j`` above
        the view's minimum); the others are not associated, as with ``P_D = 0``.  Records
        each seen track's evidence of absence for :class:`AbsenceDeleter`."""

        view: Any = Property(doc="The current footprint view")

        def associate(self, tracks, detections, timestamp, **kwargs):
            view = self.view
            view.pd = {}
            for track in tracks:
                p = view.detection_probability(track)
                if p > view.min_pd:
                    view.pd[track] = p
            associations = super().associate(set(view.pd), detections, timestamp, **kwargs)
            for track, multihypothesis in associations.items():
                missed = next(h.weight for h in multihypothesis if not h)
                if any(h.weight > missed for h in multihypothesis):
                    view.log_miss[track] = 0.0
                else:
                    view.log_miss[track] = view.log_miss.get(track, 0.0) + math.log1p(
                        -min(view.pd[track], 1 - 1e-12)
                    )
            return associations

    class AbsenceDeleter(Deleter):
        """Deletes a track that the images should have detected by now with probability
        above ``1 - miss_probability`` (product of ``1 - P_D,j`` over the scans that saw it
        without an update), or whose predicted position s.d. exceeds ``max_position_sd_m``
        since its last update."""

        view: Any = Property(doc="The current footprint view")
        miss_probability: float = Property(default=0.01, doc="Delete below this")
        max_position_sd_m: float = Property(default=2.0, doc="Delete above this")

        def check_for_deletion(self, track, **kwargs) -> bool:
            if self.view.log_miss.get(track, 0.0) < math.log(self.miss_probability):
                return True
            last = next((s for s in reversed(track.states) if isinstance(s, Update)), None)
            if last is None:
                return True
            age = (self.view.when - last.timestamp).total_seconds()
            var = float(np.max(np.diag(last.covar)[:2])) + self.view.sigma2 * age
            return var > self.max_position_sd_m**2

    return FootprintPDAHypothesiser, InViewJPDA, AbsenceDeleter


def stonesoup_jpda(
    det: pd.DataFrame,
    footprints: pd.DataFrame,
    *,
    sigma2_m2_per_s: float,
    p_detect: float,
    false_alarms_per_image: float,
    birth_density_per_m2: float | None = None,
    localisation_sd_m: float = 0.05,
    region: tuple[float, ...] | None = None,
    gate_probability: float = 0.99,
    initiator_gate_mahalanobis: float = 3.0,
    hold_scans: int = 3,
    miss_probability_delete: float = 0.01,
    max_position_sd_m: float = 2.0,
    min_detection_probability: float = 1e-3,
    detection_probability: Literal["mass", "mean"] = "mass",
) -> dict[str, Any]:
    """Stone Soup's JPDA tracker over a survey, one scan per image.

    Stone Soup's ``MultiTargetMixtureTracker`` is stepped with ``update_tracker`` (one call
    per image, the images with no detection too).  Its associator is Stone Soup's ``JPDA``
    over a ``PDAHypothesiser`` built per track with that track's ``P_D,j`` and clutter density
    ``false_alarms_per_image`` / footprint area; only tracks in view take part (module
    docstring).  New tracks come from Stone Soup's ``MultiMeasurementInitiator``: a tentative
    track per unassociated detection (GNN 2-D assignment, ``DistanceHypothesiser`` gated at
    ``initiator_gate_mahalanobis``), confirmed at its second update (``min_points=2``) and
    dropped after ``hold_scans`` images without one (``UpdateTimeStepsDeleter``).  Confirmed
    tracks are deleted by absence (``miss_probability_delete``) or age
    (``max_position_sd_m``), see the deleter; a deleted track still counts.

    Parameters
    ----------
    det, footprints, sigma2_m2_per_s, p_detect, false_alarms_per_image, localisation_sd_m
        As :func:`stonesoup_gmphd`.
    birth_density_per_m2, region
        Accepted so both baselines take one set of parameters; not used (the initiator
        starts a tentative track on any unassociated detection).
    gate_probability : float
        The PDA gate probability ``P_G``.
    initiator_gate_mahalanobis, hold_scans
        The initiator's association gate and how long a tentative track waits (images).
    miss_probability_delete, max_position_sd_m
        The confirmed tracks' deleter.
    min_detection_probability, detection_probability
        As :func:`stonesoup_gmphd`.

    Returns
    -------
    dict
        ``confirmed_tracks`` : int, tracks confirmed during the survey (>= 2 updates, i.e.
        two detections), deleted or not; also as ``distinct_estimate``.  Individuals
        detected once are never confirmed.
        ``assignments`` : DataFrame ``detection_id, track_id`` of every detection that a
        confirmed track took: the initiator's detections, and on each JPDA update the most
        probable detection when it beats the missed-detection hypothesis; a detection taken
        by two tracks goes to the more probable one.  ``track_id`` 0, 1, ... in order of
        confirmation.
        ``n_scans`` : int; ``runtime_s`` : float; ``method``.
    """
    del birth_density_per_m2, region  # a common signature with stonesoup_gmphd
    _need("stonesoup", "stonesoup_jpda")
    from stonesoup.dataassociator.neighbour import GNNWith2DAssignment
    from stonesoup.deleter.time import UpdateTimeStepsDeleter
    from stonesoup.hypothesiser.distance import DistanceHypothesiser
    from stonesoup.initiator.simple import MultiMeasurementInitiator
    from stonesoup.measures import Mahalanobis
    from stonesoup.predictor.kalman import KalmanPredictor
    from stonesoup.tracker.simple import MultiTargetMixtureTracker
    from stonesoup.types.state import GaussianState
    from stonesoup.types.update import Update
    from stonesoup.updater.kalman import KalmanUpdater

    started = time.perf_counter()
    scans = _scans(det, footprints, p_detect)
    FootprintPDAHypothesiser, InViewJPDA, AbsenceDeleter = _jpda_components()
    transition, measurement = _models(sigma2_m2_per_s, localisation_sd_m)
    predictor = KalmanPredictor(transition)
    updater = KalmanUpdater(measurement)
    view = _FootprintView(
        sigma2_m2_per_s, p_detect, min_detection_probability, detection_probability
    )
    hypothesiser = FootprintPDAHypothesiser(
        predictor=predictor,
        updater=updater,
        clutter_spatial_density=_MIN_CLUTTER_DENSITY,
        prob_gate=gate_probability,
        view=view,
    )
    initiator = MultiMeasurementInitiator(
        prior_state=GaussianState([[0.0], [0.0]], np.zeros((2, 2))),
        measurement_model=measurement,
        deleter=UpdateTimeStepsDeleter(time_steps_since_update=hold_scans),
        data_associator=GNNWith2DAssignment(
            DistanceHypothesiser(
                predictor, updater, Mahalanobis(), missed_distance=initiator_gate_mahalanobis
            )
        ),
        updater=updater,
        min_points=2,
    )
    tracker = MultiTargetMixtureTracker(
        initiator=initiator,
        deleter=AbsenceDeleter(
            view=view, miss_probability=miss_probability_delete, max_position_sd_m=max_position_sd_m
        ),
        detector=None,
        data_associator=InViewJPDA(hypothesiser=hypothesiser, view=view),
        updater=updater,
    )
    confirmed: list = []
    known: set = set()
    for scan in scans:
        view.when = _when(scan.time_s)
        view.box = scan.box
        hypothesiser.clutter_spatial_density = _clutter_density(false_alarms_per_image, scan.box)
        _, tracks = tracker.update_tracker(view.when, set(_stonesoup_detections(scan, measurement)))
        new = [t for t in tracks if t not in known]
        new.sort(key=lambda t: min(_track_claims(t, Update), default=-1))
        confirmed.extend(new)
        known.update(new)
    best: dict[int, tuple[float, int]] = {}
    for k, track in enumerate(confirmed):
        for detection_id, probability in _track_claims(track, Update).items():
            if detection_id not in best or probability > best[detection_id][0]:
                best[detection_id] = (probability, k)
    ids = sorted(best)
    assignments = pd.DataFrame(
        {
            "detection_id": np.array(ids, dtype=np.int64),
            "track_id": np.array([best[i][1] for i in ids], dtype=np.int64),
        }
    )
    return {
        "method": "stonesoup_jpda",
        "confirmed_tracks": len(confirmed),
        "distinct_estimate": len(confirmed),
        "assignments": assignments,
        "n_scans": len(scans),
        "runtime_s": time.perf_counter() - started,
    }


def _track_claims(track, update_type) -> dict[int, float]:
    """detection_id -> association probability of the detections a track took."""
    from stonesoup.types.multihypothesis import MultipleHypothesis

    claims: dict[int, float] = {}
    for state in track.states:
        if not isinstance(state, update_type):
            continue
        hypothesis = state.hypothesis
        if isinstance(hypothesis, MultipleHypothesis):
            missed = next((float(h.probability) for h in hypothesis if not h), 0.0)
            real = [h for h in hypothesis if h]
            if not real:
                continue
            top = max(real, key=lambda h: float(h.probability))
            if float(top.probability) > missed:
                claims[int(top.measurement.metadata["detection_id"])] = float(top.probability)
        elif hypothesis:
            claims[int(hypothesis.measurement.metadata["detection_id"])] = 1.0
    return claims


# --------------------------------------------------------------------------- metrics
def tracking_metrics(det_with_truth: pd.DataFrame, assignments: pd.DataFrame) -> dict[str, Any]:
    """IDF1, MOTA, HOTA and the adjusted Rand index of an association against the truth.

    The "objects" are the real detections (truth ``individual_id >= 0``), one per individual
    and image; the "hypotheses" are the detections the method gave to one of its
    individuals (tracks), under that id.  Frames are the image timestamps.  An object and a
    hypothesis match only when they are the same detection (distance 0, else not allowed),
    so MOTA and IDF1 measure the association alone: a false-positive detection that the
    method kept is a false positive, a real detection it rejected is a miss.  Should a method
    give two detections of one image to the same individual, the second is a separate
    hypothesis identity: an FP for MOTA and an identity FP for IDF1.

    HOTA, DetA and AssA (trackeval's ``HOTA`` metric, Luiten et al., IJCV) and trackeval's own
    IDF1 (its ``Identity`` metric) are computed on the same objects and hypotheses, with
    similarity 1 between an object and a hypothesis that are the same detection and 0
    otherwise.  With 0/1 similarities every localisation threshold alpha gives the same
    values; HOTA is their mean over trackeval's alphas (0.05, ..., 0.95), as TrackEval
    reports it.  Then ``DetA = TP / (TP + FN + FP)`` (TP: real detections kept, FN: real ones
    rejected, FP: false positives kept), ``AssA`` the mean over the TPs of
    ``TPA / (TPA + FNA + FPA)`` for the (object, hypothesis) pair of each, and
    ``HOTA = sqrt(DetA * AssA)``.  Where trackeval is not installed (it is not in the
    ``bench`` extra, see the module docstring), these four are NaN.

    ARI (scikit-learn) is over all detections: each false positive is its own cluster in the
    truth, and each detection the method rejected (not in ``assignments``, or with a missing
    id) is its own cluster in the prediction.

    Parameters
    ----------
    det_with_truth : DataFrame
        ``detection_id, timestamp, individual_id`` (-1 for a false positive), e.g.
        ``survey.detections``.
    assignments : DataFrame
        ``detection_id`` and the method's id in ``individual_id`` (our aggregators) or
        ``track_id`` (:func:`stonesoup_jpda`).

    Returns
    -------
    dict
        ``idf1, idp, idr, mota`` : float; ``num_switches, num_false_positives, num_misses,
        num_objects`` : int (motmetrics' names); ``hota, deta, assa, idf1_trackeval`` : float
        (trackeval, NaN without it); ``ari`` : float.
    """
    _need("motmetrics", "tracking_metrics")
    import motmetrics as mm
    from sklearn.metrics import adjusted_rand_score

    for col in ("detection_id", "timestamp", "individual_id"):
        if col not in det_with_truth:
            raise InputError(
                None,
                f"truth table lacks {col!r}",
                expected="detection_id, timestamp, individual_id (-1 = false positive)",
            )
    id_col = "track_id" if "track_id" in assignments else "individual_id"
    if id_col not in assignments or "detection_id" not in assignments:
        raise InputError(
            None, "assignments lack columns", expected="detection_id, individual_id or track_id"
        )
    a = assignments[["detection_id", id_col]].dropna()
    hyp_of = dict(zip(a["detection_id"].astype(np.int64), a[id_col].astype(str), strict=True))
    truth = det_with_truth.sort_values(["timestamp", "detection_id"], kind="stable")
    det_ids = truth["detection_id"].to_numpy(np.int64)
    true_ids = truth["individual_id"].to_numpy(np.int64)
    times = truth["timestamp"].to_numpy(float)

    # motmetrics wants numeric ids: the k-th detection an id holds in one image is the
    # identity (id, k), numbered in order of first appearance
    number: dict[tuple[str, int], int] = {}

    def numbered(seen: list[str], name: str) -> int:
        key = (name, seen.count(name))
        seen.append(name)
        return number.setdefault(key, len(number))

    acc = mm.MOTAccumulator(auto_id=False)
    frames: list[tuple[list[int], list[int], np.ndarray]] = []  # for trackeval
    frame_starts = np.flatnonzero(np.r_[True, times[1:] != times[:-1]])
    frame_stops = np.r_[frame_starts[1:], len(times)]
    for frame, (lo, hi) in enumerate(zip(frame_starts, frame_stops, strict=True)):
        oids: list[int] = []
        hids: list[int] = []
        o_det: list[int] = []
        h_det: list[int] = []
        o_seen: list[str] = []
        h_seen: list[str] = []
        for d, t in zip(det_ids[lo:hi], true_ids[lo:hi], strict=True):
            if t >= 0:
                oids.append(numbered(o_seen, f"truth {t}"))
                o_det.append(int(d))
            if int(d) in hyp_of:
                hids.append(numbered(h_seen, f"method {hyp_of[int(d)]}"))
                h_det.append(int(d))
        dist = np.where(np.equal.outer(o_det, h_det), 0.0, np.nan).reshape(len(oids), len(hids))
        acc.update(oids, hids, dist, frameid=frame)
        frames.append((oids, hids, np.isfinite(dist).astype(float)))
    names = [
        "idf1",
        "idp",
        "idr",
        "mota",
        "num_switches",
        "num_false_positives",
        "num_misses",
        "num_objects",
    ]
    summary = mm.metrics.create().compute(acc, metrics=names, name="run")
    out: dict[str, Any] = {}
    for n in names:
        v = summary.loc["run", n]
        out[n] = int(v) if n.startswith("num_") else float(v)

    out.update(_trackeval_scores(frames))

    labels_true = np.where(true_ids >= 0, true_ids, -1 - np.arange(len(true_ids)))
    pred = [hyp_of.get(int(d), f"rejected#{int(d)}") for d in det_ids]
    out["ari"] = float(adjusted_rand_score(labels_true, pd.factorize(pd.Series(pred))[0]))
    return out


def _trackeval_scores(frames: list[tuple[list[int], list[int], np.ndarray]]) -> dict[str, float]:
    """HOTA, DetA, AssA and IDF1 of trackeval's ``HOTA`` and ``Identity`` metrics on one
    sequence; ``frames`` holds, per frame, the object ids, the hypothesis ids and their
    (objects, hypotheses) similarity.  NaN for all four where trackeval is not installed."""
    try:
        # trackeval's __init__ imports every dataset module and prints (to stdout) when one
        # lacks a dependency; keep stdout for the --json output
        with contextlib.redirect_stdout(sys.stderr):
            from trackeval.metrics import HOTA, Identity
    except ImportError:
        return {k: math.nan for k in ("hota", "deta", "assa", "idf1_trackeval")}
    gt_index: dict[int, int] = {}  # trackeval wants ids 0..n-1, objects and hypotheses apart
    tracker_index: dict[int, int] = {}
    gt_ids, tracker_ids = [], []
    for oids, hids, _ in frames:
        gt_ids.append(np.array([gt_index.setdefault(i, len(gt_index)) for i in oids], int))
        tracker_ids.append(
            np.array([tracker_index.setdefault(i, len(tracker_index)) for i in hids], int)
        )
    data = {
        "num_timesteps": len(frames),
        "num_gt_ids": len(gt_index),
        "num_tracker_ids": len(tracker_index),
        "num_gt_dets": sum(len(ids) for ids in gt_ids),
        "num_tracker_dets": sum(len(ids) for ids in tracker_ids),
        "gt_ids": gt_ids,
        "tracker_ids": tracker_ids,
        "similarity_scores": [similarity for _, _, similarity in frames],
    }
    hota = HOTA().eval_sequence(data)
    identity = Identity({"THRESHOLD": 0.5, "PRINT_CONFIG": False}).eval_sequence(data)
    return {
        "hota": float(np.mean(hota["HOTA"])),
        "deta": float(np.mean(hota["DetA"])),
        "assa": float(np.mean(hota["AssA"])),
        "idf1_trackeval": float(identity["IDF1"]),
    }


# --------------------------------------------------------------------------- experiment
def compare_on_seeds(preset: str, seeds: Iterable[int], **options: Any) -> pd.DataFrame:
    """Both Stone Soup baselines on ``simulate_point_process(preset, seed=s)`` for each seed,
    with the simulator's true parameters (which flatters them).

    ``options`` (e.g. ``detection_probability="mean"``) go to both baselines.

    Returns
    -------
    DataFrame
        One row per seed: ``seed, truth`` (individuals detected at least once: the estimand),
        ``truth_2plus`` (detected at least twice: what confirmed tracks can reach),
        ``gmphd_distinct, gmphd_distinct_min2, gmphd_card_final, gmphd_card_max, gmphd_s``,
        ``jpda_confirmed, jpda_idf1, jpda_mota, jpda_hota, jpda_ari, jpda_s`` (``_s``:
        seconds; ``jpda_hota`` NaN without trackeval).
    """
    from reefcensus.simulate.pointprocess import simulate_point_process

    rows = []
    for seed in seeds:
        survey = simulate_point_process(preset, seed=int(seed))
        cfg = survey.config
        det = survey.detections
        density = cfg.density_per_m2
        if density is None:
            density = (cfg.n_individuals or 0) / (cfg.region_x_m * cfg.region_y_m)
        params: dict[str, Any] = {
            "sigma2_m2_per_s": cfg.sigma2_m2_per_s,
            "p_detect": cfg.p_detect,
            "false_alarms_per_image": cfg.false_positives_per_image,
            "birth_density_per_m2": density,
            # noise-free presets: the filters need a non-singular measurement covariance
            "localisation_sd_m": max(cfg.localisation_noise_m, 0.01),
            "region": (cfg.region_x_m, cfg.region_y_m),
        }
        counts = det.loc[det["individual_id"] >= 0, "individual_id"].value_counts()
        phd = stonesoup_gmphd(det, survey.footprints, **params, **options)
        jpda = stonesoup_jpda(det, survey.footprints, **params, **options)
        metrics = tracking_metrics(det, jpda["assignments"])
        rows.append(
            {
                "seed": int(seed),
                "truth": len(counts),
                "truth_2plus": int((counts >= 2).sum()),
                "gmphd_distinct": phd["distinct_estimate"],
                "gmphd_distinct_min2": phd["distinct_estimate_min2"],
                "gmphd_card_final": phd["cardinality_final"],
                "gmphd_card_max": phd["cardinality_max"],
                "gmphd_s": phd["runtime_s"],
                "jpda_confirmed": jpda["confirmed_tracks"],
                "jpda_idf1": metrics["idf1"],
                "jpda_mota": metrics["mota"],
                "jpda_hota": metrics["hota"],
                "jpda_ari": metrics["ari"],
                "jpda_s": jpda["runtime_s"],
            }
        )
    return pd.DataFrame(rows)


def calibration_rows(survey, model) -> list[tuple[str, float, float, float, Any, dict]]:
    """Rows of :func:`reefcensus.aggregate.experiments.calibration` for the two Stone Soup
    baselines on one simulated survey, given the simulation's TRUE P_D and false-alarm rate
    (which flatters them): GM-PHD's distinct tags confirmed on two updated scans, and JPDA's
    confirmed tracks (with its association, for IDF1 and ARI)."""
    cfg = survey.config
    params: dict[str, Any] = {
        "sigma2_m2_per_s": model.sigma2_m2_per_s,
        "p_detect": cfg.p_detect,
        "false_alarms_per_image": max(cfg.false_positives_per_image, 1e-6),
        "birth_density_per_m2": model.density_per_m2,
        "localisation_sd_m": max(cfg.localisation_noise_m, 0.01),
        "region": (cfg.region_x_m, cfg.region_y_m),
    }
    phd = stonesoup_gmphd(survey.detections, survey.footprints, **params)
    jpda = stonesoup_jpda(survey.detections, survey.footprints, **params)
    assign = jpda["assignments"].rename(columns={"track_id": "individual_id"})
    return [
        (
            "stonesoup GM-PHD (true P_D, false alarms)",
            float(phd["distinct_estimate_min2"]),
            np.nan,
            np.nan,
            None,
            {"seconds": phd["runtime_s"]},
        ),
        (
            "stonesoup JPDA (true P_D, false alarms)",
            float(jpda["confirmed_tracks"]),
            np.nan,
            np.nan,
            assign,
            {"seconds": jpda["runtime_s"]},
        ),
    ]
