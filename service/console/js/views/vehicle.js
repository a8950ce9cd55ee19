// A vehicle: its accepted calibrations over time, the drift of each sensor from the first
// one as plots, and its jobs.

import { ApiError, api } from "../api.js";
import { facts, fmt, fmtTime, h, stateBadge, table, verdictBadge } from "../dom.js";
import { linePlot } from "../plot.js";

const enc = encodeURIComponent;

export async function vehicleView(main, vehicleId, ctx) {
  main.append(h("h1", { text: `Vehicle ${vehicleId}` }));
  let history;
  try {
    history = await api(`/v1/vehicles/${enc(vehicleId)}/calibrations`, { signal: ctx.signal });
  } catch (err) {
    if (err instanceof ApiError && err.status === 404) {
      main.append(h("p", { class: "alert", role: "alert", text: `No vehicle ${vehicleId} is visible with this key: none of this tenant's logs names it.` }));
      return;
    }
    throw err;
  }
  const cur = history.current;
  main.append(
    h("h2", { text: "Current calibration" }),
    cur
      ? facts([
        ["From job", h("a", { href: `#/jobs/${enc(cur.job_id)}`, text: cur.job_id })],
        ["Accepted", fmtTime(cur.accepted_at)],
        ["Verdict then", verdictBadge(cur.verdict)],
        cur.override ? ["Accepted despite an unreliable verdict because", cur.override] : null,
      ])
      : h("p", { class: "notice", text: "No calibration of this vehicle has been accepted yet; its jobs start from their logs' priors." }),
  );

  const oldestFirst = [...history.calibrations].reverse();
  // The reference sensor never moves: a sensor without any drift is left out of the plots.
  const sensors = [...new Set(oldestFirst.flatMap((c) => Object.entries(c.drift_from_first)
    .filter(([, d]) => d.rotation_deg > 0 || d.translation_m > 0 || d.time_offset_ms !== 0)
    .map(([sid]) => sid)))].sort();
  // x is the calibration's place in the history (1 = first), labelled with its date.
  const series = (pick) => sensors.map((sid) => ({
    name: sid,
    points: oldestFirst.map((c, i) => [i + 1, sid in c.drift_from_first ? pick(c.drift_from_first[sid]) : NaN]),
  }));
  const tick = (x) => `#${x}`;
  const detail = (x) => (oldestFirst[x - 1] ? `#${x}, ${fmtTime(oldestFirst[x - 1].accepted_at)}` : `#${x}`);
  main.append(
    h("h2", { text: "Drift since the first accepted calibration" }),
    oldestFirst.length < 2
      ? h("p", { class: "muted", text: "Drift shows once two calibrations have been accepted." })
      : h("div", { class: "plots" },
        linePlot(series((d) => d.rotation_deg), { title: "Rotation drift per sensor", xLabel: "accepted calibration", yLabel: "degrees", xFormat: tick, xDetail: detail, integerX: true }),
        linePlot(series((d) => 100 * d.translation_m), { title: "Translation drift per sensor", xLabel: "accepted calibration", yLabel: "cm", xFormat: tick, xDetail: detail, integerX: true })),
    h("h2", { text: "Accepted calibrations" }),
    history.calibrations.length
      ? table("Newest first", ["Accepted", "Job", "Verdict", "Override", "Largest drift from the first"],
        history.calibrations.map((c) => {
          const worst = Object.entries(c.drift_from_first).filter(([, d]) => d.rotation_deg > 0 || d.translation_m > 0)
            .sort((a, b) => b[1].rotation_deg - a[1].rotation_deg)[0];
          return [
            h("span", {}, fmtTime(c.accepted_at), c.current ? h("strong", { text: " (current)" }) : null),
            h("a", { href: `#/jobs/${enc(c.job_id)}`, text: c.job_id }),
            verdictBadge(c.verdict),
            c.override || "—",
            worst ? `${worst[0]}: ${fmt(worst[1].rotation_deg)}° · ${fmt(100 * worst[1].translation_m, 1)} cm` : "—",
          ];
        }))
      : h("p", { class: "muted", text: "None yet." }),
  );

  const jobs = await api(`/v1/jobs?vehicle_id=${enc(vehicleId)}&limit=100`, { signal: ctx.signal });
  main.append(
    h("h2", { text: "Jobs" }),
    table(`${jobs.total} job${jobs.total === 1 ? "" : "s"}, newest first`, ["Job", "State", "Verdict", "Created"],
      jobs.items.map((j) => [h("a", { href: `#/jobs/${enc(j.id)}`, text: j.id }), stateBadge(j.state), verdictBadge(j.verdict), fmtTime(j.created_at)])),
  );
}
