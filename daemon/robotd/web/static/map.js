// The map: odometry frame (x right, y up on screen), the pose trail, the robot drawn to its
// size (track, wheel radius), the goal. Tap or click proposes a goal, dragging from that point
// gives its heading; the goal is sent only once confirmed (Go): a swipe meant to scroll the
// page had sent the robot to where the finger landed, and a goal has no deadman.
// The view follows the robot when it nears an edge.
// data-cx, data-cy (m) and data-ppm (CSS pixels per metre) on the canvas tell the view.

const TRAIL_MAX = 4000;
const TRAIL_STEP = 0.01;     // m between stored trail points
const DRAG_MIN_PX = 14;      // shorter drags are taps (free heading)

export class MapView {
  constructor(canvas, onGoal, onProposed) {
    this.canvas = canvas;
    this.onGoal = onGoal;
    this.onProposed = onProposed;  // the goal awaiting Go, or null
    this.view = { cx: 0, cy: 0, ppm: 0 };
    this.pose = null;
    this.goal = null;
    this.trail = [];
    this.geometry = { track: 0.16, radius: 0.033 };
    this.press = null;       // {pointer, x, y (world), px, py, theta}
    this.proposed = null;    // {x, y, theta}: drawn, not sent until confirm()
    this.dirty = true;
    canvas.addEventListener("pointerdown", (e) => this.down(e));
    canvas.addEventListener("pointermove", (e) => this.drag(e));
    canvas.addEventListener("pointerup", (e) => this.up(e));
    // A press that lost its pointer (cancelled, capture lost) sends no goal later.
    for (const type of ["pointercancel", "lostpointercapture"]) {
      canvas.addEventListener(type, (e) => { if (e.pointerId === this.press?.pointer) this.cancel(); });
    }
    new ResizeObserver(() => this.redraw()).observe(canvas);
    const frame = () => { if (this.dirty) this.draw(); requestAnimationFrame(frame); };
    requestAnimationFrame(frame);
  }

  redraw() { this.dirty = true; }

  // Also called from outside: page hidden, socket dropped, e-stop latched.
  cancel() {
    if (this.press) { this.press = null; this.redraw(); }
    this.propose(null);
  }

  propose(goal) {
    if (goal === null && this.proposed === null) return;
    this.proposed = goal;
    this.onProposed(goal);
    this.redraw();
  }

  // Go: the proposed goal is sent.
  confirm() {
    const goal = this.proposed;
    if (goal === null) return;
    this.propose(null);
    this.onGoal(goal);
  }

  zoom(factor) { this.view.ppm = Math.min(2000, Math.max(20, this.view.ppm * factor)); this.redraw(); }

  recenter() {
    if (this.pose) { this.view.cx = this.pose.x; this.view.cy = this.pose.y; }
    this.redraw();
  }

  setPose(p) {
    const last = this.trail[this.trail.length - 1];
    if (!last || Math.hypot(p.x - last[0], p.y - last[1]) >= TRAIL_STEP) {
      this.trail.push([p.x, p.y]);
      if (this.trail.length > TRAIL_MAX) this.trail.splice(0, this.trail.length - TRAIL_MAX);
    }
    this.pose = p;
    const { width, height } = this.canvas.getBoundingClientRect();
    const ppm = this.view.ppm || 1;
    if (Math.abs(p.x - this.view.cx) * ppm > 0.35 * width ||
        Math.abs(p.y - this.view.cy) * ppm > 0.35 * height) this.recenter();
    this.redraw();
  }

  setGoal(goal) { this.goal = goal; this.redraw(); }

  toWorld(e) {
    const r = this.canvas.getBoundingClientRect();
    const { cx, cy, ppm } = this.view;
    return { x: cx + (e.clientX - r.left - r.width / 2) / ppm,
             y: cy - (e.clientY - r.top - r.height / 2) / ppm };
  }

  down(e) {
    if (this.press) return;
    e.preventDefault();
    this.canvas.setPointerCapture(e.pointerId);
    const w = this.toWorld(e);
    this.press = { pointer: e.pointerId, x: w.x, y: w.y, px: e.clientX, py: e.clientY, theta: null };
    this.redraw();
  }

  drag(e) {
    const p = this.press;
    if (!p || e.pointerId !== p.pointer) return;
    const dx = e.clientX - p.px, dy = e.clientY - p.py;
    p.theta = Math.hypot(dx, dy) >= DRAG_MIN_PX ? Math.atan2(-dy, dx) : null;
    this.redraw();
  }

  up(e) {
    const p = this.press;
    if (!p || e.pointerId !== p.pointer) return;
    this.drag(e);
    this.press = null;
    this.propose({ x: p.x, y: p.y, theta: p.theta });
  }

  draw() {
    this.dirty = false;
    const c = this.canvas, dpr = window.devicePixelRatio || 1;
    const { width, height } = c.getBoundingClientRect();
    if (!width || !height) return;
    if (c.width !== Math.round(width * dpr) || c.height !== Math.round(height * dpr)) {
      c.width = Math.round(width * dpr);
      c.height = Math.round(height * dpr);
    }
    if (!this.view.ppm) this.view.ppm = Math.min(width, height) / 2.5;  // 2.5 m across
    const { cx, cy, ppm } = this.view;
    Object.assign(c.dataset, { cx: cx.toFixed(4), cy: cy.toFixed(4), ppm: ppm.toFixed(3) });
    const g = c.getContext("2d");
    const css = getComputedStyle(document.documentElement);
    const color = (name) => css.getPropertyValue(name).trim();
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.fillStyle = color("--card");
    g.fillRect(0, 0, width, height);
    // world -> CSS pixels
    g.save();
    g.translate(width / 2, height / 2);
    g.scale(ppm, -ppm);
    g.translate(-cx, -cy);
    const px = 1 / ppm;
    this.grid(g, cx, cy, width / ppm, height / ppm, px, color("--line"));
    if (this.trail.length > 1) {
      g.strokeStyle = color("--accent");
      g.globalAlpha = 0.6;
      g.lineWidth = 2 * px;
      g.beginPath();
      this.trail.forEach(([x, y], i) => (i ? g.lineTo(x, y) : g.moveTo(x, y)));
      g.stroke();
      g.globalAlpha = 1;
    }
    if (this.goal) this.marker(g, this.goal.x, this.goal.y, this.goal.theta, px, color("--ok"));
    const pending = this.press || this.proposed;
    if (pending) this.marker(g, pending.x, pending.y, pending.theta, px, color("--warn"));
    if (this.pose) this.robot(g, this.pose, px, color("--fg"), color("--accent"));
    g.restore();
  }

  grid(g, cx, cy, w, h, px, line) {
    const step = w > 8 ? 1 : 0.5;
    g.strokeStyle = line;
    g.lineWidth = px;
    g.beginPath();
    for (let x = Math.floor((cx - w / 2) / step) * step; x <= cx + w / 2; x += step) {
      g.moveTo(x, cy - h / 2); g.lineTo(x, cy + h / 2);
    }
    for (let y = Math.floor((cy - h / 2) / step) * step; y <= cy + h / 2; y += step) {
      g.moveTo(cx - w / 2, y); g.lineTo(cx + w / 2, y);
    }
    g.stroke();
    g.lineWidth = 2 * px;   // the odom frame's axes: x red, y green
    g.strokeStyle = "#d33"; g.beginPath(); g.moveTo(0, 0); g.lineTo(0.2, 0); g.stroke();
    g.strokeStyle = "#2a2"; g.beginPath(); g.moveTo(0, 0); g.lineTo(0, 0.2); g.stroke();
  }

  marker(g, x, y, theta, px, color) {
    g.strokeStyle = g.fillStyle = color;
    g.lineWidth = 2 * px;
    g.beginPath(); g.arc(x, y, 10 * px, 0, 2 * Math.PI); g.stroke();
    g.beginPath(); g.arc(x, y, 3 * px, 0, 2 * Math.PI); g.fill();
    if (theta !== null && theta !== undefined) {
      g.beginPath(); g.moveTo(x, y);
      g.lineTo(x + 28 * px * Math.cos(theta), y + 28 * px * Math.sin(theta)); g.stroke();
    }
  }

  robot(g, pose, px, fg, accent) {
    const { track, radius } = this.geometry;
    g.save();
    g.translate(pose.x, pose.y);
    g.rotate(pose.theta);
    const half = track / 2;
    g.fillStyle = accent;
    g.globalAlpha = 0.25;
    g.beginPath(); g.arc(0, 0, half * 1.1, 0, 2 * Math.PI); g.fill();
    g.globalAlpha = 1;
    g.fillStyle = fg;       // wheels: diameter 2r, at +-track/2
    const tyre = Math.max(radius * 0.6, 3 * px);
    g.fillRect(-radius, half - tyre / 2, 2 * radius, tyre);
    g.fillRect(-radius, -half - tyre / 2, 2 * radius, tyre);
    g.strokeStyle = fg;     // heading
    g.lineWidth = 2 * px;
    g.beginPath(); g.moveTo(0, 0); g.lineTo(half * 1.4, 0); g.stroke();
    g.restore();
  }
}
