// Each wheel's target (dashed) and measured (solid) speed over the last 10 s, rad/s.

const SPAN = 10;  // s

export class WheelPlot {
  constructor(canvas) {
    this.canvas = canvas;
    this.samples = [];  // [stamp, left target, left measured, right target, right measured]
    this.dirty = true;
    new ResizeObserver(() => { this.dirty = true; }).observe(canvas);
    const frame = () => { if (this.dirty) this.draw(); requestAnimationFrame(frame); };
    requestAnimationFrame(frame);
  }

  add(stamp, left, right) {
    this.samples.push([stamp, left.target, left.measured, right.target, right.measured]);
    while (this.samples.length && this.samples[0][0] < stamp - SPAN) this.samples.shift();
    this.dirty = true;
  }

  draw() {
    this.dirty = false;
    const c = this.canvas, dpr = window.devicePixelRatio || 1;
    const { width, height } = c.getBoundingClientRect();
    if (!width || !height) return;
    c.width = Math.round(width * dpr);
    c.height = Math.round(height * dpr);
    const g = c.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    const css = getComputedStyle(document.documentElement);
    const color = (name) => css.getPropertyValue(name).trim();
    g.clearRect(0, 0, width, height);
    const s = this.samples;
    const now = s.length ? s[s.length - 1][0] : 0;
    let top = 1;
    for (const row of s) for (let i = 1; i < 5; i++) top = Math.max(top, Math.abs(row[i]));
    top = Math.ceil(top);
    const panel = height / 2;
    const colors = [color("--accent"), color("--ok")];
    g.font = "11px system-ui, sans-serif";
    ["left wheel", "right wheel"].forEach((label, k) => {
      const y0 = k * panel + panel / 2, scale = (panel / 2 - 6) / top;
      g.strokeStyle = color("--line");
      g.lineWidth = 1;
      g.beginPath(); g.moveTo(0, y0); g.lineTo(width, y0); g.stroke();
      g.fillStyle = color("--muted");
      g.fillText(`${label}  ±${top} rad/s  (dashed: target)`, 4, k * panel + 12);
      for (const [col, dash] of [[1 + 2 * k, [5, 4]], [2 + 2 * k, []]]) {
        g.strokeStyle = colors[k];
        g.setLineDash(dash);
        g.lineWidth = 1.6;
        g.beginPath();
        s.forEach((row, i) => {
          const x = width - ((now - row[0]) / SPAN) * width, y = y0 - row[col] * scale;
          if (i) g.lineTo(x, y); else g.moveTo(x, y);
        });
        g.stroke();
      }
      g.setLineDash([]);
    });
  }
}
