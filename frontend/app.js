// Countersteer operator dashboard: wires the stream, the status bar, the plots and the panels.
// Plain ES modules, no framework, no bundler; uPlot is served from /vendor/uplot/.

import { getToken, setToken } from "./api.js";
import { LivePlots } from "./plots.js";
import { GainsPanel } from "./panels/gains.js";
import { IdentificationPanel } from "./panels/identification.js";
import { ObserverPanel } from "./panels/observer.js";
import { ParametersPanel } from "./panels/parameters.js";
import { RecordingsPanel } from "./panels/recordings.js";
import { RiderPanel, SpeedPanel } from "./panels/bike.js";
import { ViewerPanel } from "./panels/viewer.js";
import { OperatorHeartbeat } from "./operator.js";
import { StatusBar, toast } from "./status.js";
import { Stream } from "./stream.js";

const $ = (id) => document.getElementById(id);

const plots = new LivePlots($("plots"), { windowS: Number($("window").value) });
const panels = {
  speed: new SpeedPanel($("panel-speed")),
  rider: new RiderPanel($("panel-rider")),
  gains: new GainsPanel($("panel-gains")),
  observer: new ObserverPanel($("panel-observer")),
  parameters: new ParametersPanel($("panel-parameters")),
  recordings: new RecordingsPanel($("panel-recordings")),
  viewer: new ViewerPanel($("panel-viewer")),
};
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
  decimation: 2,
  onSamples: (samples, info) => plots.push(samples, info),
  onStatus: (status) => {
    statusBar.update(status);
    panels.speed.update(status);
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
    if (up) loadForms();
  },
});
const statusBar = new StatusBar(stream);

$("pause").addEventListener("click", () => {
  const paused = !plots.paused;
  plots.setPaused(paused);
  $("pause").textContent = paused ? "Resume" : "Pause";
  $("pause").setAttribute("aria-pressed", String(paused));
  $("plots").classList.toggle("paused", paused);
});
$("window").addEventListener("change", () => plots.setWindow(Number($("window").value)));

$("token").value = getToken();
$("token-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  setToken($("token").value.trim());
  toast($("token").value.trim() ? "token saved in this browser" : "token cleared", "ok");
});

// For the browser tests and for the curious: the live objects, read-only use.
const operator = new OperatorHeartbeat();
window.countersteer = { stream, plots, panels, statusBar, operator };

operator.start(); // the deadman's lease: RUN and IDENTIFY need this page open and visible
stream.start();
