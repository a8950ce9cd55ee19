// The tenant's jobs, newest first, filterable by state and vehicle. Active jobs follow
// their event streams (a few at a time: a browser keeps about six connections per host);
// the list itself is read again every few seconds for new jobs and the rest.

import { api, followEvents, isTerminal } from "../api.js";
import { announce, fmtTime, h, stateBadge, verdictBadge } from "../dom.js";

const STATES = ["", "queued", "running", "succeeded", "failed", "cancelled"];
const MAX_STREAMS = 3;
const REFRESH_MS = 5000;

export function progressCell(job) {
  const p = job.progress;
  const fraction = p ? p.fraction : 0;
  const text = job.state === "succeeded" ? "done"
    : p && p.steps ? `${Math.round(100 * fraction)} % · ${p.phase}` : job.state === "queued"
      ? (job.queue_position === null || job.queue_position === undefined ? "waiting" : `position ${job.queue_position + 1} in queue`) : "—";
  return h("span", {},
    h("progress", { max: "1", value: String(job.state === "succeeded" ? 1 : fraction), "aria-label": `progress of ${job.id}` }),
    " ", h("span", { class: "muted", text }));
}

export function cancelButton(job, ctx, after) {
  if (isTerminal(job.state)) return null;
  return h("button", {
    type: "button", class: "danger", text: "Cancel", "aria-label": `Cancel job ${job.id}`,
    onclick: async (e) => {
      e.currentTarget.disabled = true;
      try {
        await api(`/v1/jobs/${encodeURIComponent(job.id)}:cancel`, { method: "POST" });
        announce(`Cancelling ${job.id}`);
        after();
      } catch (err) { ctx.fail(err); }
    },
  });
}

export async function jobsView(main, params, ctx) {
  const state = params.get("state") || "";
  const vehicle = params.get("vehicle") || "";
  const stateSelect = h("select", { id: "filter-state", name: "state" },
    STATES.map((st) => h("option", { value: st, selected: st === state, text: st || "any" })));
  const vehicleInput = h("input", { id: "filter-vehicle", name: "vehicle", value: vehicle, placeholder: "all vehicles" });
  const apply = () => {
    const q = new URLSearchParams();
    if (stateSelect.value) q.set("state", stateSelect.value);
    if (vehicleInput.value.trim()) q.set("vehicle", vehicleInput.value.trim());
    ctx.go(`#/jobs${q.toString() ? `?${q}` : ""}`);
  };
  stateSelect.addEventListener("change", apply);
  const tbody = h("tbody");
  const status = h("p", { class: "muted", "aria-live": "polite" });
  main.append(
    h("h1", { text: "Jobs" }),
    h("form", { class: "inline", role: "search", "aria-label": "Filter jobs", onsubmit: (e) => { e.preventDefault(); apply(); } },
      h("label", { for: "filter-state" }, "State", stateSelect),
      h("label", { for: "filter-vehicle" }, "Vehicle", vehicleInput),
      h("button", { type: "submit", text: "Filter" })),
    status,
    h("div", { class: "table-wrap" }, h("table", {},
      h("caption", { text: "Newest first" }),
      h("thead", {}, h("tr", {}, ["Job", "Vehicle", "State", "Progress", "Verdict", "Created", "Actions"]
        .map((t) => h("th", { scope: "col", text: t })))),
      tbody)),
  );

  const rows = new Map();
  const streams = new Map();
  let limit = 50;

  function row(job) {
    const tr = h("tr", { "data-job": job.id },
      h("th", { scope: "row" }, h("a", { href: `#/jobs/${encodeURIComponent(job.id)}`, text: job.id })),
      h("td", {}, job.vehicle_id ? h("a", { href: `#/vehicles/${encodeURIComponent(job.vehicle_id)}`, text: job.vehicle_id }) : "—"),
      h("td", { class: "cell-state" }, stateBadge(job.state)),
      h("td", { class: "cell-progress" }, progressCell(job)),
      h("td", {}, verdictBadge(job.verdict)),
      h("td", { text: fmtTime(job.created_at) }),
      h("td", { class: "cell-actions" }, cancelButton(job, ctx, load)),
    );
    return tr;
  }

  function update(job) {
    const tr = rows.get(job.id);
    if (!tr) return;
    tr.replaceWith(rows.set(job.id, row(job)).get(job.id));
  }

  function follow(job) {
    if (streams.has(job.id) || streams.size >= MAX_STREAMS || isTerminal(job.state)) return;
    let current = job;
    const done = followEvents(job.id, (type, data) => {
      if (type === "progress") current = { ...current, state: "running", progress: data };
      else if (type === "state") current = { ...current, state: data.state };
      update(current);
      if (type === "state" && isTerminal(data.state)) announce(`${job.id} ${data.state}`);
    }, ctx.signal).catch(() => {}).finally(() => { streams.delete(job.id); });
    streams.set(job.id, done);
  }

  async function load() {
    const q = new URLSearchParams({ limit: String(limit) });
    if (state) q.set("state", state);
    if (vehicle) q.set("vehicle_id", vehicle);
    const page = await api(`/v1/jobs?${q}`, { signal: ctx.signal });
    // Rows whose job did not change stay as they are, so keyboard focus in them survives.
    const next = new Map();
    for (const job of page.items) {
      const key = JSON.stringify([job.state, job.verdict, job.progress?.step, job.progress?.phase, job.queue_position]);
      const old = rows.get(job.id);
      next.set(job.id, old && old.dataset.key === key ? old : row(job));
      next.get(job.id).dataset.key = key;
    }
    const order = [...tbody.children].map((tr) => tr.dataset.job).join(" ");
    if (order === [...next.keys()].join(" ")) {
      for (const [id, tr] of next) if (rows.get(id) !== tr) rows.get(id).replaceWith(tr);
    } else {
      tbody.replaceChildren(...next.values());
    }
    rows.clear();
    for (const [id, tr] of next) rows.set(id, tr);
    status.textContent = page.total === 0
      ? "No jobs match. Upload a drive log to start one."
      : `${page.items.length} of ${page.total} job${page.total === 1 ? "" : "s"}`;
    more.hidden = page.next_page_token === null;
    for (const job of page.items) follow(job);
  }

  const more = h("button", { type: "button", hidden: true, text: "Show more", onclick: () => { limit += 50; load().catch(ctx.fail); } });
  main.append(h("div", { class: "actions" }, more));
  await load();
  const timer = setInterval(() => { load().catch(() => {}); }, REFRESH_MS);
  ctx.signal.addEventListener("abort", () => clearInterval(timer));
}
