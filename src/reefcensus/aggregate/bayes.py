"""Abundance with an honest interval: the posterior over associations, detection probability
and false-alarm rate, all learnt from the survey (issue 14).

The model (spatial count thinking, as in Chandler & Royle 2013, with the thesis's random walk
as the movement model):

- individuals are a Poisson process of density ``ρ`` (m^-2); each walks a Gaussian random walk
  (``σ²`` m² s^-1 per axis, :class:`~reefcensus.aggregate.motion.RandomWalkModel`);
- an image sees an individual inside its footprint with probability ``P_D``, and places it
  with Gaussian error ``localisation_sd_m``;
- each image adds Poisson(``λ``) false alarms, uniform over its footprint;
- priors: ``P_D ~ Beta(a, b)`` (on a fine grid), ``λ ~ Gamma(shape, rate)`` per image;
- the walk's ``σ²`` and the localisation error are learnt too (by default; flat priors on
  the log scale over 1/100 to 100 times the given ``σ²`` and 0.02-2 m, so a survey whose
  animals move faster, or whose fixes are worse, than assumed is not over-counted): Metropolis
  steps given the association in the chain, with the missed-detection terms computed at the
  values pilot chains learnt (they depend on the walk far less than the links do);
- optionally the detector's scores: a detection of score ``s`` is ``f_true(s) / f_false(s)``
  times as likely real as false (``Priors.score_model``, fitted to verified detections,
  :mod:`.evidence`), a factor on every detection the association calls real.

The unknowns are which detections are false alarms, how the others chain into tracks, ``P_D``
and ``λ``.  :func:`reefcensus.aggregate.sampler.gibbs` samples them jointly (exact Gibbs moves
plus an MCMCDA switch move); the abundance of a sample is its number of tracks: the number of
distinct real individuals among the detections, which is what an ecologist counts.  Reported:
mean, mode, the central 95 % interval, the MAP association (exact assignment at the posterior
mean of ``P_D`` and ``λ``) and, for every individual of the MAP, the posterior probability that
its detections are real.  ``P_D``, ``λ``, ``σ²`` or the localisation error may be fixed
instead of learnt.  Model checks: two chains (seeded; the second from every detection an
individual of its own) give R-hat and the effective sample size of the abundance; a
posterior predictive check compares the chosen links beyond their displacement's 95 %
point with replicates from the model; each reason to distrust the interval is a note in
the result.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import numpy as np
import pandas as pd

from reefcensus.aggregate.bayes_chain import _footprint_arrays, _sample
from reefcensus.aggregate.bayes_map import (
    _csr,
    association_score,
    count_tracks,
    link_sum,
    map_component,
    map_sparse,
    map_with_count,
)
from reefcensus.aggregate.bayes_model import (
    MIN_ESS,
    MIN_KEPT_SWEEPS,
    P_DETECT_FINE,
    P_DETECT_GRID,
    WALK_ROUNDS,
    Priors,
    default_model,
    sampler_settings,
    walk_bounds,
)
from reefcensus.aggregate.bayes_result import LabelPosterior
from reefcensus.aggregate.motion import RandomWalkModel
from reefcensus.errors import InputError

__all__ = [
    "MIN_ESS",
    "MIN_KEPT_SWEEPS",
    "P_DETECT_FINE",
    "P_DETECT_GRID",
    "LabelPosterior",
    "Priors",
    "_csr",
    "_footprint_arrays",
    "aggregate_bayes",
    "association_score",
    "count_tracks",
    "default_model",
    "label_posterior",
    "link_sum",
    "map_component",
    "map_sparse",
    "map_with_count",
    "sampler_settings",
    "walk_bounds",
]


def label_posterior(
    det: pd.DataFrame,
    footprints: pd.DataFrame,
    *,
    model: RandomWalkModel,
    priors: Priors = Priors(),  # noqa: B008 (Priors is a frozen dataclass)
    sweeps: int | None = None,
    burn_in: int | None = None,
    horizon_s: float = 600.0,
    n_paths: int | None = None,
    p_simulate: float = 0.01,
    seed: int = 0,
    birth_density: np.ndarray | None = None,
    label: str = "",
    sample: bool = True,
    p_detect_range: tuple[float, float] | None = None,
    walk_plug_in: tuple[float, float] | None = None,
    chains: int = 2,
) -> LabelPosterior:
    """Sample the posterior of one label's detections (``timestamp, x, y``; time-ordered).

    ``sweeps`` (default: 1500 up to 10^4 detections, fewer above, at least 300; the Monte
    Carlo error of a survey's total shrinks as it grows), ``burn_in`` (default a fifth),
    ``n_paths`` simulated paths per missed-detection term (128 up to 10^4 detections, 64
    above).  ``sample=False`` (both parameters fixed in ``priors``) skips the chain: the
    MAP association alone, without an interval.  ``p_detect_range``: the chain draws P_D
    from a fine grid of :data:`P_DETECT_FINE` points over that range instead of the whole
    coarse grid (a large survey's P_D posterior is narrower than the coarse grid's steps);
    should it reach an end of the range in more than 1 % of its sweeps, it is run again on
    the whole grid.

    The walk's σ² and the localisation error are learnt (``priors.learn_sigma2``,
    ``priors.learn_localisation``; the model's values are then the starting points, its
    σ² the centre of the prior's range): pilot chains of a third of the sweeps (at most
    :data:`WALK_ROUNDS`) learn them with the miss terms at the values the previous one
    learnt, until they stay within 25 % (σ²) and 20 % (localisation error) of them; then
    ``chains`` chains (seeded, the first from the MAP association, the others from every
    detection an individual of its own) sample the posterior with the miss terms at that
    plug-in.  ``walk_plug_in``: (σ², localisation error) for the miss terms, no pilots."""
    n = len(det)
    sweeps, burn_in, n_paths = sampler_settings(n, sweeps, burn_in, n_paths)
    if not sample:
        if priors.p_detect is None or priors.false_alarms_per_image is None:
            raise ValueError("sample=False needs P_D and false alarms fixed in priors")
        sweeps = burn_in = 0
    t = det["timestamp"].to_numpy(float)
    x = det["x"].to_numpy(float)
    y = det["y"].to_numpy(float)
    img_t, boxes = _footprint_arrays(footprints)
    learn = np.array(
        [priors.learn_sigma2 and sample, priors.learn_localisation and sample], dtype=np.bool_
    )
    lo_s2, hi_s2 = walk_bounds(model, priors)
    run = dict(
        t=t, x=x, y=y, img_t=img_t, boxes=boxes, det=det, model=model, priors=priors,
        horizon_s=horizon_s, p_simulate=p_simulate, seed=seed, birth_density=birth_density,
        sample=sample, p_detect_range=p_detect_range, learn=learn,
    )  # fmt: skip
    plug = walk_plug_in
    if plug is None:
        plug = (
            float(np.clip(model.sigma2_m2_per_s, lo_s2, hi_s2))
            if learn[0]
            else model.sigma2_m2_per_s,
            float(np.clip(model.localisation_sd_m, *priors.localisation_sd_range_m))
            if learn[1]
            else model.localisation_sd_m,
        )
        if learn.any():
            # pilot chains: the miss terms and the gates at the walk the last one learnt,
            # until it stays put (the chain learns the walk from the links; the miss terms
            # move little with it and are computed at one walk, this plug-in)
            pilot_sweeps = min(sweeps, max(300, sweeps // 3))
            for _ in range(WALK_ROUNDS):
                pilot = _sample(
                    **run,
                    plug=plug,
                    sweeps=pilot_sweeps,
                    burn_in=pilot_sweeps // 5,
                    n_paths=min(n_paths, 32),
                    chains=1,
                )
                if pilot is None:  # the fine P_D range too narrow: the final run sees to it
                    break
                s2_p, loc_p = pilot.sigma2_samples, pilot.localisation_samples
                new = (
                    float(np.median(s2_p)) if s2_p is not None else plug[0],
                    float(np.median(loc_p)) if loc_p is not None else plug[1],
                )
                moved = abs(np.log(new[0] / plug[0])) if learn[0] else 0.0
                moved_loc = abs(np.log(new[1] / plug[1])) if learn[1] else 0.0
                plug = new
                if moved < np.log(1.25) and moved_loc < np.log(1.2):
                    break
    out = _sample(**run, plug=plug, sweeps=sweeps, burn_in=burn_in, n_paths=n_paths, chains=chains)
    if out is None:  # the fine P_D range was too narrow: the whole grid after all
        return label_posterior(
            det,
            footprints,
            model=model,
            priors=priors,
            sweeps=sweeps,
            burn_in=burn_in,
            horizon_s=horizon_s,
            n_paths=n_paths,
            p_simulate=p_simulate,
            seed=seed,
            birth_density=birth_density,
            label=label,
            sample=sample,
            walk_plug_in=plug,
            chains=chains,
        )
    out.label = label
    out.walk_plug_in = plug
    return out


def _priors_record(priors: Priors) -> dict[str, Any]:
    return {
        "p_detect_beta": list(priors.p_detect_beta),
        "false_alarms_gamma": list(priors.false_alarms_gamma),
        "p_detect_fixed": priors.p_detect,
        "false_alarms_fixed": priors.false_alarms_per_image,
        "score_model": None if priors.score_model is None else priors.score_model.record(),
        "sigma2_range_factor": list(priors.sigma2_range_factor) if priors.learn_sigma2 else None,
        "localisation_sd_range_m": list(priors.localisation_sd_range_m)
        if priors.learn_localisation
        else None,
    } | (
        {}
        if priors.density_covariates is None
        else {"density_covariates": priors.density_covariates.record()}
    )


def _fixed_at_pilot(
    given: Priors, model: RandomWalkModel, learnt: LabelPosterior
) -> tuple[Priors, RandomWalkModel]:
    """The priors and walk with everything the pilot chain ``learnt`` fixed at its
    posterior mean (P_D, λ, the habitat's b, ρ, σ² and the localisation error where
    learnt): the MAP alone of a survey without the posterior."""
    used = replace(
        given,
        p_detect=float(learnt.p_detect_samples.mean()),
        false_alarms_per_image=float(learnt.false_alarm_samples.mean()),
        learn_sigma2=False,
        learn_localisation=False,
    )
    if learnt.coefficient_samples is not None:  # the habitat's b: its posterior mean
        used = replace(
            used,
            density_coefficients=tuple(float(v) for v in learnt.coefficient_samples.mean(axis=0)),
        )
    label_model = replace(model, density_per_m2=float(learnt.density_samples.mean()))
    if learnt.sigma2_samples is not None:  # σ² learnt too: its posterior mean
        label_model = replace(label_model, sigma2_m2_per_s=float(learnt.sigma2_samples.mean()))
    if learnt.localisation_samples is not None:
        label_model = replace(
            label_model, localisation_sd_m=float(learnt.localisation_samples.mean())
        )
    return used, label_model


def _tracks(post: LabelPosterior, idx: np.ndarray) -> tuple[list, list, list[float]]:
    """The tracks of the association (false alarms are lone detections: left out): each
    track's detections (the label's rows), its members (``idx``: the table's rows) and its
    probability of being real (its detections' largest)."""
    from reefcensus.aggregate import sampler

    order, ptr = sampler.chain_order(post.successor)
    real = ~post.false_alarm[order[ptr[:-1]]]
    pieces = np.split(order, ptr[1:-1])
    tracks = [p.tolist() for p, r in zip(pieces, real, strict=True) if r]
    members = [idx[p] for p, r in zip(pieces, real, strict=True) if r]
    return tracks, members, np.maximum.reduceat(post.p_real[order], ptr[:-1])[real].tolist()


def _pilot(
    sub: pd.DataFrame,
    footprints: pd.DataFrame,
    *,
    model: RandomWalkModel,
    priors: Priors,
    horizon_s: float,
    seed: int,
    label: str,
    run: bool,
    learn_max: int,
    posterior: bool,
) -> tuple[LabelPosterior | None, tuple[float, float] | None]:
    """Where ``run``: the pilot chain on the first ``learn_max`` detections of a large
    survey's label (or of any label without the posterior) and, with the posterior, the
    P_D range the whole label's chain is sampled on: a fine grid over the values the pilot's
    chain visited and 1.5 coarse steps on either side (its P_D posterior is narrower)."""
    if not run:
        return None, None
    first = sub.iloc[:learn_max]
    t_end = float(first["timestamp"].max()) + horizon_s
    pilot = label_posterior(
        first,
        footprints[footprints["timestamp"] <= t_end],
        model=model,
        priors=priors,
        horizon_s=horizon_s,
        seed=seed,
        label=label,
        chains=1,  # its P_D range and walk are what is wanted, not an R-hat
    )
    if not posterior:
        return pilot, None
    step = float(P_DETECT_GRID[1] - P_DETECT_GRID[0])
    p_range = (
        float(pilot.p_detect_samples.min()) - 1.5 * step,
        float(pilot.p_detect_samples.max()) + 1.5 * step,
    )
    return pilot, p_range


def _one_label(
    sub: pd.DataFrame,
    idx: np.ndarray,
    label: str,
    footprints: pd.DataFrame,
    model: RandomWalkModel,
    given: Priors,
    *,
    sweeps: int | None,
    burn_in: int | None,
    horizon_s: float,
    n_paths: int | None,
    seed: int,
    posterior: bool,
    learn_max: int,
    chains: int,
) -> tuple[list, pd.DataFrame, list[float], pd.DataFrame | None, dict[str, Any], Any]:
    """One label's part of :func:`aggregate_bayes` (its detections ``sub``, rows ``idx`` of
    the table): its pilot chain where needed, its posterior, and ``(members, hypotheses,
    p_real per individual, false alarms rejected (or None), summary, abundance pmf)``."""
    from reefcensus.aggregate.result import HYPOTHESIS_COLUMNS, _hyp_rows

    used = given
    label_model = model
    fixed = given.p_detect is not None and given.false_alarms_per_image is not None
    # the habitat's coefficients are learnt by a chain, even with P_D and λ fixed
    fixed = fixed and given.density_covariates is None
    pilot, p_range = _pilot(
        sub,
        footprints,
        model=model,
        priors=given,
        horizon_s=horizon_s,
        seed=seed,
        label=label,
        run=not fixed and (not posterior or (len(sub) > learn_max and given.p_detect is None)),
        learn_max=learn_max,
        posterior=posterior,
    )
    if not posterior and pilot is not None:
        used, label_model = _fixed_at_pilot(given, model, pilot)
    post = label_posterior(
        sub,
        footprints,
        model=label_model,
        priors=used,
        sweeps=sweeps,
        burn_in=burn_in,
        horizon_s=horizon_s,
        n_paths=n_paths,
        seed=seed,
        label=label,
        sample=posterior,
        p_detect_range=p_range,
        # a large label: the miss terms at the walk its pilot learnt
        walk_plug_in=pilot.walk_plug_in if posterior and pilot is not None else None,
        chains=chains,
    )
    tracks, members, p_real = _tracks(post, idx)
    fa = np.flatnonzero(post.false_alarm)
    alarm = None
    if len(fa):
        alarm = pd.DataFrame(
            {
                "detection_id": sub["detection_id"].to_numpy()[fa],
                "reason": [
                    f"false alarm (posterior MAP; P(real) = {p:.2f})" for p in post.p_real[fa]
                ],
            }
        )
    summary = post.summary()
    summary["priors"] = _priors_record(given)
    hyp = pd.DataFrame(
        _hyp_rows(label, 0, [(post.map_score, tracks)], sub["detection_id"].to_numpy()),
        columns=HYPOTHESIS_COLUMNS,
    )
    return members, hyp, p_real, alarm, summary, post.pmf()


def aggregate_bayes(
    localised: pd.DataFrame,
    *,
    model: RandomWalkModel | None = None,
    footprints: pd.DataFrame | None = None,
    priors: Priors | None = None,
    label_priors: Mapping[str, Priors] | None = None,
    sweeps: int | None = None,
    burn_in: int | None = None,
    horizon_s: float = 600.0,
    n_paths: int | None = None,
    seed: int = 0,
    posterior: bool = True,
    learn_max: int = 20_000,
    chains: int = 2,
) -> Any:
    """Individuals and the abundance posterior of each label (see the module doc).

    ``footprints``: one row per image, ``timestamp, xmin, ymin, xmax, ymax`` (world frame):
    where each image could have seen an animal.  Individuals are the MAP association at the
    posterior mean of ``P_D`` and ``λ``, each with ``p_real`` (the posterior probability that
    its detections are real); detections the MAP calls false alarms go to ``rejected``.

    ``posterior=False`` (for very large surveys): P_D and false alarms are learnt by the chain
    on the first ``learn_max`` detections (in time) only, and the whole survey gets the MAP
    association at those values, without an interval.  With the posterior, a label of more
    than ``learn_max`` detections is sampled on the P_D grid points near those that chain on
    its first ``learn_max`` visited (``p_detect_range`` of :func:`label_posterior`): a tenth
    of the memory of the missed-detection terms at 10^6 detections.

    ``label_priors``: the priors of single labels, in place of ``priors`` for them (e.g. a
    false-alarm prior from each label's verified detections); each label's summary in
    ``meta["labels"]`` records the priors it was given.

    ``chains``: independent chains per label (seeded; R-hat and the effective sample size
    of the abundance need two or more).  Each label's summary has ``abundance_rhat``,
    ``abundance_ess``, ``model_check`` (the posterior predictive check of the links) and
    ``notes``; ``meta["notes"]`` gathers the notes of every label (empty: nothing to
    distrust)."""
    from reefcensus.aggregate.result import (
        _by_label,
        _finish,
        _usable,
    )

    if footprints is None or len(footprints) == 0:
        raise InputError(
            None,
            "the bayes method needs the image footprints (where each image could see an animal)",
            field="footprints",
            expected="a table timestamp, xmin, ymin, xmax, ymax per image (--footprints CSV)",
        )
    model = model or default_model()
    priors = priors or Priors()
    df, rejected = _usable(localised, need_time=True)
    df = df.sort_values("timestamp", kind="stable").reset_index(drop=True)
    per_label = []
    labels: dict[str, dict[str, Any]] = {}
    pmfs = []
    p_real_all: list[float] = []  # per individual, in the order of the members
    alarms: list[pd.DataFrame] = []
    notes: list[str] = []
    for i, (label, idx) in enumerate(_by_label(df)):
        given = (label_priors or {}).get(label, priors)
        members, hyp, p_real, alarm, summary, pmf = _one_label(
            df.iloc[idx].reset_index(drop=True),
            idx,
            label,
            footprints,
            model,
            given,
            sweeps=sweeps,
            burn_in=burn_in,
            horizon_s=horizon_s,
            n_paths=n_paths,
            seed=seed + i,
            posterior=posterior,
            learn_max=learn_max,
            chains=chains,
        )
        p_real_all += p_real
        if alarm is not None:
            alarms.append(alarm)
        if summary.get("notes"):
            notes += [f"{label}: {v}" for v in summary["notes"]]
        labels[label] = summary
        pmfs.append(pmf)
        per_label.append((members, hyp))
    if alarms:
        rejected = pd.concat([rejected, *alarms], ignore_index=True)
    result = _finish(
        df,
        rejected,
        per_label,
        "bayes",
        {
            "labels": labels,
            "sigma2_m2_per_s": model.sigma2_m2_per_s,
            "density_per_m2": model.density_per_m2,
            "localisation_sd_m": model.localisation_sd_m,
            "priors": _priors_record(priors),
            "sweeps": sampler_settings(len(df), sweeps, burn_in, n_paths)[0],
            "chains": chains,
            "seed": seed,
            "notes": notes,
        },
    )
    # individuals come out in the order of the members: the probability that each is real
    result.individuals["p_real"] = p_real_all
    _abundance(result, pmfs, labels, posterior=posterior)
    return result


def _abundance(result: Any, pmfs: list, labels: dict[str, dict[str, Any]], *, posterior: bool):
    """The survey's abundance in ``result.meta`` and ``result.abundance_pmf``: the labels'
    posteriors ``pmfs`` convolved (without the posterior: the MAP's count)."""
    from reefcensus.aggregate.posterior import convolve, summarise

    if pmfs:
        lo, pmf = convolve(pmfs)
        result.meta.update(summarise(lo, pmf))
        cdf = np.cumsum(pmf)
        result.meta["abundance_median"] = int(lo + np.searchsorted(cdf, 0.5))
        result.meta["abundance_map"] = int(sum(v["abundance_map"] for v in labels.values()))
        if not posterior:
            result.meta.update(
                {
                    "abundance_mean": float(result.meta["abundance_map"]),
                    "abundance_mode": None,
                    "abundance_low_95": None,
                    "abundance_high_95": None,
                }
            )
        result.meta["posterior"] = posterior
        result.abundance_pmf = pd.DataFrame(
            {"abundance": lo + np.arange(len(pmf)), "probability": pmf}
        )
    else:  # no usable detection: nobody was seen
        result.meta.update(
            {
                "abundance_mean": 0.0,
                "abundance_mode": 0,
                "abundance_median": 0,
                "abundance_low_95": 0,
                "abundance_high_95": 0,
                "abundance_map": 0,
            }
        )
        result.abundance_pmf = pd.DataFrame({"abundance": [0], "probability": [1.0]})
