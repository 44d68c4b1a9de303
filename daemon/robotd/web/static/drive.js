// What the page asks the robot to do: one 10 Hz cmd_vel stream while any control is held
// (joystick, arrow keys, gamepad stick), one stop when the last one lets go.

const PERIOD_MS = 100;
const DEAD_ZONE = 0.08;
// Full deflection while the daemon's velocity limit is none (null): not "unlimited".
export const DEFAULT_MAX_LINEAR = 0.3;   // m/s
export const DEFAULT_MAX_ANGULAR = 2.0;  // rad/s

export class Driver {
  constructor(send) {
    this.send = send;          // (message) => bool (false when the socket is not open)
    this.inputs = new Map();   // control name -> {x, y} deflection, y forward
    this.maxLinear = DEFAULT_MAX_LINEAR;  // replaced by the daemon's limits at welcome
    this.maxAngular = DEFAULT_MAX_ANGULAR;
    this.timer = null;
  }

  set(name, deflection) {
    if (deflection === null) this.inputs.delete(name);
    else this.inputs.set(name, deflection);
    if (this.inputs.size && this.timer === null) {
      this.tick();
      this.timer = setInterval(() => this.tick(), PERIOD_MS);
    } else if (!this.inputs.size && this.timer !== null) {
      this.halt();
    }
  }

  get active() { return this.timer !== null; }

  command() {
    let x = 0, y = 0;
    for (const d of this.inputs.values()) { x += d.x; y += d.y; }
    x = Math.max(-1, Math.min(1, x));
    y = Math.max(-1, Math.min(1, y));
    const shape = (v) => (Math.abs(v) < DEAD_ZONE ? 0 : v);
    return { linear: shape(y) * this.maxLinear, angular: -shape(x) * this.maxAngular };
  }

  tick() {
    const { linear, angular } = this.command();
    this.send({ type: "cmd_vel", linear, angular });
  }

  // Every control released, the page hidden or the socket gone: stop streaming, say stop.
  halt() {
    this.inputs.clear();
    if (this.timer !== null) clearInterval(this.timer);
    this.timer = null;
    this.send({ type: "stop" });
  }
}
