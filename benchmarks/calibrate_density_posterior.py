"""Is the habitat density's posterior of b calibrated on surveys as small as the validation's
(issue 31)?  Surveys drawn from the model itself: about 22 animals (Poisson) placed with
density proportional to ``exp(b z)`` on the simulator's habitat fields
(:func:`reefcensus.simulate.habitat.habitat_rasters`, 30 x 30 m, 40 fields x 25 surveys),
every cell seen at one P_D, the association certain; b's exact posterior (a grid; ρ0
integrated out against the Gamma prior of the mean density, Normal(0, 2²) on b) and
whether its central 95 % interval covers b.  Prints the coverage, the mean and the r.m.s. of
``(posterior mean - b) / posterior s.d.``.

    PYTHONPATH=src python benchmarks/calibrate_density_posterior.py [--effect 0.5]
"""

from __future__ import annotations

import argparse

import numpy as np


def main() -> None:
    from reefcensus.aggregate.density import COEFFICIENT_PRIOR_SD
    from reefcensus.simulate.habitat import habitat_rasters

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--effect", type=float, default=0.5)
    parser.add_argument("--animals", type=float, default=22.0)
    args = parser.parse_args()
    b_true, k_mean = args.effect, args.animals
    rng = np.random.default_rng(5)
    axis = np.linspace(-4.0, 6.0, 1001)
    covers, zs = [], []
    for field in range(40):
        hab = habitat_rasters(30.0, 30.0, (b_true,), seed=field)
        z = hab.values[0].ravel()[::7]
        z = (z - z.mean()) / z.std()
        log_m = np.log(np.exp(np.outer(axis, z)).mean(axis=1))
        p = np.exp(b_true * z)
        p /= p.sum()
        for _ in range(25):
            k = rng.poisson(k_mean)
            sum_z = z[rng.choice(len(z), k, p=p)].sum()
            # every cell seen at one P_D: A(b) / M(b) is a constant, so with ρ0 integrated
            # out p(b | ·) ∝ e^{b Σz} M(b)^-K N(b; 0, sd²)
            lp = -0.5 * (axis / COEFFICIENT_PRIOR_SD) ** 2 + axis * sum_z - k * log_m
            w = np.exp(lp - lp.max())
            w /= w.sum()
            lo, hi = np.interp([0.025, 0.975], np.cumsum(w), axis)
            mean = float((w * axis).sum())
            sd = float(np.sqrt((w * (axis - mean) ** 2).sum()))
            covers.append(lo <= b_true <= hi)
            zs.append((mean - b_true) / sd)
    z_arr = np.array(zs)
    print(
        f"b = {b_true:g}, about {k_mean:g} animals: 95 % interval covers b in "
        f"{np.mean(covers):.3f} of {len(covers)} surveys; (mean - b) / s.d.: mean "
        f"{z_arr.mean():+.3f}, r.m.s. {np.sqrt((z_arr**2).mean()):.3f}"
    )


if __name__ == "__main__":
    main()
