// The operator deadman's lease: while this page is open and visible it renews the lease
// (POST /api/operator/heartbeat) five times per server timeout (0.5 s → every 100 ms). RUN
// and IDENTIFY need a live lease; when the beats stop (page closed or hidden, network or server
// starved) the control loop stops the motor by itself (fault OPERATOR_LOST). docs/dashboard.md.
//
// The beats come from a dedicated Web Worker (heartbeat_worker.js): its timer and fetch do not
// wait for this page's main thread (plots, a long task, the 3D view). Where workers are not
// available, the page's own timer beats instead.

import { getToken, request } from "./api.js";

const $ = (id) => document.getElementById(id);

export class OperatorHeartbeat {
  constructor({ holder = "dashboard", periodMs = 100 } = {}) {
    this.holder = holder;
    this.periodMs = periodMs; // replaced by timeout_s / 5 from the first answer
    this.lease = null; // the server's last answer (alive, age_s, timeout_s, holder, ...)
    this.sent = 0;
    this.failed = 0;
    this.maxGapMs = 0; // the largest interval between two beats sent while holding
    this.inFlight = false;
    this.timer = null;
    this.worker = null;
    this.token = null;
    this.onChange = null; // (live: boolean) => void, whenever a beat is answered or fails
  }

  // A hidden page does not hold the lease: the e-stop (button and Esc key) must be in front
  // of the operator while the motor moves. The 3D view in a window of its own is this page
  // in its 3D layout (/?view=3d), with the status bar and the e-stop: it holds the lease itself.
  visible() {
    return document.visibilityState !== "hidden";
  }

  start() {
    try {
      this.worker = new Worker(new URL("./heartbeat_worker.js", import.meta.url));
      this.worker.onmessage = (ev) => this.answer(ev.data);
      this.worker.onerror = () => this.fallBack();
      this.sync();
    } catch {
      this.fallBack();
    }
    document.addEventListener("visibilitychange", () => {
      if (this.worker) this.sync();
      else if (this.visible()) this.beat();
    });
    return this;
  }

  sync() {
    this.token = getToken();
    this.worker?.postMessage({ holder: this.holder, token: this.token, hold: this.visible() });
    if (!this.visible()) this.onChange?.(false); // hidden, this page holds no lease
  }

  answer(m) {
    this.sent = m.sent;
    this.failed = m.failed;
    this.maxGapMs = m.maxGapMs;
    this.periodMs = m.periodMs;
    this.lease = m.ok ? m.data : null;
    if (!m.ok) this.lastFailure = { status: m.status, data: m.data }; // for the curious
    if (getToken() !== this.token || m.hold !== this.visible()) this.sync();
    this.render(m.ok);
  }

  fallBack() {
    this.worker?.terminate();
    this.worker = null;
    this.beat();
  }

  // ---- the page's own timer (no worker)
  schedule() {
    clearTimeout(this.timer);
    this.timer = setTimeout(() => this.beat(), this.periodMs);
  }

  async beat() {
    if (this.worker) return;
    if (this.inFlight || !this.visible()) {
      this.schedule();
      return;
    }
    this.inFlight = true;
    this.sent += 1;
    const timeoutMs = Math.max(200, 2 * this.periodMs);
    const res = await request("POST", "/api/operator/heartbeat", { holder: this.holder }, { timeoutMs });
    this.inFlight = false;
    if (res.ok && res.data) {
      this.lease = res.data;
      const t = Number(res.data.timeout_s);
      if (t > 0) this.periodMs = Math.max(20, Math.min(1000, (t * 1000) / 5));
    } else {
      this.failed += 1;
      this.lease = null;
    }
    this.render(res.ok);
    this.schedule();
  }

  render(ok) {
    // a hidden page holds no lease, whatever a beat still in flight when it hid answers
    this.onChange?.(Boolean(ok && this.lease && this.lease.alive !== false && this.visible()));
    const el = $("operator");
    if (!el) return;
    el.textContent = ok ? "live" : "LOST";
    el.classList.toggle("bad", !ok);
  }
}
