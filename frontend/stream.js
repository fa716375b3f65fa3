// The live telemetry stream: WS /api/stream, reconnecting with backoff, with the bookkeeping
// behind "STALE", "age" and "latency" (definitions in docs/dashboard.md).

import { get } from "./api.js";

export const STALE_AFTER_MS = 500; // no sample for longer than this: the data shown is stale
const BACKOFF_MIN_MS = 250;
const BACKOFF_MAX_MS = 5000;
const LATENCY_WINDOW_MS = 10000; // d_min is the fastest delivery seen over this window
const MAX_CATCHUP_SAMPLES = 6000; // on reconnect, ask the ring for at most this many old samples

export class Stream {
  constructor({ decimation = 2, onSamples, onStatus, onReset, onConnection, onEvents }) {
    this.decimation = decimation;
    this.onSamples = onSamples;
    this.onEvents = onEvents;
    this.onStatus = onStatus;
    this.onReset = onReset; // the backend restarted: seq/time started again
    this.onConnection = onConnection;
    this.ws = null;
    this.open = false;
    this.attempt = 0;
    this.lastSeq = null;
    this.lastTime = null;
    this.lastArrival = null; // performance.now() of the last samples message with samples
    this.delays = []; // [arrival_ms, (arrival − sample time) in ms] for the latency estimate
    this.latencyMs = null;
    this.reconnects = 0;
    this.gapTotal = 0;
    this.stopped = false;
  }

  start() {
    this.stopped = false;
    this.connect();
  }

  stop() {
    this.stopped = true;
    if (this.ws) this.ws.close();
  }

  // Data is stale when the socket is down or no sample arrived within STALE_AFTER_MS.
  isStale(now = performance.now()) {
    return !this.open || this.lastArrival === null || now - this.lastArrival > STALE_AFTER_MS;
  }

  ageMs(now = performance.now()) {
    return this.lastArrival === null ? null : now - this.lastArrival;
  }

  async connect() {
    if (this.stopped) return;
    // After a short drop, ask for what we missed (since=lastSeq). If the backend restarted,
    // its seq is below ours: start afresh rather than wait for seq to catch up.
    let since = null;
    if (this.lastSeq !== null) {
      const st = await get("/api/status");
      if (st.ok && typeof st.data.seq === "number") {
        if (st.data.seq < this.lastSeq) this.reset("backend restarted");
        else if (st.data.seq - this.lastSeq <= MAX_CATCHUP_SAMPLES) since = this.lastSeq;
      }
    }
    if (this.stopped) return;
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    let url = `${proto}//${location.host}/api/stream?decimation=${this.decimation}`;
    if (since !== null) url += `&since=${since}`;
    const ws = new WebSocket(url);
    this.ws = ws;
    ws.onopen = () => {
      this.open = true;
      this.onConnection?.(true);
    };
    ws.onmessage = (ev) => this.handle(ev.data);
    ws.onclose = () => {
      const wasOpen = this.open;
      this.open = false;
      this.ws = null;
      if (wasOpen) this.onConnection?.(false);
      this.scheduleReconnect();
    };
    ws.onerror = () => {}; // onclose follows and reconnects
  }

  scheduleReconnect() {
    if (this.stopped) return;
    const base = Math.min(BACKOFF_MAX_MS, BACKOFF_MIN_MS * 2 ** this.attempt);
    const delay = base * (0.75 + 0.5 * Math.random()); // jitter: many tabs do not retry in step
    this.attempt += 1;
    this.reconnects += 1;
    setTimeout(() => this.connect(), delay);
  }

  // Before the first connect: the samples already fetched (backfill) count as received, so
  // the stream asks for what follows them (since=) and nothing is fetched twice.
  resumeAfter(seq, timeS) {
    this.lastSeq = seq;
    this.lastTime = timeS;
  }

  reset(why) {
    this.lastSeq = null;
    this.lastTime = null;
    this.delays = [];
    this.latencyMs = null;
    this.onReset?.(why);
  }

  handle(text) {
    let msg;
    try {
      msg = JSON.parse(text);
    } catch {
      return;
    }
    this.attempt = 0; // the link works: next drop starts the backoff from the bottom
    if (msg.type === "status") {
      this.onStatus?.(msg);
      return;
    }
    if (msg.type === "events") {
      this.onEvents?.(msg.events || []);
      return;
    }
    if (msg.type !== "samples") return;
    const samples = msg.samples || [];
    if (msg.gap) this.gapTotal += msg.gap;
    if (!samples.length) return;
    const first = samples[0];
    if (
      this.lastSeq !== null &&
      (first.seq <= this.lastSeq - this.decimation || first.time_s < this.lastTime)
    ) {
      this.reset("backend restarted");
    }
    const now = performance.now();
    this.lastArrival = now;
    const newest = samples[samples.length - 1];
    this.lastSeq = newest.seq;
    this.lastTime = newest.time_s;
    this.trackLatency(now, newest.time_s);
    this.onSamples?.(samples, { gap: msg.gap || 0 });
  }

  // The browser and control clocks are not synchronised, so one-way delay cannot be measured.
  // d = arrival − sample time differs from the true delay by a constant offset; its minimum over
  // the last 10 s is the fastest delivery seen. latency = median over the last second of
  // (d − d_min): how much later than that fastest delivery samples arrive now (batching,
  // queueing, network, a busy browser).
  trackLatency(nowMs, sampleTimeS) {
    const d = nowMs - sampleTimeS * 1000;
    this.delays.push([nowMs, d]);
    while (this.delays.length && nowMs - this.delays[0][0] > LATENCY_WINDOW_MS) this.delays.shift();
    let dMin = Infinity;
    for (const [, v] of this.delays) dMin = Math.min(dMin, v);
    const recent = this.delays.filter(([t]) => nowMs - t <= 1000).map(([, v]) => v - dMin);
    recent.sort((a, b) => a - b);
    this.latencyMs = recent.length ? recent[Math.floor(recent.length / 2)] : null;
  }
}
