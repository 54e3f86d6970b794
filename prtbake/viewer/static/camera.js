// camera.js: the pinhole camera of prtbake.render.Camera and the ways the page moves it.
//
// Owns: the small vector helpers (double precision, plain arrays), a camera's basis and its
// view-projection matrix (viewProj), the checks of a camera set through the hook (checkedCamera),
// orbiting and dollying the eye about the target (orbitEye, dollyEye) and the rule that culls back
// faces by itself (cullBackFaces).  Pure functions: a camera is a plain {eye, target, up, fov}
// object that the caller owns (the view state's `cam`, see viewer.js) and passes in.

const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
const scale = (a, s) => [a[0] * s, a[1] * s, a[2] * s];
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const norm = (a) => Math.hypot(a[0], a[1], a[2]);
const unit = (a) => scale(a, 1 / norm(a));

// rotate v about unit axis k by angle a (radians), Rodrigues
function rotateAbout(v, k, a) {
  const c = Math.cos(a), s = Math.sin(a);
  return add(add(scale(v, c), scale(cross(k, v), s)), scale(k, dot(k, v) * (1 - c)));
}

function cameraBasis(cam) {
  const f = unit(sub(cam.target, cam.eye));
  const r = unit(cross(f, unit(cam.up)));
  const u = cross(r, f);
  return { f, r, u };
}

function checkVec3(v, name) {
  if (!Array.isArray(v) && !(ArrayBuffer.isView(v))) throw new TypeError(`${name} must be 3 numbers`);
  const a = Array.from(v, Number);
  if (a.length !== 3 || !a.every(Number.isFinite)) throw new TypeError(`${name} must be 3 finite numbers, got ${v}`);
  return a;
}

// A copy of a camera, so that the state never shares arrays with scene.json or the caller.
export function copyCamera(cam) {
  return { eye: cam.eye.slice(), target: cam.target.slice(), up: cam.up.slice(), fov: cam.fov };
}

// The camera set through the hook (any of eye, target, up, fov; the others from `current`),
// checked: three finite numbers each, a fov in (0, 179) degrees, an eye away from the target and
// an up not along the view.  Throws TypeError / RangeError naming the bad field.
export function checkedCamera(current, spec = {}) {
  const { eye = current.eye, target = current.target, up = current.up, fov = current.fov } = spec;
  const c = { eye: checkVec3(eye, "eye"), target: checkVec3(target, "target"), up: checkVec3(up, "up"), fov: Number(fov) };
  if (!(c.fov > 0 && c.fov < 179)) throw new RangeError(`fov must be in (0, 179) degrees, got ${fov}`);
  const f = sub(c.target, c.eye);
  if (norm(f) === 0) throw new RangeError("camera eye and target must differ");
  if (norm(cross(unit(f), unit(c.up))) < 1e-9) throw new RangeError("camera up must not be parallel to the view");
  return c;
}

// The GL view-projection matrix (column-major Float32Array) of a w x h canvas, with the near and
// far planes fitted to the mesh's bounding sphere, and the camera's basis (f, r, u) and
// tan(fov / 2) for the background's rays through the pixel centres.
export function viewProj(cam, bounds, w, h) {
  const { f, r, u } = cameraBasis(cam);
  const t = Math.tan((cam.fov * Math.PI) / 360);
  const a = w / h;
  const e = cam.eye;
  const dist = norm(sub(bounds.centre, e));
  const rad = bounds.radius;
  const far = (dist + rad) * 1.02 + 1e-9;
  const near = Math.max((dist - rad) * 0.98, far * 1e-5);
  // view rows (r, u, -f) and a standard GL perspective with the vertical fov
  const V = [[...r, -dot(r, e)], [...u, -dot(u, e)], [...scale(f, -1), dot(f, e)], [0, 0, 0, 1]];
  const Pm = [[1 / (t * a), 0, 0, 0], [0, 1 / t, 0, 0],
              [0, 0, -(far + near) / (far - near), (-2 * far * near) / (far - near)], [0, 0, -1, 0]];
  const out = new Float32Array(16);
  for (let i = 0; i < 4; ++i) {
    for (let j = 0; j < 4; ++j) {
      let s = 0;
      for (let k = 0; k < 4; ++k) s += Pm[i][k] * V[k][j];
      out[j * 4 + i] = s;  // column-major
    }
  }
  return { vp: out, f, r, u, t };
}

// The eye turned about the target: yaw about the camera's up, then pitch about its right axis,
// unless that would bring the view within acos(0.995) ≈ 5.7° of the up axis (the poles).
export function orbitEye(cam, yawDeg, pitchDeg) {
  const up = unit(cam.up);
  let off = sub(cam.eye, cam.target);
  off = rotateAbout(off, up, (yawDeg * Math.PI) / 180);
  const right = unit(cross(unit(scale(off, -1)), up));
  const next = rotateAbout(off, right, (pitchDeg * Math.PI) / 180);
  if (Math.abs(dot(unit(next), up)) < 0.995) off = next;  // stop short of the poles
  return add(cam.target, off);
}

// The eye moved along the view by `factor` of its distance to the target, kept between 0.05 and
// 200 bounding radii of the mesh.
export function dollyEye(cam, factor, radius) {
  const off = sub(cam.eye, cam.target);
  const d = norm(off);
  const nd = Math.min(Math.max(d * factor, radius * 0.05), radius * 200);
  return add(cam.target, scale(off, nd / d));
}

// Back faces of a closed, outward-wound mesh are never visible from outside it: culling them
// (about a fifth of the frame in SwiftShader) changes nothing there.  Auto (setting null): on for a
// closed mesh while the eye is outside its bounding box; true / false (setCull) overrides (an
// open mesh then shows the background through its holes instead of its inside).
export function cullBackFaces(setting, cam, scene) {
  if (setting !== null) return setting;
  if (!scene.closed) return false;
  const e = cam.eye, lo = scene.bounds.lo, hi = scene.bounds.hi;
  const pad = 1e-6 * scene.bounds.radius;
  const inside = [0, 1, 2].every((i) => e[i] >= lo[i] - pad && e[i] <= hi[i] + pad);
  return !inside;
}
