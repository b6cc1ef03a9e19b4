"""The README's Monte Carlo figures of the pointing-uncertainty maps (not a unit test).

    python benchmarks/pointing_montecarlo.py [--lab-trials 5000] [--sky-trials 1000]

Lab: the paper preset, σ 0.04 px, seeds 0 .. T-1, LM from the truth.  Sky: 5 images x 24
stars, σ 0.15 px, the q1 model with a truth that has no other terms, and the full model
(q1, q2, p1, p2) with simulate_sky's default truth at σ 0.15 and 0.05 px.  Prints
:meth:`starcal.experiments.pointing.PointingCheck.summary` of each.
"""

from __future__ import annotations

import argparse

from starcal.experiments.pointing import lab_trials, sky_trials


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--lab-trials", type=int, default=5000)
    ap.add_argument("--sky-trials", type=int, default=1000)
    a = ap.parse_args()
    print(f"lab, paper preset, σ 0.04 px, 197 positions, seeds 0-{a.lab_trials - 1}")
    print(lab_trials(a.lab_trials, noise_px=0.04).summary(), flush=True)
    for terms, noise, truth in ((("q1",), 0.15, None), (("q1", "q2", "p1", "p2"), 0.15, {}),
                                (("q1", "q2", "p1", "p2"), 0.05, {})):
        print(f"\nsky, 5 images x 24 stars, σ {noise:g} px, model f,u0,v0,{','.join(terms)}"
              f" ({'truth without other terms' if truth is None else 'default truth'}), "
              f"seeds 0-{a.sky_trials - 1}")
        print(sky_trials(a.sky_trials, noise_px=noise, distortion=terms, truth=truth).summary(),
              flush=True)


if __name__ == "__main__":
    main()
