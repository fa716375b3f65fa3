// The status bar: mode, fault with reason and remedy, rig, speed, loop rate and lateness,
// stream health; the e-stop (button and Escape key, focus anywhere) and arm/disarm/reset.
//
// The mode badge follows the samples (25 batches a second), not only the 2 Hz status; an
// e-stop press switches the badge and the banner at once ("ESTOP requested"), and the next
// sample whose mode is ESTOP confirms it. While the stream is down the badge says
// DISCONNECTED and every command but the e-stop is disabled.

import { errorText, estop, post, setEStopUrl } from "./api.js";
import { STALE_AFTER_MS } from "./stream.js";

const $ = (id) => document.getElementById(id);
export const ESTOP_KEY = "Escape";
const ESTOP_CONFIRM_MS = 1500; // no ESTOP sample by then: say so (the hardware stop is the remedy)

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

export function clearToast() {
  const el = $("message");
  clearTimeout(toast.timer);
  el.textContent = "";
  el.className = "message";
}

export class StatusBar {
  constructor(stream) {
    this.stream = stream;
    this.status = null;
    this.modesSeen = [];
    this.estopsRequested = 0; // e-stop presses seen by this page (button or key)
    this.mode = null; // the mode shown: from the newest sample, else the status
    this.estopPending = null; // performance.now() of an e-stop press not yet confirmed
    this.estopTimes = []; // [pressed, shown, confirmed] in ms, for the browser test's figures
    this.connected = false;
    this.operatorLive = false; // this page's operator lease (RUN and IDENTIFY need it)
    // "pointerdown": the e-stop acts on the press, not the release (a click is both)
    $("estop").addEventListener("pointerdown", (ev) => {
      if (ev.button === 0) this.estop("button");
    });
    $("estop").addEventListener("click", (ev) => {
      if (ev.detail === 0) this.estop("button"); // keyboard activation (Enter on the button)
    });
    $("arm").addEventListener("click", () => this.command("arm"));
    $("disarm").addEventListener("click", () => this.command("disarm"));
    $("reset").addEventListener("click", () => this.command("reset"));
    $("bike-reset").addEventListener("click", () => this.command("bike/reset", "reset bike"));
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
    const pressed = performance.now();
    document.dispatchEvent(new Event("countersteer-urgent")); // the charts wait, the badge first
    this.estopsRequested += 1;
    const btn = $("estop");
    btn.classList.add("pressed");
    setTimeout(() => btn.classList.remove("pressed"), 400);
    // Local action first: the operator sees the stop at once; the samples confirm it.
    if (this.mode !== "ESTOP" || this.estopPending !== null) {
      this.estopPending = pressed;
      this.showMode("ESTOP", { pending: true });
      this.showEstopBanner("E-STOP requested — waiting for the console's confirmation");
      const shownAt = performance.now();
      this.estopTimes.push([pressed, shownAt, null]);
      setTimeout(() => {
        if (this.estopPending === pressed) {
          this.showEstopBanner("E-STOP NOT CONFIRMED by the console: use the rig's hardware stop!");
        }
      }, ESTOP_CONFIRM_MS);
    }
    // Retry a few times: an e-stop that did not arrive must not be mistaken for one that did.
    for (let i = 0; i < 3; i += 1) {
      const res = await estop();
      if (res.ok) {
        toast(`E-STOP sent (${source}): ${res.data.message}`, "message-estop");
        return;
      }
      await new Promise((r) => setTimeout(r, 150));
    }
    this.showEstopBanner("E-STOP NOT DELIVERED: backend unreachable. Use the rig's hardware stop!");
    toast("E-STOP NOT DELIVERED: backend unreachable. Use the rig's hardware stop!", "error");
  }

  async command(name, label = name) {
    const res = await post(`/api/${name}`);
    if (res.ok) toast(`${label}: ${res.data.message} → ${res.data.mode}`, "ok");
    else toast(`${label} refused: ${errorText(res)}`, "error");
  }

  // The newest sample's mode (and fault code): the badge follows the loop at the stream's rate.
  fromSample(sample) {
    if (!sample || !sample.mode) return;
    if (this.estopPending !== null) {
      if (sample.mode !== "ESTOP") return; // samples from before the press: keep the local ESTOP
      const last = this.estopTimes.at(-1);
      if (last && last[2] === null) last[2] = performance.now();
      this.estopPending = null;
    }
    if (sample.mode !== this.mode) {
      this.showMode(sample.mode);
      if (sample.mode === "ESTOP" || sample.mode === "FAULT") {
        // the details (reason, remedy) come with the next status; say what is known now
        if (!this.status || !this.status.fault || this.status.mode !== sample.mode) {
          if (sample.mode === "ESTOP") this.showEstopBanner("E-STOP (confirmed by the console)");
          else this.renderFault({ code: sample.fault_code || "FAULT", reason: "details follow…" }, "FAULT");
        }
      } else {
        this.renderFault(null, sample.mode); // IDLE, RUN, IDENTIFY: nothing is latched
      }
      this.enableCommands();
    }
  }

  showMode(mode, { pending = false } = {}) {
    this.mode = mode;
    if (this.modesSeen.at(-1) !== mode) this.modesSeen.push(mode); // transitions, for tests
    const badge = $("mode");
    badge.textContent = mode;
    badge.className = `mode-badge mode-${mode}${pending ? " pending" : ""}`;
    badge.title = pending ? "e-stop requested here; waiting for the console to confirm" : "control mode";
    document.body.dataset.mode = mode;
  }

  showEstopBanner(text) {
    const box = $("fault");
    box.hidden = false;
    box.className = "fault fault-estop";
    $("fault-code").textContent = "ESTOP";
    $("fault-reason").textContent = text;
    $("fault-remedy").textContent = "make the rig safe, then reset";
    $("fault-time").textContent = "";
  }

  // The operator lease, as this page's heartbeat last heard it (OperatorHeartbeat.onChange).
  setOperatorLive(live) {
    if (live === this.operatorLive) return;
    this.operatorLive = live;
    this.enableCommands();
  }

  // Commands need a link and a mode that allows them (the backend checks again anyway); Arm
  // also this page's live operator lease: until its first heartbeat is answered (or after
  // the beats stopped) the console would refuse it (409 no_operator).
  enableCommands() {
    const mode = this.mode;
    const up = this.connected;
    $("arm").disabled = !up || mode !== "IDLE" || !this.operatorLive;
    $("arm").title = this.operatorLive
      ? "IDLE → RUN"
      : "waiting for this page's operator lease (its heartbeat): RUN needs a live operator";
    $("disarm").disabled = !up || !(mode === "RUN" || mode === "IDENTIFY");
    $("reset").disabled = !up || !(mode === "FAULT" || mode === "ESTOP");
    $("bike-reset").disabled = !up;
    document.body.classList.toggle("disconnected", !up);
    // The panels' buttons too; only those disabled here are enabled again here (the panels
    // keep their own rules, e.g. Stop only while recording).
    for (const b of document.querySelectorAll(".panels button")) {
      if (!up && !b.disabled) {
        b.disabled = true;
        b.dataset.linkDisabled = "1";
      } else if (up && b.dataset.linkDisabled) {
        b.disabled = false;
        delete b.dataset.linkDisabled;
      }
    }
  }

  setConnected(up) {
    this.connected = up;
    if (!up) {
      const badge = $("mode");
      badge.textContent = "DISCONNECTED";
      badge.className = "mode-badge mode-DISCONNECTED";
      badge.title = "no link to the console: the mode is unknown";
      this.mode = null;
      document.body.dataset.mode = "DISCONNECTED";
    }
    this.enableCommands();
  }

  update(status) {
    this.status = status;
    setEStopUrl(status.estop_url);
    const mode = status.mode || "—";
    if (this.estopPending !== null && mode === "ESTOP") {
      const last = this.estopTimes.at(-1);
      if (last && last[2] === null) last[2] = performance.now();
      this.estopPending = null;
    }
    if (this.estopPending === null) this.showMode(mode);
    $("rig").textContent = status.rig_kind || "—";
    $("speed").textContent = num(status.speed_m_s, 1, " m/s");
    const tm = status.timing || {};
    $("rate").textContent = num(status.rate_hz, 0, " Hz");
    $("lateness").textContent = `${ms(tm.lateness_p50_s)} / ${ms(tm.lateness_p99_s)} / ${ms(tm.lateness_max_s)}`;
    $("overruns").textContent = tm.overruns == null ? "—" : `${tm.overruns} / ${tm.missed_cycles ?? 0}`;
    $("drive").textContent = status.drive_state || "—";
    this.enableCommands();
    if (this.estopPending === null) this.renderFault(status.fault, mode);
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
    if (s.open !== this.connected) this.setConnected(s.open);
    $("link").textContent = s.open ? "connected" : "down";
    $("age").textContent = age == null ? "—" : `${age.toFixed(0)} ms`;
    $("latency").textContent = s.latencyMs == null ? "—" : `${s.latencyMs.toFixed(0)} ms`;
    $("age").classList.toggle("bad", age != null && age > STALE_AFTER_MS);
  }
}
