// The operator deadman's lease: while this page is open and visible it renews the lease
// (POST /api/operator/heartbeat) every quarter of the server's timeout. RUN and IDENTIFY need
// a live lease; when the beats stop (page closed or hidden, network or server starved) the
// control loop stops the motor by itself (fault OPERATOR_LOST). docs/dashboard.md.

import { request } from "./api.js";

const $ = (id) => document.getElementById(id);

export class OperatorHeartbeat {
  constructor({ holder = "dashboard", periodMs = 125 } = {}) {
    this.holder = holder;
    this.periodMs = periodMs; // replaced by timeout_s / 4 from the first answer
    this.lease = null; // the server's last answer (alive, age_s, timeout_s, holder, ...)
    this.sent = 0;
    this.failed = 0;
    this.inFlight = false;
    this.timer = null;
  }

  start() {
    this.beat();
    // a hidden page does not hold the lease (browsers throttle its timers to >= 1 s anyway):
    // the e-stop must be in front of the operator while the motor moves
    document.addEventListener("visibilitychange", () => {
      if (document.visibilityState === "visible") this.beat();
    });
    return this;
  }

  schedule() {
    clearTimeout(this.timer);
    this.timer = setTimeout(() => this.beat(), this.periodMs);
  }

  async beat() {
    if (this.inFlight || document.visibilityState === "hidden") {
      this.schedule();
      return;
    }
    this.inFlight = true;
    this.sent += 1;
    // a beat later than the timeout is useless: never wait longer for its answer
    const timeoutMs = Math.max(200, 2 * this.periodMs);
    const res = await request("POST", "/api/operator/heartbeat", { holder: this.holder }, { timeoutMs });
    this.inFlight = false;
    if (res.ok && res.data) {
      this.lease = res.data;
      const t = Number(res.data.timeout_s);
      if (t > 0) this.periodMs = Math.max(20, Math.min(1000, (t * 1000) / 4));
    } else {
      this.failed += 1;
      this.lease = null;
    }
    this.render(res.ok);
    this.schedule();
  }

  render(ok) {
    const el = $("operator");
    if (!el) return;
    el.textContent = ok ? "live" : "LOST";
    el.classList.toggle("bad", !ok);
  }
}
