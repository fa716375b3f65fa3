// PID gains (paper eq. 14–16): PUT /api/gains; a refused set (422) shows its errors next to
// the fields and the form is re-read from GET, which shows that nothing changed.
// The position controller (issue 12): GET/PUT /api/controller — which kind drives the bar
// (transparent | paper), the transparency tuning, and the live transparency figure (RMS of
// δ − θ_h over the last seconds in RUN, computed by the server from the telemetry ring).

import { get, put } from "../api.js";
import { buildFields, clearErrors, el, fill, poleText, readValues, showErrors } from "../forms.js";
import { toast } from "../status.js";

const FIELDS = [
  { name: "kp", label: "K_p", unit: "V/rad" },
  { name: "ki", label: "K_i", unit: "V/(rad s)" },
  { name: "kd", label: "K_d", unit: "V s/rad" },
  { name: "derivative_filter_s", label: "derivative filter", unit: "s" },
  { name: "output_limit_v", label: "output limit", unit: "V" },
];

const CONTROLLER_FIELDS = [
  { name: "kind", label: "controller", kind: "select", options: ["paper", "transparent"] },
  { name: "tracking_time_constant_s", label: "T_e (tracking)", unit: "s" },
  { name: "dob_bandwidth_hz", label: "DOB bandwidth", unit: "Hz" },
  { name: "dob_order", label: "DOB order", kind: "select", options: ["2", "1"] },
  { name: "velocity_feedback", label: "κ (velocity feedback)", unit: "" },
  { name: "delay_margin_s", label: "delay margin", unit: "s" },
  { name: "output_limit_v", label: "output limit", unit: "V" },
];
const TRANSPARENCY_POLL_MS = 1000;

function transparencyText(t) {
  if (!t || t.rms_rad == null) return "— (not in RUN)";
  const rms = (1e3 * t.rms_rad).toFixed(2);
  const share = t.swing_rad > 0 ? ` = ${((100 * t.rms_rad) / t.swing_rad).toFixed(1)} % of δ's swing` : "";
  return `RMS |δ − θ_h| ${rms} mrad over ${t.window_s} s${share}`;
}

// The live delay check (docs/haptic.md): which delay the measured current follows.
export function delayCheckText(c) {
  if (!c) return "delay check: —";
  if (!c.enabled) return "delay check: off ([safety] delay_check = false)";
  const identified = `${(1e3 * c.identified_delay_s).toFixed(1)} ms`;
  if (!c.judged || c.measured_delay_s == null) return `delay check: identified ${identified}; not judged (needs RUN and a moving voltage)`;
  const measured = `${(1e3 * c.measured_delay_s).toFixed(0)} ms`;
  const best = Math.max(...Object.values(c.correlations));
  if (Math.abs(c.measured_delay_s - c.identified_delay_s) < 1e-6)
    return `delay check: as identified (${identified}, correlation ${best.toFixed(3)})`;
  const held = (c.held_late_samples || []).length ? c.held_late_samples.join(", ") : "none";
  return `delay check: the current follows ≈ ${measured}, identified ${identified} (correlation ${best.toFixed(3)}; samples off the loop holds: ${held})`;
}

export class GainsPanel {
  constructor(root) {
    this.root = root;
    const cform = el("form", { id: "controller-form", novalidate: true });
    this.cinputs = buildFields(cform, "controller", CONTROLLER_FIELDS);
    this.capply = el("button", { type: "submit", id: "controller-apply", text: "Apply controller" });
    // a named tuning fills the form; Apply sends it (checked like any change)
    this.tunings = el("span", { id: "controller-tunings" });
    cform.append(this.tunings, this.capply);
    this.figure = el("p", { id: "controller-transparency", class: "figure", text: "—" });
    this.cpoles = el("p", { id: "controller-loop", class: "poles" });
    this.delayCheck = el("p", { id: "controller-delay-check", class: "poles", text: "delay check: —" });
    root.append(
      el("h4", { text: "Position controller" }),
      cform,
      el("h4", { text: "Transparency (live)" }),
      this.figure,
      this.cpoles,
      this.delayCheck,
      el("h4", { text: "PID gains (kind paper)" }),
    );
    cform.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.submitController();
    });
    const form = el("form", { id: "gains-form", novalidate: true });
    this.inputs = buildFields(form, "gains", FIELDS);
    this.apply = el("button", { type: "submit", id: "gains-apply", text: "Apply gains" });
    form.append(this.apply);
    this.poles = el("ul", { class: "poles", id: "gains-poles" });
    root.append(form, el("h4", { text: "Closed-loop poles (z)" }), this.poles);
    form.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.submit();
    });
  }

  async load() {
    const res = await get("/api/gains");
    if (res.ok) this.show(res.data);
    await this.loadController(true);
    if (!this.timer) this.timer = setInterval(() => this.loadController(false), TRANSPARENCY_POLL_MS);
    return res;
  }

  async loadController(fillForm) {
    const res = await get("/api/controller");
    if (!res.ok) return res;
    if (fillForm) fill(this.cinputs, { ...res.data, dob_order: String(res.data.dob_order) }, 6);
    if (fillForm && !this.tunings.childElementCount) this.showTunings(res.data.tunings || {});
    this.figure.textContent = transparencyText(res.data.transparency);
    this.cpoles.textContent =
      `${res.data.kind}: whole-loop largest |z| ${res.data.loop_radius.toFixed(4)} ` +
      "(beyond the bike's own modes); designed for a measurement " +
      `${(1e3 * res.data.designed_delay_s).toFixed(1)} ms late` +
      (res.data.delay_margin_s > 0
        ? ` (identified ${(1e3 * (res.data.designed_delay_s - res.data.delay_margin_s)).toFixed(1)}` +
          ` ms + margin ${(1e3 * res.data.delay_margin_s).toFixed(1)} ms)`
        : "");
    this.delayCheck.textContent = delayCheckText(res.data.delay_check);
    return res;
  }

  showTunings(tunings) {
    const buttons = Object.entries(tunings).map(([name, values]) => {
      const b = el("button", { type: "button", id: `controller-tuning-${name}`, text: `${name} tuning` });
      b.addEventListener("click", () =>
        fill(this.cinputs, { ...values, kind: "transparent", dob_order: String(values.dob_order) }, 6),
      );
      return b;
    });
    this.tunings.replaceChildren(...buttons);
  }

  async submitController() {
    const body = readValues(this.cinputs);
    body.dob_order = Number(body.dob_order);
    this.capply.disabled = true;
    const res = await put("/api/controller", body);
    this.capply.disabled = false;
    if (res.ok) {
      clearErrors("controller", this.cinputs);
      toast(`controller ${res.data.kind}`, "ok");
      await this.loadController(true);
      return;
    }
    showErrors("controller", this.cinputs, res, Object.keys(body));
    if (res.data?.closed_loop_poles) {
      const worst = Math.max(...res.data.closed_loop_poles.map((p) => Math.hypot(p.real, p.imag)));
      document.getElementById("controller-form-error").textContent +=
        ` — largest |z| ${worst.toFixed(4)} over ${res.data.closed_loop_poles.length} poles`;
    }
    await this.loadController(true); // what the loop really runs with
  }

  show(data) {
    fill(this.inputs, data, 6);
    this.poles.replaceChildren(
      ...(data.closed_loop_poles || []).map((p) => el("li", { text: poleText(p) })),
    );
  }

  async submit() {
    const body = readValues(this.inputs);
    this.apply.disabled = true;
    const res = await put("/api/gains", body);
    this.apply.disabled = false;
    if (res.ok) {
      clearErrors("gains", this.inputs);
      this.show(res.data);
      toast("gains applied", "ok");
      return;
    }
    showErrors("gains", this.inputs, res, Object.keys(body));
    if (res.data?.closed_loop_poles) {
      const txt = res.data.closed_loop_poles.map(poleText).join("; ");
      document.getElementById("gains-form-error").textContent += ` — poles: ${txt}`;
    }
    await this.load(); // what the loop really runs with
  }
}
