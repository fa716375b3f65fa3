// Virtual bike speed (PUT /api/speed) and, on the simulated rig, the virtual rider's scenario
// (PUT /api/rider).

import { put } from "../api.js";
import { buildFields, clearErrors, el, fill, readValues, showErrors } from "../forms.js";
import { loadKinds, setChoices } from "../kinds.js";
import { toast } from "../status.js";

const RIDER_FIELDS = [
  {
    name: "profile",
    label: "profile",
    kind: "select",
    options: [], // from GET /api/kinds
  },
  {
    name: "balance",
    label: "balancing rider",
    kind: "select",
    options: ["on", "off"],
    title: "a virtual rider who keeps the bike up (LQR steer torque on the bike model), the profile on top",
  },
  { name: "torque_nm", label: "torque", unit: "N m", placeholder: "0" },
  { name: "start_s", label: "start after", unit: "s", placeholder: "0" },
  { name: "frequency_hz", label: "frequency (sine)", unit: "Hz", placeholder: "0.5" },
  { name: "ramp_rate_nm_per_s", label: "ramp rate", unit: "N m/s", placeholder: "5" },
  { name: "stiffness_nm_per_rad", label: "stiffness (blocked)", unit: "N m/rad", placeholder: "300" },
  { name: "damping_nm_s_per_rad", label: "damping (blocked)", unit: "N m s/rad", placeholder: "3" },
];

export class SpeedPanel {
  constructor(root) {
    const form = el("form", { id: "speed-form", novalidate: true });
    this.inputs = buildFields(form, "speed", [{ name: "speed_m_s", label: "forward speed", unit: "m/s" }]);
    this.apply = el("button", { type: "submit", id: "speed-apply", text: "Set speed" });
    form.append(this.apply);
    root.append(form);
    this.loaded = false;
    form.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.submit();
    });
  }

  // The field follows the status until the operator starts typing.
  update(status) {
    const input = this.inputs.speed_m_s;
    if (document.activeElement !== input && !input.classList.contains("invalid")) {
      fill(this.inputs, { speed_m_s: status.speed_m_s }, 4);
    }
  }

  async submit() {
    const body = readValues(this.inputs);
    const res = await put("/api/speed", body);
    if (res.ok) {
      clearErrors("speed", this.inputs);
      toast(`speed set to ${res.data.speed_m_s} m/s`, "ok");
      this.inputs.speed_m_s.blur();
    } else {
      showErrors("speed", this.inputs, res, ["speed_m_s"]);
    }
  }
}

// Which virtual bike runs (PUT /api/vehicle, disarmed only): Sharp's motorcycle or the bicycle.
export class VehiclePanel {
  constructor(root) {
    const form = el("form", { id: "vehicle-form", novalidate: true });
    this.inputs = buildFields(form, "vehicle", [{ name: "vehicle", label: "vehicle", kind: "select", options: [] }]);
    this.apply = el("button", { type: "submit", id: "vehicle-apply", text: "Set vehicle" });
    form.append(this.apply);
    root.append(form);
    loadKinds().then((kinds) => {
      if (kinds) setChoices(this.inputs.vehicle, kinds.vehicles);
    });
    form.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.submit();
    });
  }

  // The select follows the status until the operator picks another vehicle.
  update(status) {
    const select = this.inputs.vehicle;
    if (document.activeElement !== select && status.vehicle && [...select.options].some((o) => o.value === status.vehicle)) {
      select.value = status.vehicle;
    }
  }

  async submit() {
    const body = readValues(this.inputs);
    const res = await put("/api/vehicle", body);
    if (res.ok) {
      clearErrors("vehicle", this.inputs);
      toast(`vehicle: ${res.data.vehicle} at ${res.data.speed_m_s} m/s`, "ok");
      this.inputs.vehicle.blur();
    } else {
      showErrors("vehicle", this.inputs, res, ["vehicle"]);
    }
  }
}

export class RiderPanel {
  constructor(root) {
    this.note = el("p", { class: "note", id: "rider-note" });
    const form = el("form", { id: "rider-form", novalidate: true });
    this.inputs = buildFields(form, "rider", RIDER_FIELDS);
    this.apply = el("button", { type: "submit", id: "rider-apply", text: "Apply scenario" });
    form.append(this.apply);
    root.append(this.note, form);
    this.form = form;
    fill(this.inputs, { balance: "on" });
    loadKinds().then((kinds) => {
      if (kinds) setChoices(this.inputs.profile, kinds.riders);
    });
    form.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.submit();
    });
  }

  update(status) {
    const simulated = status.rig_kind === "simulated";
    this.form.hidden = !simulated;
    this.note.textContent = simulated
      ? "Virtual rider on the simulated rig; the true torque appears in the rider-torque plot."
      : "Real rig: the rider is a person, no scenario to set.";
  }

  async submit() {
    const body = readValues(this.inputs, { skipEmpty: true });
    body.balance = body.balance === "on";
    const res = await put("/api/rider", body);
    if (res.ok) {
      clearErrors("rider", this.inputs);
      toast(`rider: ${res.data.profile}${res.data.balance ? " + balancing" : ""}`, "ok");
    } else {
      showErrors("rider", this.inputs, res, Object.keys(body));
    }
  }
}
