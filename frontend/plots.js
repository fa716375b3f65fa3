// Time-series plots (uPlot): one time axis for every chart (same plot-area left edge and
// width), cursor synced, values under the cursor in each legend, pause/resume, window length,
// any telemetry field addable per chart, event markers (text on hover), and a replay mode that
// shows a recording in the same charts with a scrubber.

import uPlot from "/vendor/uplot/uPlot.esm.js";

const DEG = 180 / Math.PI;
export const MAX_WINDOW_S = 120; // kept in memory whatever window is shown
const REDRAW_MS = 50; // 20 redraws a second is plenty for the eye and cheap for the CPU
const URGENT_MS = 120;
const AXIS_SIZE = 55; // px for each y axis
const LABEL_SIZE = 18; // px for each y axis label (the same on both sides of every chart)
const MIN_PLOT_H = 90; // below this a chart is unreadable: the page scrolls instead
const BOTTOM_AXIS_EXTRA = 12; // the last chart carries the time axis label
const MAX_PLOT_H = 150;

const fmt = (digits) => (u, v) => (v == null ? "—" : v.toFixed(digits));

// How a telemetry field is shown: by its unit suffix (the API's boundary names carry units).
export function fieldView(name) {
  if (name.endsWith("_rad_s")) return { unit: "deg/s", scale: DEG, digits: 2 };
  if (name.endsWith("_rad")) return { unit: "deg", scale: DEG, digits: 2 };
  if (name === "lateness_s" || name === "compute_s") return { unit: "ms", scale: 1000, digits: 2 };
  if (name.endsWith("_m_s")) return { unit: "m/s", scale: 1, digits: 3 };
  if (name.endsWith("_nm")) return { unit: "N m", scale: 1, digits: 2 };
  if (name.endsWith("_a")) return { unit: "A", scale: 1, digits: 3 };
  if (name.endsWith("_v")) return { unit: "V", scale: 1, digits: 2 };
  if (name.endsWith("_s")) return { unit: "s", scale: 1, digits: 3 };
  return { unit: "", scale: 1, digits: 3 };
}

// Fields never plotted (not numbers, or bookkeeping).
const NOT_PLOTTED = new Set(["seq", "time_s", "mode", "fault_code"]);

const value = (v, scale) => (v == null || typeof v !== "number" ? (v === true ? 1 : v === false ? 0 : null) : v * scale);

// The charts of the issue: which fields, labels and units, one or two y axes.
const CHARTS = [
  {
    id: "plot-steer",
    title: "Steer angle: θ_h measured vs reference δ",
    series: [
      { field: "steer_angle_rad", label: "θ_h [deg]", stroke: "#d62728", width: 2 },
      { field: "steer_ref_rad", label: "δ ref [deg]", stroke: "#2ca02c", width: 2, dash: [6, 4] },
    ],
    axes: [{ scale: "y", label: "deg" }],
  },
  {
    id: "plot-bike",
    title: "Virtual bike: roll φ, yaw rate ψ̇, steer δ",
    series: [
      { field: "roll_rad", label: "φ roll [deg]", stroke: "#6a3d9a", width: 2 },
      { field: "steer_ref_rad", label: "δ [deg]", stroke: "#2ca02c", width: 1.5, dash: [6, 4] },
      { field: "yaw_rate_rad_s", label: "ψ̇ [deg/s]", stroke: "#e377c2", width: 1.5, scale: "r" },
    ],
    axes: [
      { scale: "y", label: "deg" },
      { scale: "r", label: "deg/s", side: 1 },
    ],
  },
  {
    id: "plot-motor",
    title: "Motor current and voltage",
    series: [
      { field: "motor_current_a", label: "i [A]", stroke: "#1f77b4", width: 1.5, scale: "A" },
      { field: "motor_voltage_v", label: "u [V]", stroke: "#ff7f0e", width: 1.5, scale: "V" },
    ],
    axes: [
      { scale: "A", label: "A" },
      { scale: "V", label: "V", side: 1 },
    ],
  },
  {
    id: "plot-torque",
    title: "Rider torque: observer, direct (eq. 17), true (simulated rig)",
    series: [
      { field: "rider_torque_nm", label: "τ̂ observer [N m]", stroke: "#d62728", width: 2 },
      { field: "rider_torque_direct_nm", label: "τ̂ direct [N m]", stroke: "#1f77b4", width: 1 },
      { field: "rider_torque_true_nm", label: "τ true [N m]", stroke: "#111", width: 1.5, dash: [4, 3] },
    ],
    axes: [{ scale: "y", label: "N m" }],
  },
  {
    id: "plot-timing",
    title: "Loop lateness and compute time",
    series: [
      { field: "lateness_s", label: "lateness [ms]", stroke: "#9467bd", width: 1 },
      { field: "compute_s", label: "compute [ms]", stroke: "#8c564b", width: 1 },
    ],
    axes: [{ scale: "y", label: "ms" }],
  },
];
const EXTRA_COLORS = ["#17becf", "#bcbd22", "#7f7f7f", "#8c564b", "#e377c2"];

// Marker colours by event kind (the rest grey).
const EVENT_COLORS = {
  fault: "#b76e00",
  estop: "#c62828",
  operator_lost: "#c62828",
  unstable_loop: "#b76e00",
  delay_mismatch: "#b76e00",
  arm: "#1a7f37",
  disarm: "#546e7a",
  reset: "#546e7a",
  bike_reset: "#546e7a",
  identification_start: "#1565c0",
  identification_end: "#1565c0",
  recording_start: "#6a3d9a",
  recording_stop: "#6a3d9a",
};

// uPlot pads a flat series (all zeros: motor off) to [0, 100], which reads as a real range.
// Pad flat data by ±1 instead, and otherwise by 10 % of the span.
function yRange(u, min, max) {
  if (min == null || max == null) return [-1, 1];
  if (min === max) return [min - 1, max + 1];
  return uPlot.rangeNum(min, max, 0.1, true);
}

// Tick labels with 3 significant digits, so a small range (0.01 deg) is not labelled "0, 0".
function ticks(u, splits) {
  const finite = splits.filter((v) => v != null);
  const span = Math.max(...finite) - Math.min(...finite) || 1;
  return splits.map((v) => {
    if (v == null) return "";
    if (Math.abs(v) < span * 1e-9) return "0";
    return String(+v.toPrecision(3));
  });
}

function lowerBound(arr, x) {
  let lo = 0;
  let hi = arr.length;
  while (lo < hi) {
    const mid = (lo + hi) >> 1;
    if (arr[mid] < x) lo = mid + 1;
    else hi = mid;
  }
  return lo;
}

function emptyStore() {
  return { t: [], seq: [], cols: {} };
}

export class LivePlots {
  constructor(container, { windowS = 20 } = {}) {
    this.container = container;
    this.windowS = windowS;
    this.paused = false;
    this.dirty = false;
    this.lastDraw = 0;
    this.samplesSeen = 0;
    this.redraws = 0;
    this.fields = []; // every plottable telemetry field seen
    this.live = emptyStore();
    this.replay = null; // {store, name, tEnd} while a recording is shown
    this.events = []; // [{seq, time_s, kind, text}]
    this.extras = {}; // chart id -> extra field
    this.height = MAX_PLOT_H;
    this.charts = [];
    this.build();
    this.resizeObserver = new ResizeObserver(() => this.resize());
    this.resizeObserver.observe(container);
    // An urgent repaint elsewhere (the e-stop's badge) must not wait behind a redraw of the
    // charts: they skip the frames of the next URGENT_MS.
    this.deferUntil = 0;
    document.addEventListener("countersteer-urgent", () => {
      this.deferUntil = performance.now() + URGENT_MS;
    });
    const loop = (now) => {
      if (this.dirty && (!this.paused || this.replay) && now - this.lastDraw >= REDRAW_MS && now >= this.deferUntil) {
        this.draw(now);
      }
      requestAnimationFrame(loop);
    };
    requestAnimationFrame(loop);
  }

  // The store shown: the recording in replay, else the live data.
  get store() {
    return this.replay ? this.replay.store : this.live;
  }

  // Compatibility view for scripts and tests: data.t, data.seq.
  get data() {
    return this.store;
  }

  build() {
    for (const { chart, box } of this.charts) {
      chart.destroy();
      box.remove();
    }
    this.charts = CHARTS.map((spec, i) => this.makeChart(spec, i === CHARTS.length - 1));
  }

  seriesOf(spec) {
    const extra = this.extras[spec.id];
    if (!extra) return spec.series;
    const v = fieldView(extra);
    return [
      ...spec.series,
      {
        field: extra,
        label: `${extra} [${v.unit}]`,
        stroke: EXTRA_COLORS[CHARTS.indexOf(spec) % EXTRA_COLORS.length],
        width: 1.5,
        scale: "extra", // its own scale: on the right axis when the chart has none, else unlabelled
        extra: true,
      },
    ];
  }

  makeChart(spec, bottom) {
    const box = document.createElement("div");
    box.className = "plot";
    box.id = spec.id;
    const head = document.createElement("div");
    head.className = "plot-head";
    const h = document.createElement("h3");
    h.textContent = spec.title;
    const pick = document.createElement("select");
    pick.className = "field-pick";
    pick.id = `${spec.id}-field`;
    pick.title = "add any telemetry field to this chart";
    pick.append(new Option("+ field…", ""));
    for (const f of this.fields) pick.append(new Option(f, f));
    pick.value = this.extras[spec.id] || "";
    pick.addEventListener("change", () => this.setExtra(spec.id, pick.value || null));
    head.append(h, pick);
    box.append(head);
    const old = this.charts.find((c) => c.spec.id === spec.id);
    if (old) old.box.replaceWith(box);
    else this.container.append(box);

    const series = this.seriesOf(spec);
    const hasRight = spec.axes.some((a) => a.side === 1);
    const scales = { x: { time: false } };
    for (const a of spec.axes) scales[a.scale] = { auto: true, range: yRange };
    if (series.some((s) => s.extra)) scales.extra = { auto: true, range: yRange };
    const axes = [
      { label: bottom ? "control time [s]" : undefined, size: bottom ? 40 : 28 },
      ...spec.axes.map((a) => ({
        scale: a.scale,
        label: a.label,
        labelSize: LABEL_SIZE,
        side: a.side ?? 3,
        size: AXIS_SIZE,
        grid: { show: a.side !== 1 },
        values: ticks,
      })),
    ];
    // One time axis: the same left and right axis widths (labels included) on every chart, so
    // one instant sits at one x on the page. A chart without a right-hand axis gets the extra
    // field's, or an empty one of the same size.
    if (!hasRight) {
      const extra = series.find((s) => s.extra);
      axes.push({
        scale: extra ? "extra" : spec.axes[0].scale,
        label: extra ? fieldView(extra.field).unit : "",
        labelSize: LABEL_SIZE,
        side: 1,
        size: AXIS_SIZE,
        grid: { show: false },
        ticks: { show: !!extra },
        values: extra ? ticks : (u, vals) => vals.map(() => ""),
      });
    }
    const opts = {
      width: this.width(),
      height: this.height + (bottom ? BOTTOM_AXIS_EXTRA : 0),
      scales,
      cursor: { sync: { key: "countersteer-live" }, drag: { x: true, y: false } },
      legend: { live: true },
      series: [
        { label: "t [s]", value: fmt(2) },
        ...series.map((s) => ({
          label: s.label,
          stroke: s.stroke,
          width: s.width,
          dash: s.dash,
          scale: s.scale || "y",
          value: fmt(fieldView(s.field).digits),
          spanGaps: false,
        })),
      ],
      axes,
      hooks: { draw: [(u) => this.drawMarkers(u)] },
    };
    const entry = { spec, series, box, chart: null, markers: null };
    entry.chart = new uPlot(opts, this.sliceFor(series, 0, 0), box);
    const layer = document.createElement("div");
    layer.className = "event-layer";
    entry.chart.over.append(layer);
    entry.markers = layer;
    entry.chart.countersteer = entry;
    return entry;
  }

  setExtra(chartId, field) {
    if (field) this.extras[chartId] = field;
    else delete this.extras[chartId];
    const i = this.charts.findIndex((c) => c.spec.id === chartId);
    if (i < 0) return;
    const old = this.charts[i];
    const fresh = this.makeChart(old.spec, i === CHARTS.length - 1);
    old.chart.destroy();
    this.charts[i] = fresh;
    this.dirty = true;
    this.draw(performance.now());
  }

  width() {
    return Math.max(300, this.container.clientWidth - 8);
  }

  // Plot height from the room under the sticky bars, so all charts fit a 720 px screen.
  setHeight(px) {
    this.height = Math.max(MIN_PLOT_H, Math.min(MAX_PLOT_H, Math.round(px)));
    this.resize();
  }

  resize() {
    const w = this.width();
    this.charts.forEach(({ chart }, i) => {
      const bottom = i === this.charts.length - 1;
      chart.setSize({ width: w, height: this.height + (bottom ? BOTTOM_AXIS_EXTRA : 0) });
    });
  }

  sliceFor(series, lo, hi, store = this.store) {
    return [
      store.t.slice(lo, hi),
      ...series.map((s) => {
        const col = store.cols[s.field];
        return col ? col.slice(lo, hi) : new Array(Math.max(0, Math.min(hi, store.t.length) - lo)).fill(null);
      }),
    ];
  }

  noteFields(sample) {
    let added = false;
    for (const [k, v] of Object.entries(sample)) {
      if (NOT_PLOTTED.has(k) || this.fields.includes(k)) continue;
      if (v !== null && typeof v !== "number" && typeof v !== "boolean") continue;
      this.fields.push(k);
      added = true;
    }
    if (added) {
      for (const { box } of this.charts) {
        const pick = box.querySelector("select.field-pick");
        const have = new Set([...pick.options].map((o) => o.value));
        for (const f of this.fields) if (!have.has(f)) pick.append(new Option(f, f));
      }
    }
  }

  appendTo(store, samples, gap) {
    if (!samples.length) return;
    this.noteFields(samples[0]);
    const fields = this.fields;
    for (const f of fields) if (!store.cols[f]) store.cols[f] = new Array(store.t.length).fill(null);
    if (gap > 0 && store.t.length) {
      // Missing samples: a row of nulls makes uPlot break the lines instead of bridging them.
      store.t.push((store.t[store.t.length - 1] + samples[0].time_s) / 2);
      store.seq.push(null);
      for (const f of fields) store.cols[f].push(null);
    }
    for (const s of samples) {
      store.t.push(s.time_s);
      store.seq.push(s.seq ?? null);
      for (const f of fields) {
        const view = fieldView(f);
        store.cols[f].push(value(s[f], view.scale));
      }
    }
  }

  push(samples, { gap = 0 } = {}) {
    const d = this.live;
    this.appendTo(d, samples, gap);
    this.samplesSeen += samples.length;
    const tNewest = d.t[d.t.length - 1];
    const cut = lowerBound(d.t, tNewest - MAX_WINDOW_S);
    if (cut > 0) {
      d.t.splice(0, cut);
      d.seq.splice(0, cut);
      for (const f of Object.keys(d.cols)) d.cols[f].splice(0, cut);
    }
    if (!this.replay) this.dirty = true;
  }

  clear() {
    this.live = emptyStore();
    this.events = [];
    this.dirty = true;
  }

  // Events (faults, e-stops, arm, changes…) as markers on every chart.
  addEvents(events) {
    const known = new Set(this.events.map((e) => e.seq));
    for (const e of events) if (!known.has(e.seq)) this.events.push(e);
    this.events.sort((a, b) => a.seq - b.seq);
    if (this.events.length > 500) this.events.splice(0, this.events.length - 500);
    this.dirty = true;
    if (this.paused || this.replay) this.draw(performance.now());
  }

  drawMarkers(u) {
    const entry = u.countersteer;
    if (!entry || !entry.markers) return;
    const { min, max } = u.scales.x;
    // One element per event, kept across redraws (only moved): hovering one stays possible.
    const nodes = entry.markerNodes || (entry.markerNodes = new Map());
    const visible = new Set();
    for (const e of this.events) {
      if (min == null || e.time_s < min || e.time_s > max) continue;
      visible.add(e.seq);
      let m = nodes.get(e.seq);
      if (!m) {
        m = document.createElement("div");
        m.className = `event-marker event-${e.kind}`;
        m.style.background = EVENT_COLORS[e.kind] || "#888";
        const text = `${e.kind} at t = ${Number(e.time_s).toFixed(2)} s: ${e.text}`;
        m.title = text;
        m.dataset.text = text;
        m.dataset.seq = String(e.seq);
        m.addEventListener("mouseenter", () => this.showTip(entry, m, text));
        m.addEventListener("mouseleave", () => this.hideTip(entry));
        nodes.set(e.seq, m);
        entry.markers.append(m);
      }
      m.style.left = `${u.valToPos(e.time_s, "x")}px`;
    }
    for (const [seq, m] of nodes) {
      if (!visible.has(seq)) {
        m.remove();
        nodes.delete(seq);
      }
    }
  }

  // The marker's text next to it (a box of the chart's own: uPlot clips its overlay).
  showTip(entry, marker, text) {
    let tip = entry.box.querySelector(".event-tip");
    if (!tip) {
      tip = document.createElement("div");
      tip.className = "event-tip";
      tip.setAttribute("role", "tooltip");
      entry.box.append(tip);
    }
    tip.textContent = text;
    const boxRect = entry.box.getBoundingClientRect();
    const m = marker.getBoundingClientRect();
    tip.style.left = `${Math.min(m.left - boxRect.left + 6, boxRect.width - 260)}px`;
    tip.style.top = `${m.top - boxRect.top + 4}px`;
    tip.hidden = false;
  }

  hideTip(entry) {
    const tip = entry.box.querySelector(".event-tip");
    if (tip) tip.hidden = true;
  }

  setWindow(seconds) {
    this.windowS = seconds;
    if (this.replay) this.replay.span = Math.min(seconds, this.replay.duration || seconds);
    this.dirty = true;
    if (this.paused || this.replay) this.draw(performance.now());
  }

  setPaused(paused) {
    this.paused = paused;
    this.dirty = true;
  }

  // ---- replay of a recording in the same charts
  showRecording(name, samples) {
    const store = emptyStore();
    this.appendTo(store, samples, 0);
    const t = store.t;
    const duration = t.length ? t[t.length - 1] - t[0] : 0;
    // a recording shorter than the window fills the charts
    this.replay = { name, store, duration, tEnd: t.length ? t[t.length - 1] : 0, span: Math.min(this.windowS, duration || this.windowS) };
    this.dirty = true;
    this.draw(performance.now());
    return { tMin: t.length ? t[0] : 0, tMax: this.replay.tEnd };
  }

  scrub(tEnd) {
    if (!this.replay) return;
    this.replay.tEnd = tEnd;
    this.dirty = true;
    this.draw(performance.now());
  }

  backToLive() {
    this.replay = null;
    this.dirty = true;
    this.draw(performance.now());
  }

  draw(now) {
    const store = this.store;
    const t = store.t;
    let tMax = t.length ? t[t.length - 1] : 0;
    if (this.replay) tMax = this.replay.tEnd;
    const tMin = tMax - (this.replay ? this.replay.span : this.windowS);
    const lo = lowerBound(t, tMin);
    const hi = this.replay ? lowerBound(t, tMax + 1e-9) : t.length;
    for (const { series, chart } of this.charts) {
      chart.batch(() => {
        chart.setData(this.sliceFor(series, lo, hi, store));
        chart.setScale("x", { min: tMin, max: tMax });
      });
    }
    this.dirty = false;
    this.lastDraw = now;
    this.redraws += 1;
  }
}

// A static plot of measured vs simulated angle (identification validation, paper Fig. 5/6).
export function validationPlot(target, title, v) {
  target.replaceChildren();
  const h = document.createElement("h4");
  const nrmse = v.nrmse_angle == null ? "—" : `${(100 * v.nrmse_angle).toFixed(1)} %`;
  h.textContent = `${title} (NRMSE angle ${nrmse})`;
  target.append(h);
  const deg = (x) => (x == null ? null : x * DEG);
  const data = [v.time_s, v.angle_measured_rad.map(deg), v.angle_simulated_rad.map(deg)];
  return new uPlot(
    {
      width: Math.max(280, target.clientWidth - 8),
      height: 170,
      scales: { x: { time: false }, y: { auto: true, range: yRange } },
      series: [
        { label: "t [s]", value: fmt(2) },
        { label: "measured θ_h [deg]", stroke: "#d62728", width: 1.5, value: fmt(2) },
        { label: "simulated [deg]", stroke: "#1f77b4", width: 1.5, dash: [5, 3], value: fmt(2) },
      ],
      axes: [{ label: "time [s]" }, { label: "deg", values: ticks }],
    },
    data,
    target,
  );
}
