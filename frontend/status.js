// The status bar: mode, fault with reason and remedy, rig, speed, loop rate and lateness,
// stream health; the e-stop (button and Escape key, focus anywhere) and arm/disarm/reset.

import { errorText, estop, post, setEStopUrl } from "./api.js";
import { STALE_AFTER_MS } from "./stream.js";

const $ = (id) => document.getElementById(id);
export const ESTOP_KEY = "Escape";

const num = (v, digits, unit = "") => (v == null ? "—" : `${Number(v).toFixed(digits)}${unit}`);
const ms = (s) => (s == null ? "—" : `${(s * 1000).toFixed(1)} ms`);

export function toast(text, kind = "info") {
  const el = $("message");
  el.textContent = text;
  el.className = `message ${kind}`;
  el.dataset.at = String(Date.now());
  clearTimeout(toast.timer);
  toast.timer = setTimeout(() => {
    el.textContent = "";
    el.className = "message";
  }, 8000);
}

export class StatusBar {
  constructor(stream) {
    this.stream = stream;
    this.status = null;
    this.modesSeen = [];
    this.estopsRequested = 0; // e-stop presses seen by this page (button or key)
    $("estop").addEventListener("click", () => this.estop("button"));
    $("arm").addEventListener("click", () => this.command("arm"));
    $("disarm").addEventListener("click", () => this.command("disarm"));
    $("reset").addEventListener("click", () => this.command("reset"));
    // Capture phase on window: the e-stop key works whatever element has the focus, and no
    // field or widget can swallow it first.
    window.addEventListener(
      "keydown",
      (ev) => {
        if (ev.key === ESTOP_KEY) {
          ev.preventDefault();
          ev.stopPropagation();
          if (!ev.repeat) this.estop("key");
        }
      },
      { capture: true },
    );
    setInterval(() => this.renderStream(), 100);
  }

  async estop(source) {
    this.estopsRequested += 1;
    const btn = $("estop");
    btn.classList.add("pressed");
    setTimeout(() => btn.classList.remove("pressed"), 400);
    // Retry a few times: an e-stop that did not arrive must not be mistaken for one that did.
    for (let i = 0; i < 3; i += 1) {
      const res = await estop();
      if (res.ok) {
        toast(`E-STOP sent (${source}): ${res.data.message}`, "message-estop");
        return;
      }
      await new Promise((r) => setTimeout(r, 150));
    }
    toast("E-STOP NOT DELIVERED: backend unreachable. Use the rig's hardware stop!", "error");
  }

  async command(name) {
    const res = await post(`/api/${name}`);
    if (res.ok) toast(`${name}: ${res.data.message} → ${res.data.mode}`, "ok");
    else toast(`${name} refused: ${errorText(res)}`, "error");
  }

  update(status) {
    this.status = status;
    setEStopUrl(status.estop_url);
    const mode = status.mode || "—";
    if (this.modesSeen.at(-1) !== mode) this.modesSeen.push(mode); // transitions, for tests
    const badge = $("mode");
    badge.textContent = mode;
    badge.className = `mode-badge mode-${mode}`;
    document.body.dataset.mode = mode;
    $("rig").textContent = status.rig_kind || "—";
    $("speed").textContent = num(status.speed_m_s, 1, " m/s");
    const tm = status.timing || {};
    $("rate").textContent = num(status.rate_hz, 0, " Hz");
    $("lateness").textContent = `${ms(tm.lateness_p50_s)} / ${ms(tm.lateness_p99_s)} / ${ms(tm.lateness_max_s)}`;
    $("overruns").textContent = tm.overruns == null ? "—" : `${tm.overruns} / ${tm.missed_cycles ?? 0}`;
    $("drive").textContent = status.drive_state || "—";
    // Only the buttons that apply in this mode are enabled; the backend checks again anyway.
    $("arm").disabled = mode !== "IDLE";
    $("disarm").disabled = !(mode === "RUN" || mode === "IDENTIFY");
    $("reset").disabled = !(mode === "FAULT" || mode === "ESTOP");
    this.renderFault(status.fault, mode);
  }

  renderFault(fault, mode) {
    const box = $("fault");
    if (!fault) {
      box.hidden = true;
      return;
    }
    box.hidden = false;
    box.className = mode === "ESTOP" || fault.code === "ESTOP" ? "fault fault-estop" : "fault";
    $("fault-code").textContent = fault.code;
    $("fault-reason").textContent = fault.reason || "";
    $("fault-remedy").textContent = fault.remedy || "";
    $("fault-time").textContent =
      fault.time_s == null ? "" : `at t = ${Number(fault.time_s).toFixed(2)} s (was ${fault.mode_before ?? "?"})`;
  }

  renderStream() {
    const s = this.stream;
    const now = performance.now();
    const stale = s.isStale(now);
    const age = s.ageMs(now);
    const staleEl = $("stale");
    staleEl.hidden = !stale;
    staleEl.textContent = !s.open
      ? "STALE: disconnected, reconnecting…"
      : age == null
        ? "STALE: no data yet"
        : `STALE: no data for ${(age / 1000).toFixed(1)} s`;
    document.body.classList.toggle("stale", stale);
    $("link").textContent = s.open ? "connected" : "down";
    $("age").textContent = age == null ? "—" : `${age.toFixed(0)} ms`;
    $("latency").textContent = s.latencyMs == null ? "—" : `${s.latencyMs.toFixed(0)} ms`;
    $("age").classList.toggle("bad", age != null && age > STALE_AFTER_MS);
  }
}
