"""Named test tolerances shared across test files, each with the reason for its size.

Append your own constants (with a one-line reason); do not edit others'.
"""

# --- failure-regime studies (tests/test_study_regimes.py) ------------------------------------------
#: the cap-subtracted floor transfer (exact Gauss rule) against a 500 000-point Fibonacci sum: the sum
#: has a visibility edge, so it converges slowly (measured 1e-5 at 2 M points, ~3e-5 at 500 k)
CAP_TRANSFER_VS_FIBONACCI = 1e-4
#: the ground-truth renderer against the exact pixel reference: 4 standard errors of its own
#: Monte-Carlo noise (estimated from two seeds, itself uncertain by ~1/sqrt(points))
GROUNDTRUTH_SIGMAS = 4.0
#: a bake's transfer is stored as float32: y00 and an open vertex's DC term are exact to ~2e-6 relative
FLOAT32_TRANSFER = 5e-6
#: visible fraction of a vertex from the bake's 256 (quick: 64) cosine-weighted Sobol rays against the
#: analytic one, with a visibility edge through the hemisphere: measured <= 0.016 at 256 rays; 3x that
GRAZING_VISIBLE = 0.05
#: --bands auto on an open convex mesh (shadowed): the truncation error from the decision's own 4096-sample
#: probe bake against the clamped cosine's closed form; the noise energy of bands 6-11 is subtracted as
#: estimated from two halves (itself uncertain by ~30 %): measured 3.0-6.1e-4 of OPEN_NORM (seeds 3-5); 2.5x
BANDS_PROBE_OPEN_ATOL = 1.5e-3
#: study auto (quick and full): the baker's truncation curve (its probe bake) against the measured one
#: (independent rays for the total energy, the reference's bands): measured <= 1.7 % apart; 3x that
BANDS_PROBE_RTOL = 0.05
