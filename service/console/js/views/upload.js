// Upload a drive-log archive (drop it or choose it), see what the validator found, then
// start a job on it.

import { api, uploadLog, waitValidated } from "../api.js";
import { announce, fmt, h, table } from "../dom.js";

export async function uploadView(main, ctx) {
  const input = h("input", { id: "archive", type: "file", accept: ".tar,.tar.gz,.tgz,.zip" });
  const zone = h("label", { class: "dropzone", for: "archive" },
    h("strong", { text: "Drop a drive-log archive here" }),
    h("span", { class: "muted", text: "or press Enter or click to choose one (.tar, .tar.gz or .zip)" }),
    input);
  const bar = h("progress", { max: "1", value: "0", hidden: true, "aria-label": "upload progress" });
  const barText = h("span", { class: "muted", "aria-live": "polite" });
  const outcome = h("div");
  main.append(h("h1", { text: "Upload a drive log" }), zone, h("p", {}, bar, " ", barText), outcome);

  for (const type of ["dragenter", "dragover"]) {
    zone.addEventListener(type, (e) => { e.preventDefault(); zone.classList.add("over"); });
  }
  for (const type of ["dragleave", "drop"]) {
    zone.addEventListener(type, () => zone.classList.remove("over"));
  }
  zone.addEventListener("drop", (e) => {
    e.preventDefault();
    if (e.dataTransfer.files.length) send(e.dataTransfer.files[0]);
  });
  input.addEventListener("change", () => { if (input.files.length) send(input.files[0]); });

  async function send(file) {
    outcome.replaceChildren();
    bar.hidden = false;
    bar.value = 0;
    barText.textContent = `Uploading ${file.name}…`;
    try {
      const stored = await uploadLog(file, (sent, total) => {
        bar.value = total ? sent / total : 0;
        barText.textContent = sent >= total ? `Storing ${file.name}…` : `Uploading ${file.name}: ${Math.round(100 * sent / total)} %`;
      });
      barText.textContent = `Validating ${file.name}…`;
      const log = await waitValidated(stored, ctx.signal);
      bar.value = 1;
      barText.textContent = `${file.name} uploaded and valid.`;
      announce("Upload accepted");
      showSummary(log);
    } catch (err) {
      bar.hidden = true;
      barText.textContent = "";
      outcome.replaceChildren(h("div", { class: "alert", role: "alert" },
        h("strong", { text: `${file.name} was not accepted: ` }), err.message,
        err.problems && err.problems.length
          ? h("ul", { class: "problems" }, err.problems.map((p) => h("li", {},
            p.where ? h("code", { text: p.where }) : null, p.where ? ": " : "", p.message,
            p.severity === "warning" ? " (warning)" : "")))
          : null));
    }
  }

  function showSummary(log) {
    const sm = log.summary;
    const method = h("select", { id: "job-method" }, ["soac", "moisst"].map((m) => h("option", { value: m, text: m })));
    const preset = h("select", { id: "job-preset" }, ["cpu", "gpu", "paper"].map((p) => h("option", { value: p, text: p })));
    const config = h("textarea", { id: "job-config", placeholder: '{"epochs": 12}', "aria-describedby": "config-help" });
    const error = h("p", { class: "alert", role: "alert", hidden: true });
    const start = h("button", { type: "submit", class: "primary", text: "Start a calibration job" });
    outcome.replaceChildren(
      h("h2", { text: `Drive log ${log.id}` }),
      h("p", {}, `${log.name}: ${fmt(sm.duration_s, 1)} s, ${fmt(sm.distance_m, 0)} m at ${fmt(sm.mean_speed_mps, 1)} m/s, heading change ${fmt(sm.heading_change_deg, 0)}°, `,
        sm.has_ground_truth ? "with ground truth." : "no ground truth.", log.vehicle_id ? ` Vehicle ${log.vehicle_id}.` : ""),
      table("Sensors", ["Sensor", "Type", "Frames", "Dropped", "Rate (Hz)", "Detail"],
        sm.sensors.map((x) => [x.id, x.type, String(x.frames), String(x.dropped), fmt(x.rate_hz, 1), x.detail]), [2, 3, 4]),
      (log.warnings || []).length ? h("div", { class: "notice" }, h("strong", { text: "Warnings" }), h("ul", {}, log.warnings.map((w) => h("li", { text: w })))) : null,
      h("form", {
        class: "inline",
        onsubmit: async (e) => {
          e.preventDefault();
          error.hidden = true;
          let overrides = {};
          if (config.value.trim()) {
            try { overrides = JSON.parse(config.value); } catch (err) {
              error.hidden = false;
              error.textContent = `Config overrides: not JSON (${err.message}).`;
              config.focus();
              return;
            }
          }
          start.disabled = true;
          try {
            const job = await api("/v1/jobs", { method: "POST", json: { drive_log_id: log.id, method: method.value, preset: preset.value, config: overrides } });
            ctx.go(`#/jobs/${encodeURIComponent(job.id)}`);
          } catch (err) {
            start.disabled = false;
            error.hidden = false;
            error.textContent = `The job was not started: ${err.message}` + (err.problems || []).map((p) => ` ${p.where}: ${p.message}.`).join("");
          }
        },
      },
      h("label", { for: "job-method" }, "Method", method),
      h("label", { for: "job-preset" }, "Preset", preset),
      h("label", { for: "job-config" }, "Config overrides (JSON, optional)", config),
      start),
      h("p", { id: "config-help", class: "muted", text: "Overrides set fields of the preset, e.g. {\"epochs\": 12}; docs/api.md lists them." }),
      error,
    );
  }
}
