// Identification (paper section 4.2): start a chirp run (blank fields = the paper's defaults),
// follow its progress, compare the three methods with their uncertainties, look at the
// validation runs as in paper Fig. 5/6, and apply one method's parameters.

import { errorText, get, post } from "../api.js";
import { buildFields, clearErrors, el, readValues, showErrors } from "../forms.js";
import { validationPlot } from "../plots.js";
import { toast } from "../status.js";

const POLL_MS = 500;
const METHODS = ["adaptive", "lsq", "output-error"];
const ACTIVE = new Set(["running", "analyzing"]);
const OVERRIDES = [
  { name: "f0_hz", label: "chirp start", unit: "Hz" },
  { name: "f1_hz", label: "chirp end", unit: "Hz" },
  { name: "amplitude_v", label: "amplitude", unit: "V" },
  { name: "duration_s", label: "duration", unit: "s" },
  { name: "validation_chirp_f1_hz", label: "validation chirp end", unit: "Hz" },
  { name: "validation_amplitude_v", label: "validation amplitude", unit: "V" },
  { name: "validation_chirp_duration_s", label: "validation chirp", unit: "s" },
  { name: "validation_rectangle_period_s", label: "rectangle period", unit: "s" },
  { name: "validation_rectangle_duration_s", label: "validation rectangle", unit: "s" },
];
// Columns of the results table: value key, std key, well_determined key (the PARAMS.json
// vocabulary: well_determined is keyed by the value's own name), label, unit.
const PARAMS = [
  ["inertia_kg_m2", "inertia_std_kg_m2", "inertia_kg_m2", "J_eq", "kg m²"],
  ["viscous_nm_s_per_rad", "viscous_std_nm_s_per_rad", "viscous_nm_s_per_rad", "β'_eq", "N m s/rad"],
  ["coulomb_nm", "coulomb_std_nm", "coulomb_nm", "β_s", "N m"],
  // issue 13: dry friction by direction (β_s is their mean) and the command→measurement delay
  ["coulomb_pos_nm", "coulomb_pos_std_nm", "coulomb_pos_nm", "f₊", "N m"],
  ["coulomb_neg_nm", "coulomb_neg_std_nm", "coulomb_neg_nm", "f₋", "N m"],
  ["delay_s", "delay_std_s", "delay_s", "delay", "s"],
];
const PAPER_TABLE1 = { inertia_kg_m2: 0.0415, viscous_nm_s_per_rad: 13.956, coulomb_nm: 1.734 };
// core/identification.py: well determined when |bias| + 2σ + |unconverged| < 2 % of the value,
// and no parameter is when the model does not fit the data (residual > 3 × the quantization floor).
const WELL_REL = 0.02;
const ADEQUACY_LIMIT = 3.0;

const pct = (x) => `${(100 * x).toFixed(x < 0.1 ? 1 : 0)} %`;

// Why a parameter is (or is not) well determined: the backend's sentence when it gives one
// (not_well_determined_because), else one derived from the figures it returns.
export function verdict(r, key, stdKey) {
  const well = r.well_determined?.[key] === true;
  const given = r.not_well_determined_because?.[key];
  const v = r[key];
  const sd = r[stdKey];
  const rel = v && sd != null && Number.isFinite(sd) ? (2 * sd) / Math.abs(v) : null;
  if (well) {
    return { well, reason: rel == null ? "confirmed by the backend" : `2σ = ${pct(rel)} of the value (limit ${pct(WELL_REL)})` };
  }
  if (given) return { well, reason: given };
  const adequacy = r.fit?.model_adequacy_ratio;
  if (adequacy != null && adequacy > ADEQUACY_LIMIT) {
    return { well, reason: `the model does not fit this run: residual ${adequacy.toFixed(1)}× the sensor floor (limit ${ADEQUACY_LIMIT}×)` };
  }
  if (v == null || v === 0) return { well, reason: "no estimate" };
  if (rel == null) return { well, reason: "no standard error from this method" };
  if (rel >= WELL_REL) return { well, reason: `2σ = ${pct(rel)} of the value (limit ${pct(WELL_REL)}): excite more or longer` };
  return { well, reason: `2σ = ${pct(rel)} is small, but the method's own bias was not checked (self-check)` };
}

function nrmseOf(validation, method) {
  const v = validation?.[method];
  if (!v || v.error) return { chirp: null, rect: null, error: v?.error };
  return { chirp: v.validation_chirp?.nrmse_angle ?? null, rect: v.validation_rectangle?.nrmse_angle ?? null };
}

const sig = (x) => (x == null || !Number.isFinite(x) ? "—" : String(+x.toPrecision(4)));

export class IdentificationPanel {
  constructor(root, { onApplied }) {
    this.onApplied = onApplied;
    this.runId = null;
    this.run = null;
    this.method = null;
    this.timer = null;
    this.charts = [];

    this.startBtn = el("button", { id: "ident-start", type: "button", text: "Start identification" });
    this.abortBtn = el("button", { id: "ident-abort", type: "button", text: "Abort", disabled: true });
    const adv = el("details", { id: "ident-overrides" }, el("summary", { text: "Excitation (blank = paper defaults)" }));
    this.inputs = buildFields(adv, "ident", OVERRIDES);
    for (const input of Object.values(this.inputs)) input.placeholder = "default";
    this.state = el("div", { id: "ident-state", class: "ident-state", text: "no run yet" });
    this.runSelect = el("select", { id: "ident-runs", title: "identification runs (kept across restarts)" });
    this.runSelect.addEventListener("change", () => {
      this.runId = this.runSelect.value;
      this.method = null;
      this.poll();
    });
    this.progress = el("progress", { id: "ident-progress", max: "1", value: "0" });
    this.progressText = el("span", { id: "ident-progress-text" });
    this.table = el("table", { id: "ident-results", class: "results" });
    this.methodSelect = el("select", { id: "ident-method" });
    for (const m of METHODS) this.methodSelect.append(el("option", { value: m, text: m }));
    this.applyBtn = el("button", { id: "ident-apply", type: "button", text: "Apply", disabled: true });
    this.confirmBox = el("div", { id: "ident-confirm", class: "confirm", hidden: true, role: "alertdialog" });
    this.plots = el("div", { class: "validation" }, el("div", { id: "ident-val-chirp" }), el("div", { id: "ident-val-rect" }));
    root.append(
      el("div", { class: "row" }, this.startBtn, this.abortBtn),
      adv,
      el("div", { class: "row" }, el("label", { for: "ident-runs", text: "run" }), this.runSelect),
      this.state,
      el("div", { class: "row" }, this.progress, this.progressText),
      this.table,
      el("div", { class: "row" }, el("label", { for: "ident-method", text: "method" }), this.methodSelect, this.applyBtn),
      this.confirmBox,
      this.plots,
    );
    this.startBtn.addEventListener("click", () => this.start());
    this.abortBtn.addEventListener("click", () => this.abort());
    this.applyBtn.addEventListener("click", () => this.apply());
    this.methodSelect.addEventListener("change", () => {
      this.method = this.methodSelect.value;
      this.render();
    });
  }

  // Pick up the newest run of this backend session (e.g. after a page reload).
  async load() {
    const res = await get("/api/identification");
    if (!res.ok) return;
    const runs = res.data.runs || [];
    this.renderRunList(runs);
    if (!runs.length) return;
    if (!this.runId || !runs.some((r) => r.run_id === this.runId)) this.runId = runs[runs.length - 1].run_id;
    await this.poll();
  }

  // Every run the backend knows (kept in the data directory across restarts).
  renderRunList(runs) {
    const sel = this.runSelect;
    sel.replaceChildren(...[...runs].reverse().map((r) => el("option", { value: r.run_id, text: `${r.run_id} · ${r.state}${r.started_at ? ` · ${String(r.started_at).replace("T", " ").slice(0, 16)}` : ""}` })));
    if (this.runId) sel.value = this.runId;
    sel.disabled = runs.length < 2;
  }

  async start() {
    const body = readValues(this.inputs, { skipEmpty: true });
    this.startBtn.disabled = true;
    const res = await post("/api/identification", Object.keys(body).length ? body : undefined);
    this.startBtn.disabled = false;
    if (!res.ok) {
      showErrors("ident", this.inputs, res, Object.keys(body));
      toast(`identification refused: ${errorText(res)}`, "error");
      return;
    }
    clearErrors("ident", this.inputs);
    this.runId = res.data.run_id;
    this.method = null;
    this.run = { run_id: this.runId, state: res.data.state, progress: 0, result: null };
    toast(`identification ${this.runId} started (${res.data.duration_s} s)`, "ok");
    this.render();
    this.schedule();
    this.refreshRuns();
  }

  async refreshRuns() {
    const res = await get("/api/identification");
    if (res.ok) this.renderRunList(res.data.runs || []);
  }

  async abort() {
    if (!this.runId) return;
    const res = await post(`/api/identification/${encodeURIComponent(this.runId)}/abort`);
    if (!res.ok) toast(`abort refused: ${errorText(res)}`, "error");
    await this.poll();
  }

  schedule() {
    clearTimeout(this.timer);
    this.timer = setTimeout(() => this.poll(), POLL_MS);
  }

  async poll() {
    if (!this.runId) return;
    const res = await get(`/api/identification/${encodeURIComponent(this.runId)}`);
    if (res.ok) {
      const before = this.run?.state;
      this.run = res.data;
      this.render();
      if (ACTIVE.has(this.run.state)) this.schedule();
      else if (before && before !== this.run.state) this.refreshRuns();
    } else if (res.status === 404) {
      this.runId = null; // the backend restarted: the run is gone with its session
      this.run = null;
      this.state.textContent = "run no longer known to the backend (restarted?)";
    } else {
      this.schedule(); // backend unreachable: keep trying, the stream shows STALE meanwhile
    }
  }

  // A set that is not well determined (or validates badly) needs a second, explicit click.
  apply() {
    if (!this.runId || !this.run?.result) return;
    const method = this.methodSelect.value;
    const r = this.run.result.methods?.[method];
    if (!r) return;
    const doubts = [];
    // what is applied is J, β', β_s (the console's parameter set): only their doubts count
    for (const [k, kStd, , label] of PARAMS.slice(0, 3)) {
      const v = verdict(r, k, kStd);
      if (!v.well) doubts.push(`${label}: ${v.reason}`);
    }
    const n = nrmseOf(this.run.result.validation, method);
    const worst = Math.max(n.chirp ?? 0, n.rect ?? 0);
    if (worst > 0.2) doubts.push(`validation NRMSE ${pct(worst)} (the model misses the measured angle)`);
    if (!doubts.length) {
      this.doApply(method);
      return;
    }
    const yes = el("button", { type: "button", id: "ident-confirm-apply", class: "danger", text: "Apply anyway" });
    const no = el("button", { type: "button", id: "ident-confirm-cancel", text: "Cancel" });
    const list = el("ul", {}, ...doubts.map((d) => el("li", { text: d })));
    this.confirmBox.replaceChildren(
      el("strong", { text: `The ${method} set of ${this.runId} is not well determined:` }),
      list,
      el("div", { class: "row" }, yes, no),
    );
    this.confirmBox.hidden = false;
    yes.addEventListener("click", () => {
      this.confirmBox.hidden = true;
      this.doApply(method);
    });
    no.addEventListener("click", () => {
      this.confirmBox.hidden = true;
      toast("nothing applied", "info");
    });
  }

  async doApply(method) {
    this.applyBtn.disabled = true;
    const res = await post(`/api/identification/${encodeURIComponent(this.runId)}/apply`, { method });
    this.applyBtn.disabled = false;
    if (res.ok) {
      toast(`applied ${method} parameters of ${this.runId}`, "ok");
      this.onApplied?.(res.data.parameters);
      await this.poll();
    } else {
      toast(`apply refused: ${errorText(res)}`, "error");
    }
  }

  render() {
    const run = this.run;
    if (!run) return;
    const p = Number(run.progress ?? 0);
    this.progress.value = p;
    this.progressText.textContent = `${(100 * p).toFixed(0)} %`;
    let text = `run ${run.run_id}: ${run.state}`;
    if (run.error) text += ` — ${run.error}`;
    if (run.applied) text += ` (applied: ${typeof run.applied === "string" ? run.applied : "yes"})`;
    this.state.textContent = text;
    this.state.dataset.state = run.state;
    this.abortBtn.disabled = !ACTIVE.has(run.state);
    const result = run.result;
    this.applyBtn.disabled = !(run.state === "done" && result);
    if (this.applyBtn.disabled) this.confirmBox.hidden = true;
    if (!result) {
      this.table.replaceChildren();
      this.clearPlots();
      return;
    }
    if (!this.method) this.method = result.default_method || "output-error";
    this.methodSelect.value = this.method;
    this.renderTable(result);
    this.renderPlots(result);
  }

  renderTable(result) {
    const head = el("tr", {}, el("th", { text: "method" }));
    for (const [, , , label, unit] of PARAMS) head.append(el("th", { text: `${label} [${unit}]` }));
    head.append(el("th", { text: "validation NRMSE chirp / rect", title: "normalised RMS error of the simulated angle (paper Fig. 5/6)" }));
    const rows = [head];
    for (const m of METHODS) {
      const r = result.methods?.[m];
      if (!r) continue;
      const tr = el("tr", { "data-method": m, class: m === this.method ? "selected" : null });
      const name = m === result.default_method ? `${m} (default)` : m;
      tr.append(el("td", { text: name }));
      for (const [k, kStd, kWell] of PARAMS) {
        // Anything but an explicit true is shown as poorly determined: never flatter a value.
        const v = verdict(r, kWell, kStd);
        const cell = el("td", { class: v.well ? "well" : "poor", "data-param": k });
        cell.append(`${sig(r[k])} ± ${sig(r[kStd])}`);
        cell.append(el("span", { class: v.well ? "well-mark" : "poor-mark", text: v.well ? " ✓ well determined" : " ⚠ poorly determined" }));
        cell.append(el("div", { class: "reason", text: v.reason }));
        tr.append(cell);
      }
      const n = nrmseOf(result.validation, m);
      const bad = Math.max(n.chirp ?? 0, n.rect ?? 0) > 0.2;
      tr.append(
        el("td", {
          class: bad ? "poor nrmse" : "nrmse",
          text: n.error ? `— (${n.error})` : `${n.chirp == null ? "—" : pct(n.chirp)} / ${n.rect == null ? "—" : pct(n.rect)}`,
        }),
      );
      tr.addEventListener("click", () => {
        this.method = m;
        this.render();
      });
      rows.push(tr);
    }
    const paper = el("tr", { class: "reference" }, el("td", { text: "paper Table 1" }));
    for (const [k] of PARAMS) paper.append(el("td", { text: sig(PAPER_TABLE1[k]) }));
    paper.append(el("td", { text: "" }));
    rows.push(paper);
    this.table.replaceChildren(...rows);
  }

  clearPlots() {
    for (const c of this.charts) c.destroy();
    this.charts = [];
    document.getElementById("ident-val-chirp").replaceChildren();
    document.getElementById("ident-val-rect").replaceChildren();
  }

  renderPlots(result) {
    const v = result.validation?.[this.method];
    const key = `${this.run.run_id}/${this.method}`;
    if (key === this.plotted) return; // validation data does not change once done
    this.clearPlots();
    this.plotted = key;
    if (!v) return;
    if (v.validation_chirp) {
      this.charts.push(validationPlot(document.getElementById("ident-val-chirp"), `Validation chirp (Fig. 5), ${this.method}`, v.validation_chirp));
    }
    if (v.validation_rectangle) {
      this.charts.push(validationPlot(document.getElementById("ident-val-rect"), `Validation rectangle (Fig. 6), ${this.method}`, v.validation_rectangle));
    }
  }
}
