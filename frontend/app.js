// Countersteer operator dashboard: wires the stream, the status bar, the plots and the panels.
// Plain ES modules, no framework, no bundler; uPlot is served from /vendor/uplot/.

import { get, getToken, request, setToken } from "./api.js";
import { LivePlots } from "./plots.js";
import { GainsPanel } from "./panels/gains.js";
import { IdentificationPanel } from "./panels/identification.js";
import { ObserverPanel } from "./panels/observer.js";
import { ParametersPanel } from "./panels/parameters.js";
import { RecordingsPanel } from "./panels/recordings.js";
import { RiderPanel, SpeedPanel, VehiclePanel } from "./panels/bike.js";
import { ViewerPanel } from "./panels/viewer.js";
import { OperatorHeartbeat } from "./operator.js";
import { StatusBar, toast } from "./status.js";
import { Stream } from "./stream.js";

const $ = (id) => document.getElementById(id);
const DECIMATION = 2;
const BACKFILL_MAX_S = 60; // on load, the plots start with the last window (up to this much)

// /?view=3d: the 3D view in a window of its own, still with the status bar and the e-stop (and
// so holding the operator lease while visible: a bare viser tab has neither)
export const LAYOUT_3D = new URLSearchParams(location.search).get("view") === "3d";
if (LAYOUT_3D) document.body.classList.add("layout-3d");

const plots = new LivePlots($("plots"), { windowS: Number($("window").value) });
const panels = {
  speed: new SpeedPanel($("panel-speed")),
  vehicle: new VehiclePanel($("panel-speed")),
  rider: new RiderPanel($("panel-rider")),
  gains: new GainsPanel($("panel-gains")),
  observer: new ObserverPanel($("panel-observer")),
  parameters: new ParametersPanel($("panel-parameters")),
  viewer: new ViewerPanel($("panel-viewer"), { ownWindow: LAYOUT_3D }),
};
panels.recordings = new RecordingsPanel($("panel-recordings"), { onOpen: (name, samples) => openReplay(name, samples) });
panels.identification = new IdentificationPanel($("panel-identification"), {
  onApplied: () => panels.parameters.load(),
});

// Forms are (re)filled from GET when the link comes up: at start and after a backend restart.
async function loadForms() {
  await Promise.all([
    panels.gains.load(),
    panels.observer.load(),
    panels.parameters.load(),
    panels.recordings.load(),
    panels.identification.load(),
  ]);
}

let statusCount = 0;
const stream = new Stream({
  decimation: DECIMATION,
  onSamples: (samples, info) => {
    plots.push(samples, info);
    statusBar.fromSample(samples[samples.length - 1]);
  },
  onEvents: (events) => plots.addEvents(events),
  onStatus: (status) => {
    statusBar.update(status);
    panels.speed.update(status);
    panels.vehicle.update(status);
    panels.rider.update(status);
    panels.parameters.update(status);
    panels.recordings.update(status);
    panels.viewer.update(status);
    statusCount += 1;
    if (statusCount % 10 === 0) panels.recordings.load(); // rows grow while recording
  },
  onReset: (why) => {
    plots.clear();
    toast(`${why}: plots cleared, settings re-read`, "info");
    loadForms();
  },
  onConnection: (up) => {
    statusBar.setConnected(up);
    if (up) loadForms();
  },
});
const statusBar = new StatusBar(stream);
statusBar.setConnected(false);

$("pause").addEventListener("click", () => {
  const paused = !plots.paused;
  plots.setPaused(paused);
  $("pause").textContent = paused ? "Resume" : "Pause";
  $("pause").setAttribute("aria-pressed", String(paused));
  $("plots").classList.toggle("paused", paused);
});
$("window").addEventListener("change", () => plots.setWindow(Number($("window").value)));

// ---- a recording in the same plots and the 3D view, with a scrubber
// The 3D view draws the recording's row at the scrubber's time (PUT /api/viewer/replay; the
// viewer's publisher draws it): one request in flight, the newest time wins, so a fast drag
// costs one request per round trip. A request that did not get through (timed out, server
// busy) is sent again with the newest time, so the view never stays behind the scrubber
// silently; a refusal (404, 409, 422) is said and not repeated.
const REPLAY_RETRY_MS = 300;
const viewerReplay = {
  name: null,
  inFlight: false,
  pending: null,
  shown: null, // the server's last answer: the row the 3D view draws
  failures: [], // the last few failed attempts {t, status, code} (window.countersteer)
  show(t) {
    if (!this.name || !panels.viewer.url) return;
    this.pending = t;
    if (!this.inFlight) this.send();
  },
  async send() {
    const t = this.pending;
    this.pending = null;
    this.inFlight = true;
    const name = this.name;
    const res = await request("PUT", "/api/viewer/replay", { recording_id: name, time_s: t });
    if (res.ok) {
      this.shown = res.data;
    } else {
      this.failures = [...this.failures.slice(-9), { t, status: res.status, code: res.data?.code }];
      toast(`3D view: ${res.data?.message || `HTTP ${res.status}`}`, "error");
      const transient = res.status === 0 || res.status === 429 || res.status >= 500;
      if (transient && this.name === name && this.pending === null) {
        this.pending = t; // the same time again, unless a newer one comes meanwhile
        await new Promise((done) => setTimeout(done, REPLAY_RETRY_MS));
      }
    }
    this.inFlight = false;
    if (this.pending !== null && this.name) this.send();
  },
  close() {
    this.name = null;
    this.pending = null;
    this.shown = null;
    return request("DELETE", "/api/viewer/replay");
  },
};

function openReplay(name, samples) {
  const { tMin, tMax } = plots.showRecording(name, samples);
  const scrub = $("scrub");
  scrub.min = String(tMin);
  scrub.max = String(tMax);
  scrub.step = "0.01";
  scrub.value = String(tMax);
  $("replay-name").textContent = `${name} (${samples.length} samples, ${(tMax - tMin).toFixed(1)} s)`;
  $("replay-time").textContent = `t = ${tMax.toFixed(2)} s`;
  $("replay").hidden = false;
  $("plots").classList.add("replaying");
  viewerReplay.name = name;
  viewerReplay.show(tMax);
}
// a page that goes away with a replay open gives the 3D view back to the live telemetry
window.addEventListener("pagehide", () => {
  if (!viewerReplay.name) return;
  viewerReplay.name = null;
  const headers = { "X-Countersteer-Request": "1" };
  if (getToken()) headers.Authorization = `Bearer ${getToken()}`;
  fetch("/api/viewer/replay", { method: "DELETE", headers, keepalive: true }).catch(() => {});
});
$("scrub").addEventListener("input", () => {
  const t = Number($("scrub").value);
  plots.scrub(t);
  $("replay-time").textContent = `t = ${t.toFixed(2)} s`;
  viewerReplay.show(t);
});
$("replay-live").addEventListener("click", () => {
  viewerReplay.close();
  plots.backToLive();
  $("replay").hidden = true;
  $("plots").classList.remove("replaying");
});

// ---- plot height from the room under the sticky bars: every chart fits 720 px
function fitPlots() {
  const bar = $("statusbar").getBoundingClientRect().height;
  const controls = document.querySelector(".plot-controls").getBoundingClientRect().height;
  const perChart = (window.innerHeight - bar - controls - 16) / plots.charts.length;
  const box = plots.charts[0].box;
  const extra = box.getBoundingClientRect().height - plots.height; // title row + legend
  plots.setHeight(perChart - extra);
}
window.addEventListener("resize", fitPlots);
fitPlots();

$("token").value = getToken();
$("token-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  setToken($("token").value.trim());
  toast($("token").value.trim() ? "token saved in this browser" : "token cleared", "ok");
});

// ---- backfill: the plots start with the last window from the ring, then the stream follows
async function backfill() {
  const st = await get("/api/status");
  if (!st.ok || typeof st.data.seq !== "number" || st.data.seq < 0) return 0;
  const rate = st.data.rate_hz || 100;
  const n = Math.min(10000, Math.round(Math.min(plots.windowS, BACKFILL_MAX_S) * rate));
  const res = await get(`/api/telemetry?since=${Math.max(-1, st.data.seq - n)}&limit=${n}`);
  if (!res.ok || !res.data.samples?.length) return 0;
  const all = res.data.samples;
  const kept = all.filter((s) => s.seq % DECIMATION === 0);
  if (kept.length) plots.push(kept, { gap: 0 });
  const last = all[all.length - 1];
  stream.resumeAfter(last.seq, last.time_s);
  return kept.length;
}

// For the browser tests and for the curious: the live objects, read-only use.
const operator = new OperatorHeartbeat({ holder: LAYOUT_3D ? "dashboard-3d" : "dashboard" });
operator.onChange = (live) => statusBar.setOperatorLive(live);
window.countersteer = { stream, plots, panels, statusBar, operator, viewerReplay, backfilled: null };

operator.start(); // the deadman's lease: RUN and IDENTIFY need this page open and visible

backfill()
  .then((n) => {
    window.countersteer.backfilled = n;
  })
  .finally(() => stream.start());
