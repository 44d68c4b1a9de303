// The console: one WebSocket to robotd (same host and port as this page), the controls that
// send commands on it, and the views that draw what it sends back.
// Relies on nothing that needs a secure context: plain HTTP on a LAN is not one.

import { DEFAULT_MAX_ANGULAR, DEFAULT_MAX_LINEAR, Driver } from "./drive.js";
import { Joystick } from "./joystick.js";
import { MapView } from "./map.js";
import { WheelPlot } from "./plot.js";

const TOKEN_KEY = "robotd-web-token";
const CLOSE_TOKEN = 4401;
const EVENTS_SHOWN = 8;
const KEY_SPEED = 0.5;   // arrow keys: half of the joystick's full scale
const STICK_DEAD = 0.15;  // a gamepad stick drives beyond this deflection
const STICK_REARM = 0.1;  // and, after a stop, again only once back under this, or at rest
const STICK_REST_POLLS = 5;  // inside STICK_DEAD for this many polls (0.5 s: a worn stick's
                             // centre may lie beyond STICK_REARM); a stick wobbling about
                             // STICK_DEAD is no new gesture
const STALE_MS = 1500;       // no message for this long (ticks come at 10 Hz): the socket is
                             // dead though the browser still says open (Wi-Fi lost, no FIN)
const ESTOP_CONFIRM_MS = 1000;  // an E-STOP no tick showed latched within this: said so

const $ = (id) => document.getElementById(id);
const field = (k) => document.querySelector(`#status [data-k="${k}"]`);

function show(k, text, tone) {
  const el = field(k);
  el.textContent = text;
  el.classList.toggle("good", tone === "good");
  el.classList.toggle("bad", tone === "bad");
}

// A link printed by robotd (http://host:port/#token=...) hands the token over once.
function tokenFromLink() {
  const m = /(?:^#|&)token=([^&]+)/.exec(location.hash);
  if (m) {
    localStorage.setItem(TOKEN_KEY, decodeURIComponent(m[1]));
    history.replaceState(null, "", location.pathname + location.search);
  }
}

class Connection {
  constructor(onMessage, onUp, onDown) {
    this.onMessage = onMessage;
    this.onUp = onUp;
    this.onDown = onDown;
    this.ws = null;
    this.welcomed = false;
    this.retry = 0;
    this.timer = null;
    this.heard = 0;  // performance.now() of the last message
    setInterval(() => this.watch(), 250);
  }

  // A socket that carries nothing any more is dropped at once (its close handshake could take
  // minutes on a dead network) and a new one opened: the page never shows a dead link as up.
  watch() {
    const ws = this.ws;
    if (!ws || !this.welcomed || performance.now() - this.heard < STALE_MS) return;
    this.down(ws, 4000, `no message for ${(STALE_MS / 1000).toFixed(1)} s`);
    ws.close();
  }

  down(ws, code, reason) {
    if (this.ws !== ws) return;
    this.ws = null;
    this.welcomed = false;
    this.onDown(code, reason);
    if (code !== CLOSE_TOKEN) {
      this.retry = Math.min(this.retry + 1, 5);
      this.timer = setTimeout(() => this.open(), 1000 * this.retry);
    }
  }

  open() {
    clearTimeout(this.timer);
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    const ws = new WebSocket(`${scheme}://${location.host}/ws`);
    this.ws = ws;
    this.welcomed = false;
    ws.onopen = () => ws.send(JSON.stringify({ type: "hello", token: localStorage.getItem(TOKEN_KEY) }));
    ws.onmessage = (e) => {
      if (this.ws !== ws) return;
      this.heard = performance.now();
      let msg;
      try { msg = JSON.parse(e.data); } catch { return; }
      if (msg.type === "welcome") { this.welcomed = true; this.retry = 0; this.onUp(msg); }
      this.onMessage(msg);
    };
    ws.onclose = (e) => this.down(ws, e.code, e.reason);
  }

  send(msg) {
    if (!this.ws || !this.welcomed || this.ws.readyState !== WebSocket.OPEN) return false;
    this.ws.send(JSON.stringify(msg));
    return true;
  }
}

function addEvent(ev) {
  const li = document.createElement("li");
  const t = document.createElement("time");
  t.textContent = new Date(ev.stamp * 1000).toLocaleTimeString();
  li.append(t, `${ev.kind}: ${ev.text}`);
  const list = $("events");
  list.prepend(li);
  while (list.children.length > EVENTS_SHOWN) list.lastChild.remove();
}

// The e-stop presses of the last tick seen: a release names them, and is refused if someone
// pressed the e-stop again since (this page's release would have undone that press).
let estopPresses = null;

function showStatus(s) {
  $("name").textContent = s.name;
  show("name", s.name);
  show("link", s.link.state, s.link.state === "up" ? "good" : "bad");
  const l = s.loop.lateness;
  // "late" is a tick started more than 20 % of a period after its deadline (counted since start)
  show("lateness", `p50 ${l.p50_ms.toFixed(1)} ms, p99 ${l.p99_ms.toFixed(1)} ms, ${s.loop.late} late`,
       l.p99_ms > 200 * s.loop.period ? "bad" : undefined);
}

function showTick(t, map, plot) {
  map.setPose(t);
  map.setGoal(t.goal);
  plot.add(t.stamp, t.left, t.right);
  show("mode", t.mode);
  const e = t.estop;
  estopPresses = e.presses;
  document.body.classList.toggle("latched", e.latched);
  show("estop", e.latched ? `LATCHED (${e.source || "?"}${e.reason ? ": " + e.reason : ""})` : "released",
       e.latched ? "bad" : "good");
}

function main() {
  tokenFromLink();
  const conn = new Connection(onMessage, onUp, onDown);
  const driver = new Driver((m) => send(m));
  const joystick = new Joystick($("joystick"), $("knob"), (d) => driver.set("joystick", d));
  const map = new MapView($("map"), (goal) => sendOrSay({ type: "goal", ...goal }), (goal) => {
    $("goalbar").hidden = goal === null;
    $("map-hint").hidden = goal !== null;
    if (goal !== null) {
      const heading = goal.theta === null ? "" : `, ${Math.round(goal.theta * 180 / Math.PI)}°`;
      $("goal-text").textContent = `go to (${goal.x.toFixed(2)}, ${goal.y.toFixed(2)}) m${heading}?`;
    }
  });
  const plot = new WheelPlot($("plot"));
  const keys = new Set();
  // After a stop of the page's own (released, hidden, disconnected, latched) a gamepad stick
  // drives again only once it has been back at its centre (STICK_REARM, STICK_REST_POLLS): a
  // new gesture, as for the joystick and the keys.
  let stickArmed = true;
  let stickResting = 0;  // polls in a row inside STICK_DEAD
  // This page sent a cmd_vel or a goal since its last stop: a hidden page owes the robot a
  // stop then, and only then (an idle page's stop would end another source's goal). "sent",
  // then "seen" once a tick shows the robot doing something: an idle tick after that means
  // nothing runs any more (an idle tick before it may predate the command).
  let moved = false;
  let estopSent = null;  // performance.now() of an E-STOP no tick has shown latched yet
  const send = (msg) => {
    const sent = conn.send(msg);
    if (sent && (msg.type === "cmd_vel" || msg.type === "goal")) moved = "sent";
    if (sent && (msg.type === "stop" || msg.type === "estop")) moved = false;
    return sent;
  };

  // The joystick's full scale: the daemon's velocity limits (shown on the pad's dataset); a
  // limit set to none live gives the default scale, as a new page has (it had kept the old).
  function fullScale(limits) {
    driver.maxLinear = limits.max_linear ?? DEFAULT_MAX_LINEAR;
    driver.maxAngular = limits.max_angular ?? DEFAULT_MAX_ANGULAR;
    Object.assign($("joystick").dataset, { maxLinear: driver.maxLinear, maxAngular: driver.maxAngular });
  }

  function onUp(welcome) {
    fullScale(welcome);
    map.geometry = welcome.geometry;
    $("name").textContent = welcome.name;
    show("name", welcome.name);
    show("socket", "connected", "good");
    document.body.classList.remove("offline");
    $("conn").textContent = "connected";
    $("conn").className = "pill on";
    show("verdict", "");  // a verdict of the last socket says nothing of this one
    if ($("token-dialog").open) $("token-dialog").close();
    $("token-again").hidden = true;
  }

  function onDown(code, reason) {
    stopAll("never");
    moved = false;  // the daemon stops a dropped page's motion itself
    estopSent = null;
    show("estop", "unknown", "bad");
    show("mode", "unknown", "bad");  // the last tick's mode is no news of the robot now
    $("conn").textContent = "disconnected";
    $("conn").className = "pill off";
    show("socket", `closed${reason ? ": " + reason : ""} (code ${code})`, "bad");
    show("link", "unknown", "bad");
    document.body.classList.add("offline");
    if (code === CLOSE_TOKEN) {
      $("token-error").textContent = localStorage.getItem(TOKEN_KEY) ? "That token was refused." : "";
      $("token-dialog").showModal();
      $("token-again").hidden = false;  // the dialog dismissed (Esc, back): it had never come back
    }
  }

  function onMessage(msg) {
    if (msg.type === "tick") {
      showTick(msg, map, plot);
      // Latched: let go of every control, so a release (from anywhere) moves nothing until a
      // new gesture; the inbox would take a cmd_vel still streaming then as a new command.
      if (msg.estop.latched) { stopAll("never"); estopSent = null; alarm(null); }
      if (moved && msg.mode !== "idle") moved = "seen";
      else if (moved === "seen" && !driver.active) moved = false;  // idle: nothing of it runs
    }
    else if (msg.type === "status") showStatus(msg.status);
    else if (msg.type === "limits") fullScale(msg);  // a live change: the joystick follows
    else if (msg.type === "event") addEvent(msg.event);
    else if (msg.type === "verdict") {
      show("verdict", `${msg.command} ${msg.accepted ? "accepted" : "refused: " + msg.reason}`,
           msg.accepted ? undefined : "bad");
    } else if (msg.type === "error") show("verdict", `message refused: ${msg.text}`, "bad");
  }

  // Released, hidden, disconnected: nothing of this page keeps the robot moving. One stop,
  // not two: releasing a held joystick already halts the driver when it was the last control.
  // say: "always" (the space bar), "ifMoved" (hidden: this page's own goal ends too), "never"
  // (the socket is gone, the e-stop latched, the window lost focus).
  function stopAll(say = "ifMoved") {
    const wasActive = driver.active;
    keys.clear();
    stickArmed = false;
    driver.set("gamepad", null);
    map.cancel();  // a press on the map half done sends no goal afterwards
    joystick.release();
    if (driver.active) driver.halt();
    else if (!wasActive && say === "always") send({ type: "stop" });
    // "owed": the server keeps it only while no one else commanded the robot since this
    // page's last command (robotctl, another page): what runs then is theirs to stop.
    else if (!wasActive && say === "ifMoved" && moved) send({ type: "stop", owed: true });
  }

  $("token-again").addEventListener("click", () => $("token-dialog").showModal());
  $("token-form").addEventListener("submit", (e) => {
    e.preventDefault();
    localStorage.setItem(TOKEN_KEY, $("token").value.trim());
    $("token").value = "";
    $("token-dialog").close();
    conn.open();
  });

  // An e-stop that did not land is said where a phone shows it, and stays said (a reconnect
  // had wiped it) until a tick shows the robot latched or the alert is tapped.
  const alarm = (text) => {
    $("alert").hidden = text === null;
    $("alert").textContent = text ?? "";
  };
  $("alert").addEventListener("click", () => alarm(null));
  // Not queued while disconnected (it would latch later, by surprise): said instead.
  const sendOrSay = (msg) => {
    const sent = send(msg);
    if (!sent) {
      show("verdict", `${msg.type} NOT SENT: disconnected`, "bad");
      if (msg.type === "estop") alarm("E-STOP NOT SENT: disconnected. Stop the robot another way (tap to dismiss)");
    }
    return sent;
  };
  // Sent is not done: a socket can take it and die. Until a tick shows the latch, unconfirmed.
  const estop = () => { if (sendOrSay({ type: "estop" })) estopSent ??= performance.now(); };
  setInterval(() => {
    if (estopSent !== null && performance.now() - estopSent > ESTOP_CONFIRM_MS) {
      estopSent = null;
      show("verdict", "E-STOP NOT CONFIRMED by the robot: stop it another way", "bad");
      alarm("E-STOP NOT CONFIRMED by the robot: stop it another way (tap to dismiss)");
    }
  }, 250);
  $("estop").addEventListener("pointerdown", estop);   // on touch, before the finger lifts
  $("estop").addEventListener("click", estop);         // and from the keyboard
  $("release").addEventListener("click", () => sendOrSay(
    estopPresses === null ? { type: "release" } : { type: "release", presses: estopPresses }));
  $("goal-go").addEventListener("click", () => map.confirm());
  $("goal-cancel").addEventListener("click", () => map.cancel());
  $("zoom-in").addEventListener("click", () => map.zoom(1.25));
  $("zoom-out").addEventListener("click", () => map.zoom(0.8));
  $("recenter").addEventListener("click", () => map.recenter());

  document.addEventListener("visibilitychange", () => {
    if (document.visibilityState === "hidden") stopAll();
  });
  // Closing a tab hides it first: its stop went out then, unless something drove since.
  window.addEventListener("pagehide",
                          () => stopAll(document.visibilityState !== "hidden" ? "ifMoved" : "never"));
  // Focus gone (Alt-Tab, a dialog): the mouse-up or key-up goes to another window, so every
  // held control lets go here (a goal of the map runs on: the page is still in view).
  window.addEventListener("blur", () => stopAll("never"));

  const arrows = { ArrowUp: [0, 1], ArrowDown: [0, -1], ArrowLeft: [-1, 0], ArrowRight: [1, 0] };
  const keysChanged = () => {
    let x = 0, y = 0;
    for (const k of keys) { x += arrows[k][0]; y += arrows[k][1]; }
    driver.set("keys", keys.size ? { x: x * KEY_SPEED, y: y * KEY_SPEED } : null);
  };
  document.addEventListener("keydown", (e) => {
    if (e.target instanceof HTMLInputElement) return;
    if (e.key in arrows) {
      e.preventDefault();
      // a key's auto-repeat is not a new press: a key held through a stop stays stopped
      if (!e.repeat && !keys.has(e.key)) { keys.add(e.key); keysChanged(); }
    } else if (e.key === " ") { e.preventDefault(); stopAll("always"); }
  });
  document.addEventListener("keyup", (e) => {
    if (keys.delete(e.key)) keysChanged();
  });

  // A gamepad, where the browser offers one: left stick drives, button 1 (B / circle) is E-STOP.
  if (navigator.getGamepads) {
    let polling = null;
    window.addEventListener("gamepadconnected", () => {
      polling ??= setInterval(() => {
        const pad = [...navigator.getGamepads()].find((p) => p && p.connected);
        if (!pad) { clearInterval(polling); polling = null; driver.set("gamepad", null); return; }
        if (pad.buttons[1]?.pressed) estop();
        if (document.visibilityState === "hidden") return;  // hidden: only its E-STOP goes out
        const x = pad.axes[0] ?? 0, y = -(pad.axes[1] ?? 0);
        const deflection = Math.hypot(x, y), deflected = deflection > STICK_DEAD;
        stickResting = deflected ? 0 : stickResting + 1;
        if (deflection < STICK_REARM || stickResting >= STICK_REST_POLLS) stickArmed = true;
        driver.set("gamepad", deflected && stickArmed ? { x, y } : null);
      }, 100);
    });
  }

  conn.open();
}

main();
