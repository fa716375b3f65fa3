// Recordings: start/stop, list, download (RUN.csv and its JSON sidecar), and open one in the
// dashboard's plots (with a scrubber) without leaving the page.

import { errorText, get, post } from "../api.js";
import { el } from "../forms.js";
import { toast } from "../status.js";

const MAX_REPLAY_ROWS = 30000; // longer recordings are decimated for the browser

// RUN.csv → samples (objects keyed by the telemetry field names of the header).
export function parseRunCsv(text) {
  const lines = text.split("\n").filter((l) => l.length);
  if (!lines.length) return [];
  const head = lines[0].split(",");
  const step = Math.max(1, Math.ceil((lines.length - 1) / MAX_REPLAY_ROWS));
  const out = [];
  for (let i = 1; i < lines.length; i += step) {
    const cells = lines[i].split(",");
    const s = {};
    head.forEach((name, j) => {
      const c = cells[j];
      if (c === undefined || c === "" || c === "nan" || c === "inf" || c === "-inf") s[name] = null;
      else if (c === "True" || c === "true") s[name] = true;
      else if (c === "False" || c === "false") s[name] = false;
      else {
        const n = Number(c);
        s[name] = Number.isFinite(n) ? n : c; // mode, fault_code: text
      }
    });
    out.push(s);
  }
  return out;
}

export class RecordingsPanel {
  constructor(root, { onOpen } = {}) {
    this.onOpen = onOpen;
    this.name = el("input", { id: "rec-name", type: "text", placeholder: "name (optional)", autocomplete: "off" });
    this.startBtn = el("button", { id: "rec-start", type: "button", text: "Start recording" });
    this.stopBtn = el("button", { id: "rec-stop", type: "button", text: "Stop", disabled: true });
    this.active = el("div", { id: "rec-active", class: "note" });
    this.table = el("table", { id: "rec-list", class: "results" });
    root.append(el("div", { class: "row" }, this.name, this.startBtn, this.stopBtn), this.active, this.table);
    this.startBtn.addEventListener("click", () => this.start());
    this.stopBtn.addEventListener("click", () => this.stop());
  }

  async start() {
    const name = this.name.value.trim();
    const res = await post("/api/recordings/start", name ? { name } : undefined);
    if (res.ok) toast(`recording ${res.data.recording_id} started`, "ok");
    else toast(`recording refused: ${errorText(res)}`, "error");
    await this.load();
  }

  async stop() {
    const res = await post("/api/recordings/stop");
    if (res.ok) toast(`recording ${res.data.recording_id} stopped: ${res.data.rows} rows`, "ok");
    else toast(`stop refused: ${errorText(res)}`, "error");
    await this.load();
  }

  update(status) {
    const rec = status.recording;
    this.stopBtn.disabled = !rec;
    this.startBtn.disabled = !!rec;
    this.active.textContent = !rec
      ? "not recording"
      : rec.failed // a failed write ended it: said until Stop acknowledges it
        ? `recording ${rec.recording_id} FAILED (${rec.failed.reason}: ${rec.failed.detail}): ${rec.rows} complete rows kept; press Stop`
        : `recording ${rec.recording_id}: ${rec.rows} rows`;
    this.active.classList.toggle("bad", !!(rec && rec.failed));
  }

  openButton(r) {
    const b = el("button", { type: "button", class: "rec-open", text: "view", title: "show it in the plots" });
    b.disabled = !!r.active;
    b.addEventListener("click", () => this.open(r.recording_id));
    return b;
  }

  async open(id) {
    const res = await fetch(`/api/recordings/${encodeURIComponent(id)}/run.csv`, { cache: "no-store" });
    if (!res.ok) {
      toast(`cannot open ${id}: HTTP ${res.status}`, "error");
      return;
    }
    const samples = parseRunCsv(await res.text());
    if (!samples.length) {
      toast(`${id} has no rows`, "error");
      return;
    }
    this.onOpen?.(id, samples);
    toast(`showing ${id} in the plots (${samples.length} samples): drag the scrubber`, "ok");
  }

  async load() {
    const res = await get("/api/recordings");
    if (!res.ok) return;
    const head = el("tr", {}, ...["id", "started", "rows", "gaps", "", "download"].map((t) => el("th", { text: t })));
    const rows = [head];
    for (const r of [...(res.data.recordings || [])].reverse()) {
      const id = encodeURIComponent(r.recording_id);
      const links = el(
        "td",
        {},
        el("a", { href: `/api/recordings/${id}/run.csv`, download: `${r.recording_id}.csv`, text: "RUN.csv" }),
        " ",
        el("a", { href: `/api/recordings/${id}/sidecar.json`, download: `${r.recording_id}.json`, text: "sidecar" }),
      );
      rows.push(
        el(
          "tr",
          { "data-recording": r.recording_id },
          el("td", { text: r.active ? `${r.recording_id} ●` : r.recording_id }),
          el("td", { text: (r.started_at || "").replace("T", " ").slice(0, 19) }),
          el("td", { text: String(r.rows ?? "—") }),
          el("td", { text: String(r.gaps ?? "—") }),
          el("td", {}, this.openButton(r)),
          links,
        ),
      );
    }
    this.table.replaceChildren(...rows);
  }
}
