/**
 * @file Real spherical-harmonic rotation for the prtbake viewer (an ES module, no dependencies).
 *
 * A port of `prtbake.rotation.sh_rotation(R, n_bands)` with its default method, "ivanic" (the
 * one-rotation path `_single_ivanic` and the coefficient table `_ivanic_table`), of
 * `prtbake.relight.rotate_light` and `prtbake.relight.rotation_matrix`, and of the world → SH
 * frame matrix of `prtbake.frames.sh_frame_matrix` / the background map of
 * `prtbake.render.probe_background`.  Same convention as `docs/conventions.md`: real SH without
 * the Condon–Shortley phase, coefficient index l(l+1)+m, band 1 ∝ (y, z, x), D with
 * eval_sh(R d) = D eval_sh(d), so D @ L turns a light that came from d into one that comes from
 * R d.  Everything is computed in float64.  `tests/test_view_shrot.py` loads this module in
 * headless Chromium (through the viewer page and on a bare page) and compares every function
 * with the Python it ports on seeded random rotations (uniform quaternions, near-identity, 180°
 * turns, reflections, gimbal lock) at 1–5 bands (and 9, 16): agreement to ~1e-15, asserted to
 * 1e-12; it also checks every input error and times shRotation.
 *
 * The recurrence is Ivanic & Ruedenberg, J. Phys. Chem. 100, 6342 (1996), Tables 1 and 2, with
 * the corrections of their errata, J. Phys. Chem. A 102, 9099 (1998), and the one error the
 * errata itself carries fixed: V for m < 0 is P(1, m+1)(1 − δ_{m,−1}) + P(−1, −m−1)√(1 + δ_{m,−1})
 * (the errata prints √(1 − δ_{m,−1})), as in prtbake.rotation and google/spherical-harmonics.
 *
 * Errors: TypeError for an argument of the wrong kind, RangeError for a wrong length or value
 * (non-finite, not orthogonal, bands out of 1..16); each message names the function and argument.
 */

/** Largest band count accepted (the baker's limit). */
export const MAX_BANDS = 16;

/**
 * Largest max|R Rᵀ − I| accepted.  A float64 rotation is orthogonal to ~1e-16 and one rounded to
 * float32 (a Float32Array from the GPU side) to ~1e-7; 1e-6 takes both and rejects any real scale
 * or shear.  (prtbake.rotation uses 1e-9 for float64 and 1e-5 for float32 arrays.)
 */
export const ORTHO_TOL = 1e-6;

// Band 1 is √(3/4π)·(y, z, x): its block is R with rows and columns permuted, D1[i][j] = R[p_i][p_j].
const P1 = [1, 2, 0];

/**
 * @typedef {object} BandTable  the recurrence's constants for one band l ≥ 2
 * @property {Int32Array} start terms of row m + l are start[m + l] … start[m + l + 1] − 1
 * @property {Float64Array} coef f_t(m) of each term
 * @property {Int32Array} row each term's row of the helper P, ((i + 1)(2l − 1) + a + l − 1)(2l + 1)
 * @property {Float64Array} g the column factor g(n), index n + l
 * @property {Float64Array} P scratch for the helper, 3(2l − 1) × (2l + 1)
 * @property {Float64Array} out scratch for the band's block, (2l + 1) × (2l + 1)
 */

/** @type {Map<number, BandTable>} */
const tables = new Map();

/**
 * The recurrence's constants for band l ≥ 2 (built once; the port of `_ivanic_table`).
 *
 * D^l[m][n] = g(n) · Σ_t f_t(m) · P(i_t, a_t(m), n), the terms t of row m being u·U, the two
 * halves of v·V and of w·W (Ivanic & Ruedenberg's Table 2; zero terms left out), and
 * g(n) = 1/√((l+n)(l−n)) for |n| < l, 1/√(2l(2l−1)) for |n| = l.
 *
 * @param {number} l band, ≥ 2
 * @returns {BandTable}
 */
function bandTable(l) {
  let tab = tables.get(l);
  if (tab !== undefined) return tab;
  const w = 2 * l + 1;
  const L = 2 * l - 1;
  const start = [0];
  const coef = [];
  const row = [];
  const put = (f, i, a) => { coef.push(f); row.push(((i + 1) * L + a + l - 1) * w); };
  for (let m = -l; m <= l; m++) {
    const am = Math.abs(m);
    const d0 = m === 0 ? 1 : 0;
    const fu = Math.sqrt((l + m) * (l - m));
    const fv = 0.5 * Math.sqrt((1 + d0) * (l + am - 1) * (l + am)) * (1 - 2 * d0);
    const fw = -0.5 * Math.sqrt(Math.max(0, (l - am - 1) * (l - am))) * (1 - d0);
    if (am < l) put(fu, 0, m); // U
    if (m === 0) { // V
      put(fv, 1, 1);
      put(fv, -1, -1);
    } else if (m > 0) {
      const d1 = m === 1 ? 1 : 0;
      put(fv * Math.sqrt(1 + d1), 1, m - 1);
      if (!d1) put(-fv, -1, -m + 1); // × (1 − δ_{m,1})
    } else {
      const d1 = m === -1 ? 1 : 0;
      if (!d1) put(fv, 1, m + 1); // × (1 − δ_{m,−1})
      put(fv * Math.sqrt(1 + d1), -1, -m - 1); // the errata's own error fixed: √(1 + δ), not √(1 − δ)
    }
    if (am > 0 && am < l - 1) { // W
      if (m > 0) {
        put(fw, 1, m + 1);
        put(fw, -1, -m - 1);
      } else {
        put(fw, 1, m - 1);
        put(-fw, -1, -m + 1);
      }
    }
    start.push(coef.length);
  }
  const g = new Float64Array(w);
  for (let n = -l; n <= l; n++) g[n + l] = 1 / Math.sqrt(Math.abs(n) < l ? (l + n) * (l - n) : 2 * l * (2 * l - 1));
  tab = {
    start: Int32Array.from(start), coef: Float64Array.from(coef), row: Int32Array.from(row), g,
    P: new Float64Array(3 * L * w), out: new Float64Array(w * w),
  };
  tables.set(l, tab);
  return tab;
}

/**
 * Band l's block from band 1 and band l − 1 (Ivanic & Ruedenberg's Tables 1 and 2).
 *
 * First the helper P(i, a, n) = iP^l_{a n} for i ∈ {−1, 0, 1}, |a| < l, |n| ≤ l:
 * D1[i][0] · D^{l−1}[a][n] for |n| < l, and at the edges
 * P(i, a, l) = D1[i][1] D^{l−1}[a][l−1] − D1[i][−1] D^{l−1}[a][−l+1],
 * P(i, a, −l) = D1[i][1] D^{l−1}[a][−l+1] + D1[i][−1] D^{l−1}[a][l−1];
 * then each row m is the sum of its terms' rows of P, times g(n).
 *
 * The result lives in the band's scratch (`bandTable(l).out`): copy it before the next call.
 *
 * @param {Float64Array} D1 band-1 block, 3 × 3 row-major, rows/columns m + 1
 * @param {Float64Array} prev band l − 1, (2l−1) × (2l−1) row-major, rows/columns m + l − 1
 * @param {number} l band, ≥ 2
 * @returns {Float64Array} (2l+1) × (2l+1) row-major, rows/columns m + l
 */
function ivanicBand(D1, prev, l) {
  const { start, coef, row, g, P, out } = bandTable(l);
  const w = 2 * l + 1;
  const L = 2 * l - 1;
  for (let i = 0; i < 3; i++) {
    const cm = D1[3 * i], c0 = D1[3 * i + 1], cp = D1[3 * i + 2];
    for (let a = 0; a < L; a++) {
      const p = a * L;
      const o = (i * L + a) * w;
      const first = prev[p], last = prev[p + L - 1];
      P[o] = cp * first + cm * last;
      for (let n = 1; n < w - 1; n++) P[o + n] = c0 * prev[p + n - 1];
      P[o + w - 1] = cp * last - cm * first;
    }
  }
  for (let m = 0; m < w; m++) {
    const o = m * w;
    for (let n = 0; n < w; n++) out[o + n] = 0;
    for (let t = start[m]; t < start[m + 1]; t++) {
      const f = coef[t], r = row[t];
      for (let n = 0; n < w; n++) out[o + n] += f * P[r + n];
    }
    for (let n = 0; n < w; n++) out[o + n] *= g[n];
  }
  return out;
}

/**
 * Check that R is 9 finite numbers forming an orthogonal matrix; return them and det's sign.
 *
 * @param {ArrayLike<number>} R
 * @param {string} where function name for the messages
 * @returns {{r: number[], sign: number}}
 */
function checkRotation(R, where) {
  if (R === null || typeof R !== "object" || typeof R.length !== "number") {
    throw new TypeError(`${where}: R must be an array of 9 numbers (row-major 3×3), got ${describe(R)}`);
  }
  if (R.length !== 9) {
    throw new RangeError(`${where}: R must have 9 entries (row-major 3×3), got ${R.length}`);
  }
  const r = new Array(9);
  for (let k = 0; k < 9; k++) {
    const x = R[k];
    if (typeof x !== "number") throw new TypeError(`${where}: R[${k}] must be a number, got ${describe(x)}`);
    if (!Number.isFinite(x)) throw new RangeError(`${where}: R[${k}] must be finite, got ${x}`);
    r[k] = x;
  }
  let err = 0;
  for (let i = 0; i < 3; i++) {
    for (let j = i; j < 3; j++) {
      const gij = r[3 * i] * r[3 * j] + r[3 * i + 1] * r[3 * j + 1] + r[3 * i + 2] * r[3 * j + 2];
      err = Math.max(err, Math.abs(gij - (i === j ? 1 : 0)));
    }
  }
  if (!(err <= ORTHO_TOL)) {
    throw new RangeError(`${where}: R is not orthogonal: max|R Rᵀ − I| = ${err.toPrecision(3)} > ${ORTHO_TOL}`);
  }
  const det = r[0] * (r[4] * r[8] - r[5] * r[7]) - r[1] * (r[3] * r[8] - r[5] * r[6])
    + r[2] * (r[3] * r[7] - r[4] * r[6]);
  return { r, sign: det < 0 ? -1 : 1 };
}

/**
 * Check a band count: an integer in 1..MAX_BANDS.
 *
 * @param {number} nBands
 * @param {string} where
 * @returns {number}
 */
function checkBands(nBands, where) {
  if (typeof nBands !== "number" || !Number.isInteger(nBands)) {
    throw new TypeError(`${where}: nBands must be an integer, got ${describe(nBands)}`);
  }
  if (nBands < 1 || nBands > MAX_BANDS) {
    throw new RangeError(`${where}: nBands must be in 1..${MAX_BANDS}, got ${nBands}`);
  }
  return nBands;
}

/** A short description of a bad value for an error message. */
function describe(x) {
  if (x === null) return "null";
  if (Array.isArray(x)) return `an array of length ${x.length}`;
  if (ArrayBuffer.isView(x)) return `a ${x.constructor.name} of length ${x.length}`;
  if (typeof x === "string") return `the string ${JSON.stringify(x.length > 20 ? x.slice(0, 20) + "…" : x)}`;
  if (typeof x === "number") return String(x);
  return typeof x;
}

/**
 * The SH rotation matrix D with eval_sh(R d) = D eval_sh(d) (= prtbake.rotation.sh_rotation).
 *
 * D is block diagonal, band l's (2l+1) × (2l+1) block at rows and columns l² … (l+1)² − 1.
 * A reflection (det R = −1) is handled as prtbake.rotation does: R = −Q with Q proper and, since
 * y_l(−d) = (−1)^l y_l(d), D_l(R) = (−1)^l D_l(Q).
 *
 * @param {ArrayLike<number>} R rotation acting on SH-frame directions, 9 numbers row-major
 *   (an Array, Float32Array or Float64Array), orthogonal to ORTHO_TOL; det ±1
 * @param {number} nBands bands l = 0 … nBands − 1, an integer in 1..16
 * @returns {Float64Array} D, n² × n² row-major (length n⁴), n = nBands
 * @throws {TypeError|RangeError} on a bad R or nBands
 */
export function shRotation(R, nBands) {
  const n = checkBands(nBands, "shRotation");
  const { r, sign } = checkRotation(R, "shRotation");
  const q = sign < 0 ? r.map((x) => -x) : r; // the proper part Q
  const c = n * n;
  const D = new Float64Array(c * c);
  D[0] = 1;
  if (n === 1) return D;
  const D1 = new Float64Array(9);
  for (let i = 0; i < 3; i++) for (let j = 0; j < 3; j++) D1[3 * i + j] = q[3 * P1[i] + P1[j]];
  let prev = D1;
  for (let l = 1; l < n; l++) {
    const blk = l === 1 ? D1 : ivanicBand(D1, prev, l);
    const w = 2 * l + 1;
    const s = sign < 0 && l % 2 ? -1 : 1;
    const o = l * l;
    for (let i = 0; i < w; i++) for (let j = 0; j < w; j++) D[(o + i) * c + o + j] = s * blk[i * w + j];
    prev = blk;
  }
  return D;
}

/**
 * Turned light coefficients D @ L (= prtbake.relight.rotate_light with D = shRotation(R, n)).
 *
 * Only D's diagonal blocks are read (D is block diagonal); the sum is in float64.
 *
 * @param {ArrayLike<number>} D from shRotation(R, nBands), length n⁴
 * @param {ArrayLike<number>} coeffs SH-frame light, n² × 3 row-major (coefficient i, channel k at
 *   3i + k), a Float32Array, Float64Array or Array of finite numbers
 * @param {number} nBands n, an integer in 1..16
 * @returns {Float32Array|Float64Array} a new n² × 3 array: a Float32Array for a Float32Array
 *   coeffs (ready for a uniform), else a Float64Array
 * @throws {TypeError|RangeError} on a bad argument
 */
export function rotateCoeffs(D, coeffs, nBands) {
  const n = checkBands(nBands, "rotateCoeffs");
  const c = n * n;
  for (const [name, a, len] of [["D", D, c * c], ["coeffs", coeffs, 3 * c]]) {
    if (a === null || typeof a !== "object" || typeof a.length !== "number") {
      throw new TypeError(`rotateCoeffs: ${name} must be an array of ${len} numbers, got ${describe(a)}`);
    }
    if (a.length !== len) {
      throw new RangeError(`rotateCoeffs: ${name} must have ${len} entries for nBands = ${n}, got ${a.length}`);
    }
    for (let k = 0; k < len; k++) {
      const x = a[k];
      if (typeof x !== "number") throw new TypeError(`rotateCoeffs: ${name}[${k}] must be a number, got ${describe(x)}`);
      if (!Number.isFinite(x)) throw new RangeError(`rotateCoeffs: ${name}[${k}] must be finite, got ${x}`);
    }
  }
  const out = coeffs instanceof Float32Array ? new Float32Array(3 * c) : new Float64Array(3 * c);
  for (let l = 0; l < n; l++) {
    const lo = l * l;
    const hi = (l + 1) * (l + 1);
    for (let i = lo; i < hi; i++) {
      let s0 = 0, s1 = 0, s2 = 0;
      for (let j = lo; j < hi; j++) {
        const d = D[i * c + j];
        s0 += d * coeffs[3 * j];
        s1 += d * coeffs[3 * j + 1];
        s2 += d * coeffs[3 * j + 2];
      }
      out[3 * i] = s0;
      out[3 * i + 1] = s1;
      out[3 * i + 2] = s2;
    }
  }
  return out;
}

/** 3 × 3 row-major product a @ b. */
function mul3(a, b) {
  const o = new Float64Array(9);
  for (let i = 0; i < 3; i++) {
    for (let j = 0; j < 3; j++) o[3 * i + j] = a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j];
  }
  return o;
}

/**
 * R = Rz(yaw) · Ry(pitch) · Rx(roll), angles in degrees, in the SH frame (yaw turns about the
 * up axis) — prtbake.relight.rotation_matrix (the CLI's --rotate YAW,PITCH,ROLL).
 *
 * @param {number} [yawDeg=0]
 * @param {number} [pitchDeg=0]
 * @param {number} [rollDeg=0]
 * @returns {Float64Array} R, 9 numbers row-major
 * @throws {TypeError|RangeError} when an angle is not a finite number
 */
export function rotationMatrix(yawDeg = 0, pitchDeg = 0, rollDeg = 0) {
  const a = [yawDeg, pitchDeg, rollDeg].map((x, k) => {
    const name = ["yawDeg", "pitchDeg", "rollDeg"][k];
    if (typeof x !== "number") throw new TypeError(`rotationMatrix: ${name} must be a number, got ${describe(x)}`);
    if (!Number.isFinite(x)) throw new RangeError(`rotationMatrix: ${name} must be finite, got ${x}`);
    return x * (Math.PI / 180);
  });
  const [cz, sz] = [Math.cos(a[0]), Math.sin(a[0])];
  const [cy, sy] = [Math.cos(a[1]), Math.sin(a[1])];
  const [cx, sx] = [Math.cos(a[2]), Math.sin(a[2])];
  const Rz = [cz, -sz, 0, sz, cz, 0, 0, 0, 1];
  const Ry = [cy, 0, sy, 0, 1, 0, -sy, 0, cy];
  const Rx = [1, 0, 0, 0, cx, -sx, 0, sx, cx];
  return mul3(mul3(Rz, Ry), Rx);
}

/**
 * P with d_sh = P d_world (docs/conventions.md; prtbake.frames.sh_frame_matrix): for up "y"
 * (x, y, z)_sh = (Z, X, Y)_world, for up "z" the identity.
 *
 * @param {"y"|"z"} up the transfer file's up axis
 * @returns {Float64Array} P, 9 numbers row-major
 * @throws {RangeError} for another up
 */
export function shFrameMatrix(up) {
  if (up === "y") return Float64Array.of(0, 0, 1, 1, 0, 0, 0, 1, 0);
  if (up === "z") return Float64Array.of(1, 0, 0, 0, 1, 0, 0, 0, 1);
  throw new RangeError(`shFrameMatrix: up must be "y" or "z", got ${describe(up)}`);
}

/**
 * M = Rᵀ P: world view direction → the SH-frame direction of the unturned probe image to show
 * there (prtbake.render.probe_background: L'(ω) = L(Rᵀ P ω_world)), so the background turns with
 * the light that shRotation(R) turns.
 *
 * @param {ArrayLike<number>} R the light's rotation (as for shRotation)
 * @param {"y"|"z"} up
 * @returns {Float64Array} M, 9 numbers row-major
 * @throws {TypeError|RangeError} on a bad R or up
 */
export function backgroundMatrix(R, up) {
  const { r } = checkRotation(R, "backgroundMatrix");
  const P = shFrameMatrix(up);
  const Rt = [r[0], r[3], r[6], r[1], r[4], r[7], r[2], r[5], r[8]];
  return mul3(Rt, P);
}

globalThis.prtbakeSH = Object.freeze({
  shRotation, rotateCoeffs, rotationMatrix, shFrameMatrix, backgroundMatrix, MAX_BANDS, ORTHO_TOL,
});
