// The operator lease's heartbeat in a dedicated Web Worker: its timer and its fetch run off the
// page's main thread, so plot rendering, a long task or a busy 3D view in the page cannot delay
// a beat (measured: docs/dashboard.md "Operator lease"). The page says whether it holds the
// lease (visible or not) and which token to send; the worker reports every answer back.
//
// Messages in:  { holder, token, hold }   (any subset; hold: the page is visible)
// Messages out: { ok, status, data, sent, failed, inFlight, maxGapMs, hold, periodMs }

let holder = "dashboard";
let token = "";
let hold = false;
let periodMs = 100; // five beats per timeout (0.5 s); replaced from the server's timeout_s
let due = 0;
let timer = null;
let inFlight = 0;
let sent = 0;
let failed = 0;
let lastSent = null;
let maxGapMs = 0;
const MAX_IN_FLIGHT = 3; // a slow answer does not hold the next beat back (parallel connections)

async function beat() {
  inFlight += 1;
  sent += 1;
  const now = performance.now();
  if (lastSent !== null) maxGapMs = Math.max(maxGapMs, now - lastSent);
  lastSent = now;
  const headers = { "Content-Type": "application/json", "X-Countersteer-Request": "1" };
  if (token) headers.Authorization = `Bearer ${token}`;
  const ctrl = new AbortController();
  const abort = setTimeout(() => ctrl.abort(), 1000); // later than 2 timeouts is no use
  let msg;
  try {
    const res = await fetch("/api/operator/heartbeat", {
      method: "POST",
      headers,
      body: JSON.stringify({ holder }),
      cache: "no-store",
      signal: ctrl.signal,
    });
    const data = await res.json().catch(() => null);
    if (res.ok && data && Number(data.timeout_s) > 0) {
      periodMs = Math.max(20, Math.min(1000, (Number(data.timeout_s) * 1000) / 5));
    }
    if (!res.ok) failed += 1;
    msg = { ok: res.ok, status: res.status, data };
  } catch (err) {
    failed += 1;
    msg = { ok: false, status: 0, data: { code: "unreachable", message: String(err) } };
  } finally {
    clearTimeout(abort);
    inFlight -= 1;
  }
  postMessage({ ...msg, sent, failed, inFlight, maxGapMs, hold, periodMs });
}

// A fixed cadence: each beat is due a period after the previous one was due; fallen behind
// (a stalled host), it restarts from now instead of bursting.
function tick() {
  if (hold && inFlight < MAX_IN_FLIGHT) beat();
  const now = performance.now();
  due = Math.max(due + periodMs, now);
  timer = setTimeout(tick, due - now);
}

onmessage = (ev) => {
  const m = ev.data || {};
  if (typeof m.holder === "string") holder = m.holder;
  if (typeof m.token === "string") token = m.token;
  if (typeof m.hold === "boolean") {
    const was = hold;
    hold = m.hold;
    if (!was && hold) lastSent = null; // a gap while the page was hidden is not the worker's
    if (hold && !was) {
      clearTimeout(timer);
      due = performance.now();
      tick(); // beat at once when the page comes back
      return;
    }
  }
  if (timer === null) {
    due = performance.now();
    tick();
  }
};
