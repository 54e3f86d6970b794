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

# --- the browser viewer against `prtbake render` (tests/test_view_browser.py) ---------------------------
#: edge mask: neighbouring reference pixels whose hit depths differ by more than this fraction of the
#: depth are an occlusion edge (where rasterisation and the ray through the pixel centre may differ)
VIEWER_EDGE_DEPTH_REL = 0.02
#: |page − `prtbake render` PNG| in 8-bit sRGB levels off the edges (tests/test_view_browser.py): the
#: page computes in float32 on the GPU what render computes in float64, so a value near a rounding
#: boundary of the 8-bit quantisation may land one level away.  Measured over 4 configurations (grey
#: and coloured transfers, image and analytic light, aces/reinhard/clip): mean <= 0.007, p99 0,
#: max 3 (one pixel).  Mean 0.05, p99 1 and max 8 leave that margin while a wrong pixel mapping,
#: tone map, sRGB curve or rotation (tens of levels on thousands of pixels) fails at once.
VIEWER_MEAN_8BIT = 0.05
VIEWER_P99_8BIT = 1
VIEWER_MAX_8BIT = 8
#: turning the sky by (150, 25, -10) degrees changes the mesh pixels by 26.6 levels on average
#: (measured); 5 is far above the page-vs-render error (0.007) and far below the change
VIEWER_MOVED_8BIT = 5.0
#: the GPU's per-vertex radiance against prtbake.relight (float64), relative to max |B|: the rotated
#: light goes to the GPU as float32 and the dot product of up to 81 terms runs in float32
#: (~6e-8 relative each): measured <= 3.1e-7 (9 bands), 1.2e-7 (4 bands); 10x the worst.  A float32
#: step in the rotation itself or a coefficient in the wrong slot is >= 1e-4.
VIEWER_RADIANCE_RTOL = 3e-6
#: a glossy mode's per-vertex lobe (the moving-camera frames) against the float64 sum, relative to the
#: largest radiance: float32 throughout — the view and reflected directions normalised (a few 6e-8
#: roundings each), the SH recurrence to 4 bands (each y ~ 10 roundings), 16 products a channel of
#: L_in that was itself a float32 sum of 16 terms in JavaScript's float64 then stored as float32:
#: ~50 roundings of terms no larger than a few times the result, so ~1e-5 at worst (measured 1.7e-7 on
#: the sphere on a floor); the wrong
#: reflection (the view vector not mirrored) or a coefficient in the wrong slot is >= 1e-2
VIEWER_GLOSSY_VERTEX_RTOL = 2e-5
#: the page's two ways to the same pixels (forward while the camera moves, the hit buffer once it is
#: still) interpolate in different float32 orders: measured identical (0 pixels differ, SwiftShader);
#: one level allows another rasteriser's rounding, a wrong vertex or corner is tens of levels
VIEWER_PATHS_8BIT = 1
#: the coarse proxy drawn while the camera moves (vertex clustering to <= 12 000 faces) against
#: the exact frame (lod.js): mean |coarse − exact| in 8-bit sRGB levels over the pixels either mesh covers.  It is
#: the level of detail's own error (crevices and silhouettes simplified), not a rounding: measured 8.1 on
#: the 81 920-face rock at 320 × 240 (tests/test_view_browser.py), 4.8 on the bunny at 640 × 480; 1.5x
#: the rock's.  A loose bound (it catches a blank or misplaced proxy frame); the exact check is the next.
VIEWER_LOD_MEAN_8BIT = 12.0
#: the proxy frame against `prtbake render` of the proxy mesh: the mean and p99 bounds above hold, but
#: clustering folds faces onto each other (overlaps with no depth jump for the edge mask, presumably),
#: where rasteriser and ray may pick different faces: pixels off the edges above VIEWER_MAX_8BIT,
#: measured 1 of ~17 000 mesh pixels on the rock; 5 allowed
VIEWER_LOD_FOLD_PIXELS = 5
