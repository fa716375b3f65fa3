// Small helpers for the settings forms: labelled fields with an error slot next to each,
// values sent as typed (the backend validates), and the backend's 422 errors shown per field.

import { clearToast } from "./status.js";

export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v == null || v === false) continue;
    if (k === "class") node.className = v;
    else if (k === "text") node.textContent = v;
    else node.setAttribute(k, v === true ? "" : v);
  }
  node.append(...children);
  return node;
}

// specs: [{name, label, unit, kind: "number"|"select", options, placeholder, title}]
export function buildFields(container, prefix, specs) {
  const inputs = {};
  for (const s of specs) {
    const id = `${prefix}-${s.name}`;
    let input;
    if (s.kind === "select") {
      input = el("select", { id, name: s.name });
      for (const o of s.options) input.append(el("option", { value: o, text: o }));
    } else {
      // type=text: what the operator typed reaches the backend, which owns the validation.
      input = el("input", {
        id,
        name: s.name,
        type: "text",
        inputmode: "decimal",
        autocomplete: "off",
        placeholder: s.placeholder,
      });
    }
    const label = el("label", { for: id, title: s.title }, s.label);
    if (s.unit) label.append(" ", el("span", { class: "unit", text: `[${s.unit}]` }));
    const error = el("div", { class: "field-error", id: `${id}-error`, role: "alert" });
    container.append(el("div", { class: "field", "data-field": s.name }, label, input, error));
    inputs[s.name] = input;
  }
  container.append(el("div", { class: "form-error", id: `${prefix}-form-error`, role: "alert" }));
  return inputs;
}

// A number when it parses as one, otherwise the raw text (the backend then says what is wrong).
// Empty fields are left out when skipEmpty (optional overrides).
export function readValues(inputs, { skipEmpty = false } = {}) {
  const out = {};
  for (const [name, input] of Object.entries(inputs)) {
    const raw = input.value.trim();
    if (input.tagName === "SELECT") {
      out[name] = raw;
      continue;
    }
    if (raw === "" && skipEmpty) continue;
    const n = Number(raw);
    out[name] = raw !== "" && Number.isFinite(n) ? n : raw;
  }
  return out;
}

export function fill(inputs, data, digits = null) {
  for (const [name, input] of Object.entries(inputs)) {
    if (!(name in data) || data[name] == null) continue;
    const v = data[name];
    input.value = typeof v === "number" && digits != null ? String(+v.toPrecision(digits)) : String(v);
  }
}

export function clearErrors(prefix, inputs) {
  for (const name of Object.keys(inputs)) {
    document.getElementById(`${prefix}-${name}-error`).textContent = "";
    inputs[name].classList.remove("invalid");
  }
  document.getElementById(`${prefix}-form-error`).textContent = "";
}

// Show a failed response: each errors[] entry next to its field, the message under the form.
// Without errors[] (e.g. unstable gains) the fields that were sent are marked.
export function showErrors(prefix, inputs, res, sentFields = []) {
  clearErrors(prefix, inputs);
  const d = res.data || {};
  let placed = false;
  for (const e of d.errors || []) {
    const name = String(e.field || "").split(".").pop();
    const slot = document.getElementById(`${prefix}-${name}-error`);
    if (slot) {
      slot.textContent = e.message;
      inputs[name].classList.add("invalid");
      placed = true;
    }
  }
  const msg = res.status === 401 ? "unauthorized: enter the access token" : d.message || d.code;
  // A refusal without errors[] that concerns one field (e.g. a speed beyond the configured
  // range) is said next to that field too.
  const sent = sentFields.filter((n) => inputs[n]);
  if (!placed && sent.length === 1 && res.status !== 401) {
    const slot = document.getElementById(`${prefix}-${sent[0]}-error`);
    if (slot) slot.textContent = msg || `HTTP ${res.status}`;
  }
  if (!placed) for (const name of sent) inputs[name].classList.add("invalid");
  document.getElementById(`${prefix}-form-error`).textContent = msg || `HTTP ${res.status}`;
  clearToast(); // an earlier "applied" message must not stand next to a refusal
}

export function poleText(p) {
  const re = Number(p.real);
  const im = Number(p.imag);
  const sign = im < 0 ? "−" : "+";
  const abs = p.abs == null ? Math.hypot(re, im) : p.abs;
  return `${re.toFixed(4)} ${sign} ${Math.abs(im).toFixed(4)}j  (|z| = ${abs.toFixed(4)})`;
}
