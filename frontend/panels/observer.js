// Rider-torque observer: Luenberger (paper eq. 18–20) or Kalman, designed from a settling
// time and overshoot. PUT /api/observer; errors next to the fields, then re-read.

import { get, put } from "../api.js";
import { buildFields, clearErrors, el, fill, poleText, readValues, showErrors } from "../forms.js";
import { loadKinds, setChoices } from "../kinds.js";
import { toast } from "../status.js";

const FIELDS = [
  { name: "kind", label: "observer", kind: "select", options: [] }, // from GET /api/kinds
  { name: "settling_time_s", label: "settling time", unit: "s", title: "paper: 0.2 s" },
  { name: "overshoot", label: "overshoot", unit: "fraction", title: "paper: below 0.05" },
];

export class ObserverPanel {
  constructor(root) {
    const form = el("form", { id: "observer-form", novalidate: true });
    this.inputs = buildFields(form, "observer", FIELDS);
    this.apply = el("button", { type: "submit", id: "observer-apply", text: "Apply observer" });
    form.append(this.apply);
    this.poles = el("ul", { class: "poles", id: "observer-poles" });
    root.append(form, el("h4", { text: "Error poles (z)" }), this.poles);
    form.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.submit();
    });
  }

  async load() {
    const kinds = await loadKinds();
    if (kinds) setChoices(this.inputs.kind, kinds.observers);
    const res = await get("/api/observer");
    if (res.ok) this.show(res.data);
    return res;
  }

  show(data) {
    fill(this.inputs, data, 6);
    this.poles.replaceChildren(...(data.poles || []).map((p) => el("li", { text: poleText(p) })));
  }

  async submit() {
    const body = readValues(this.inputs);
    this.apply.disabled = true;
    const res = await put("/api/observer", body);
    this.apply.disabled = false;
    if (res.ok) {
      clearErrors("observer", this.inputs);
      this.show(res.data);
      toast(`observer: ${res.data.kind} applied`, "ok");
      return;
    }
    showErrors("observer", this.inputs, res, Object.keys(body));
    await this.load();
  }
}
