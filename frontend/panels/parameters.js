// The handlebar parameters the estimators and the PID use now, and where they came from.

import { get } from "../api.js";
import { el } from "../forms.js";

const sig = (x) => (x == null || !Number.isFinite(x) ? "—" : String(+Number(x).toPrecision(5)));

const ROWS = [
  ["inertia_kg_m2", "J_eq", "kg m²"],
  ["viscous_nm_s_per_rad", "β'_eq (incl. back-EMF)", "N m s/rad"],
  ["beta_eq_nm_s_per_rad", "β_eq (mechanical)", "N m s/rad"],
  ["coulomb_nm", "β_s", "N m"],
  ["coulomb_pos_nm", "f₊ (dry friction, turning +)", "N m"],
  ["coulomb_neg_nm", "f₋ (dry friction, turning −)", "N m"],
  ["delay_ms", "delay (command → measurement)", "ms"],
];
const RIG = [
  ["resistance_ohm", "R", "Ω"],
  ["inductance_h", "L", "H"],
  ["torque_constant_nm_per_a", "k_t", "N m/A"],
  ["back_emf_v_s_per_rad", "k_e", "V s/rad"],
  ["gear_ratio", "N_1", ""],
];

export class ParametersPanel {
  constructor(root) {
    this.table = el("table", { id: "params-table", class: "results" });
    this.provenance = el("p", { id: "params-provenance", class: "note" });
    this.rig = el("table", { id: "params-rig", class: "results" });
    root.append(this.table, this.provenance, el("h4", { text: "Rig constants" }), this.rig);
    this.lastKey = null;
  }

  async load() {
    const res = await get("/api/parameters");
    if (res.ok) this.show(res.data);
  }

  // From the status (twice a second): redraw only when the applied set changed.
  update(status) {
    if (status.parameters) this.show(status.parameters);
  }

  show(p) {
    const key = JSON.stringify(p);
    if (key === this.lastKey) return;
    this.lastKey = key;
    if (p.delay_s != null) p = { ...p, delay_ms: 1000 * p.delay_s };
    this.table.replaceChildren(
      ...ROWS.filter(([k]) => k in p).map(([k, label, unit]) =>
        el("tr", { "data-param": k }, el("th", { text: label }), el("td", { text: sig(p[k]) }), el("td", { class: "unit", text: unit })),
      ),
    );
    const pv = p.provenance || {};
    let text = `source: ${pv.source ?? "?"}`;
    if (pv.run_id) text += `, run ${pv.run_id}`;
    if (pv.method) text += `, method ${pv.method}`;
    if (pv.applied_at) text += `, applied ${pv.applied_at}`;
    this.provenance.textContent = text;
    const rig = p.rig || {};
    this.rig.replaceChildren(
      ...RIG.filter(([k]) => k in rig).map(([k, label, unit]) =>
        el("tr", {}, el("th", { text: label }), el("td", { text: sig(rig[k]) }), el("td", { class: "unit", text: unit })),
      ),
    );
  }
}
