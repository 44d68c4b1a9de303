// A touch and mouse joystick: Pointer Events (one pointer at a time, captured while held).
// Deflection is (x, y) in the unit disc, y up; onchange(null) when released or cancelled.

export class Joystick {
  constructor(pad, knob, onchange) {
    this.pad = pad;
    this.knob = knob;
    this.onchange = onchange;
    this.pointer = null;
    pad.addEventListener("pointerdown", (e) => this.down(e));
    pad.addEventListener("pointermove", (e) => this.move(e));
    for (const type of ["pointerup", "pointercancel", "lostpointercapture"]) {
      pad.addEventListener(type, (e) => { if (e.pointerId === this.pointer) this.release(); });
    }
    pad.addEventListener("contextmenu", (e) => e.preventDefault());
  }

  get held() { return this.pointer !== null; }

  down(e) {
    if (this.pointer !== null) return;
    e.preventDefault();
    this.pointer = e.pointerId;
    this.pad.setPointerCapture(e.pointerId);
    this.pad.classList.add("held");
    this.move(e);
  }

  move(e) {
    if (e.pointerId !== this.pointer) return;
    e.preventDefault();
    const r = this.pad.getBoundingClientRect();
    const half = r.width / 2;
    let x = (e.clientX - (r.left + half)) / half;
    let y = -(e.clientY - (r.top + r.height / 2)) / half;
    const len = Math.hypot(x, y);
    if (len > 1) { x /= len; y /= len; }
    this.knob.style.transform =
      `translate(calc(-50% + ${x * half}px), calc(-50% + ${-y * half}px))`;
    this.onchange({ x, y });
  }

  // Also called from outside: page hidden, socket dropped.
  release() {
    if (this.pointer === null) return;
    const id = this.pointer;
    this.pointer = null;
    if (this.pad.hasPointerCapture(id)) this.pad.releasePointerCapture(id);
    this.pad.classList.remove("held");
    this.knob.style.transform = "translate(-50%, -50%)";
    this.onchange(null);
  }
}
