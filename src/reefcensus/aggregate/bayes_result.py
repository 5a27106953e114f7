"""One label's posterior (:func:`reefcensus.aggregate.bayes.label_posterior`): the
abundance's samples, the MAP association, the parameters' samples, and the notes and
summary drawn from them."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from reefcensus.aggregate.bayes_model import MIN_ESS, MIN_KEPT_SWEEPS


@dataclass
class LabelPosterior:
    """The posterior of one label's detections."""

    label: str
    abundance_samples: np.ndarray  # (S,) tracks per kept sweep
    p_detect_samples: np.ndarray  # (S,)
    false_alarm_samples: np.ndarray  # (S,) per image
    density_samples: np.ndarray  # (S,) m^-2
    p_real: np.ndarray  # (n,) posterior probability that each detection is real
    successor: np.ndarray  # (n,) successor (-1 none) of the reported association: the best
    # one with the posterior median's number of individuals
    false_alarm: np.ndarray  # (n,) false-alarm flags of that association
    map_score: float  # its score
    map_abundance: int  # individuals in the unconstrained MAP
    sampled: bool = True  # False: the MAP alone (no chain, no interval)
    #: σ² (m² s^-1) and the localisation error (m) per kept sweep: None unless learnt
    sigma2_samples: np.ndarray | None = None
    localisation_samples: np.ndarray | None = None
    #: the abundance per kept sweep of each chain (for R-hat and the effective sample size)
    chain_abundance: list[np.ndarray] | None = None
    #: the posterior predictive check of the links: per kept sweep, how many chosen links
    #: are beyond their displacement's 95 % point, observed and in a replicate
    check_far_links: tuple[np.ndarray, np.ndarray] | None = None
    #: individuals of the reported association seen once: observed, and the model's
    #: expectation and variance
    check_seen_once: tuple[int, float, float] | None = None
    #: the bounds of the learnt σ² and localisation error
    walk_bounds: tuple[tuple[float, float], tuple[float, float]] | None = None
    #: the (σ², localisation error) the miss terms were computed at
    walk_plug_in: tuple[float, float] | None = None
    #: the habitat coefficients b per kept sweep (S, C) and their covariates; the
    #: detections on nodata cells (given the mean habitat)
    coefficient_samples: np.ndarray | None = None
    covariates: Any = None
    habitat_nodata: int = 0

    def _walk_summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, v in (
            ("sigma2_m2_per_s", self.sigma2_samples),
            ("localisation_sd_m", self.localisation_samples),
        ):
            if v is not None and len(v):
                out[f"{key}_mean"] = float(v.mean())
                out[f"{key}_95"] = [float(q) for q in np.quantile(v, [0.025, 0.975])]
        return out

    def diagnostics(self) -> dict[str, Any]:
        """R-hat (split, Gelman et al. 2013) and effective sample size of the abundance over
        the chains, the posterior predictive p-value of the far links, and ``notes``: one
        line for each reason to distrust the interval."""
        from reefcensus.aggregate.posterior import split_rhat_ess

        notes: list[str] = []
        out: dict[str, Any] = {"chains": 0, "abundance_rhat": None, "abundance_ess": None}
        if not self.sampled:
            return {**out, "model_check": None, "notes": notes}
        chains = self.chain_abundance or [self.abundance_samples]
        per_chain = min(len(c) for c in chains)
        rhat, ess = split_rhat_ess(chains)
        out.update(
            chains=len(chains),
            abundance_rhat=None if not np.isfinite(rhat) else round(float(rhat), 4),
            abundance_ess=None if not np.isfinite(ess) else round(float(ess), 1),
        )
        if per_chain < MIN_KEPT_SWEEPS:
            notes.append(
                f"only {per_chain} kept sweep(s) per chain: too few for an interval "
                f"(use {5 * MIN_KEPT_SWEEPS} sweeps or more)"
            )
        elif not np.isfinite(rhat) or rhat > 1.05:
            notes.append(
                f"the chains disagree on the abundance (R-hat {rhat:.2f} > 1.05): run more sweeps"
            )
        elif np.isfinite(ess) and ess < MIN_ESS:
            notes.append(
                f"effective sample size of the abundance {ess:.0f} (< {MIN_ESS}): the interval "
                "is rough; run more sweeps"
            )
        check = None
        if self.check_far_links is not None and len(self.check_far_links[0]):
            obs, rep = self.check_far_links
            p = float(np.mean(rep > obs) + 0.5 * np.mean(rep == obs))
            far = float(obs.mean())
            check = {
                "statistic": "chosen links beyond their displacement's 95 % point",
                "observed_mean": far,
                "replicated_mean": float(rep.mean()),
                "p_value": round(p, 4),
                "fits": bool(p >= 0.01),
            }
            if p < 0.01:
                notes.append(
                    f"model check: {far:.1f} links beyond their 95 % point, the model expects "
                    f"{rep.mean():.1f} (p = {p:.3f}): positions or motion are not as modelled "
                    "(bad fixes, directed movement?); the count may be too high"
                )
        if self.check_seen_once is not None:
            once, expected, var = self.check_seen_once
            z = (once - expected) / np.sqrt(var + 1.0)
            check = {
                **(check or {}),
                "seen_once_observed": once,
                "seen_once_expected": round(expected, 2),
                "seen_once_z": round(float(z), 2),
            }
            check["fits"] = bool(check.get("fits", True) and z <= 3.0)
            if z > 3.0:
                notes.append(
                    f"model check: {once} individuals seen once, the model expects "
                    f"{expected:.1f}: some may be bad fixes or false alarms counted as animals"
                )
        if self.walk_bounds is not None:
            for name, v, (lo, hi) in (
                ("σ²", self.sigma2_samples, self.walk_bounds[0]),
                ("the localisation error", self.localisation_samples, self.walk_bounds[1]),
            ):
                if v is None or not len(v):
                    continue
                med = float(np.median(v))
                if med < lo * 1.1 or med > hi / 1.1:
                    notes.append(
                        f"{name} learnt at the end of its range ({med:.3g}; range "
                        f"{lo:.3g}-{hi:.3g}): give it, or widen the range"
                    )
        if self.habitat_nodata:
            notes.append(
                f"{self.habitat_nodata} detection(s) on nodata cells of the covariates (outside "
                "the footprints): given the mean habitat"
            )
        out["model_check"] = check
        out["notes"] = notes
        return out

    def pmf(self) -> tuple[int, np.ndarray]:
        s = self.abundance_samples
        lo = int(s.min())
        counts = np.bincount(s - lo).astype(float)
        return lo, counts / counts.sum()

    def summary(self) -> dict[str, Any]:
        from reefcensus.aggregate.posterior import summarise

        lo, pmf = self.pmf()
        out: dict[str, Any] = dict(summarise(lo, pmf))
        n_map = self.map_abundance
        pdq = np.quantile(self.p_detect_samples, [0.025, 0.5, 0.975])
        faq = np.quantile(self.false_alarm_samples, [0.025, 0.5, 0.975])
        if not self.sampled:  # the MAP alone: no interval
            out = {
                "abundance_mean": float(self.map_abundance),
                "abundance_mode": None,
                "abundance_low_95": None,
                "abundance_high_95": None,
            }
        return {
            **out,
            "posterior": self.sampled,
            "abundance_median": int(np.median(self.abundance_samples)),
            "abundance_map": n_map,
            "p_detect_mean": float(self.p_detect_samples.mean()),
            "p_detect_95": [float(pdq[0]), float(pdq[2])],
            "false_alarms_per_image_mean": float(self.false_alarm_samples.mean()),
            "false_alarms_per_image_95": [float(faq[0]), float(faq[2])],
            "density_per_m2_mean": float(self.density_samples.mean()),
            "density_per_m2_95": [
                float(v) for v in np.quantile(self.density_samples, [0.025, 0.975])
            ],
            **self._walk_summary(),
            **self._habitat_summary(),
            "samples": len(self.abundance_samples),
            **self.diagnostics(),
        }

    def _habitat_summary(self) -> dict[str, Any]:
        if self.covariates is None or self.coefficient_samples is None:
            return {}
        from reefcensus.aggregate.density import coefficient_summary

        return coefficient_summary(
            self.covariates, self.coefficient_samples, self.habitat_nodata, self.sampled
        )
