// The choices of every kind (observers, rider profiles, vehicles, ...) come from the registries
// behind GET /api/kinds: written once in the backend, never repeated here.

import { get } from "./api.js";
import { el } from "./forms.js";

let cached = null;

// { observers: {default, choices: [{name, label, description}]}, riders, vehicles, ... }
export async function loadKinds() {
  if (cached === null) {
    const res = await get("/api/kinds");
    if (!res.ok) return null; // try again on the next load
    cached = res.data;
  }
  return cached;
}

// Replace a <select>'s options with a kind's choices, keeping the selection when it still exists.
export function setChoices(select, list) {
  const keep = select.value;
  select.replaceChildren(
    ...list.choices.map((c) => el("option", { value: c.name, text: c.name, title: `${c.label}: ${c.description}` })),
  );
  const names = list.choices.map((c) => c.name);
  select.value = names.includes(keep) ? keep : list.default;
}
