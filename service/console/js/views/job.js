// One job: its state and progress live from the event stream, and once it succeeded the
// per-sensor table, the reprojection previews (prior beside result, per frame), the losses
// over the run, and accepting the result as the vehicle's calibration.

import { ApiError, api, followEvents, imageUrl, isTerminal } from "../api.js";
import { announce, facts, fmt, fmtDuration, fmtTime, h, stateBadge, table, verdictBadge } from "../dom.js";
import { linePlot } from "../plot.js";
import { cancelButton, progressCell } from "./jobs.js";

const enc = encodeURIComponent;

export async function jobView(main, jobId, ctx) {
  let job;
  try {
    job = await api(`/v1/jobs/${enc(jobId)}`, { signal: ctx.signal });
  } catch (err) {
    if (err instanceof ApiError && err.status === 404) {
      main.append(h("h1", { text: `Job ${jobId}` }),
        h("p", { class: "alert", role: "alert", text: `No job ${jobId} is visible with this key: it does not exist, or it belongs to another tenant.` }),
        h("p", {}, h("a", { href: "#/jobs", text: "Back to the jobs" })));
      return;
    }
    throw err;
  }
  const header = h("div");
  const body = h("div");
  main.append(h("h1", { text: `Job ${job.id}` }), header, body);

  let history = [];
  const lossBox = h("section", { "aria-labelledby": "losses-title" });

  function drawHeader() {
    const p = job.progress;
    header.replaceChildren(...[
      facts([
        ["State", stateBadge(job.state)],
        ["Progress", progressCell(job)],
        p && !isTerminal(job.state) ? ["Time left", p.eta_s === null ? "—" : `about ${fmtDuration(p.eta_s)}`] : null,
        ["Vehicle", job.vehicle_id ? h("a", { href: `#/vehicles/${enc(job.vehicle_id)}`, text: job.vehicle_id }) : "—"],
        ["Drive log", job.drive_log_id],
        ["Method", `${job.method} (${job.preset} preset)`],
        ["Created", fmtTime(job.created_at)],
        ["Started", fmtTime(job.started_at)],
        ["Finished", fmtTime(job.finished_at)],
        ["Attempts", String(job.attempts)],
        ["Prior from", job.prior_source || "—"],
        ["Verdict", verdictBadge(job.verdict)],
        job.accepted_at ? ["Accepted", fmtTime(job.accepted_at)] : null,
      ]),
      job.state === "failed"
        ? h("div", { class: "alert", role: "alert" }, h("strong", { text: "The job failed. " }), job.error || "No error was recorded.")
        : null,
      job.state === "cancelled" ? h("p", { class: "notice", role: "status", text: "The job was cancelled; it has no result." }) : null,
      h("div", { class: "actions" }, cancelButton(job, ctx, refresh)),
    ].filter(Boolean));
  }

  function drawLosses() {
    const names = [...new Set(history.flatMap((pt) => Object.keys(pt.losses)))].sort();
    const series = names.map((name) => ({
      name,
      points: history.filter((pt) => name in pt.losses).map((pt) => [pt.step, pt.losses[name]]),
    }));
    lossBox.replaceChildren(
      h("h2", { id: "losses-title", text: "Losses over the run" }),
      linePlot(series, { title: "Training losses by step", xLabel: "step", yLabel: "loss", logY: true, integerX: true, empty: "No training step has reported yet." }),
    );
  }

  async function refresh() {
    job = await api(`/v1/jobs/${enc(job.id)}`, { signal: ctx.signal });
    drawHeader();
  }

  drawHeader();
  history = (await api(`/v1/jobs/${enc(job.id)}/losses`, { signal: ctx.signal })).points;
  body.append(lossBox);
  drawLosses();

  if (isTerminal(job.state)) {
    if (job.state === "succeeded") await drawResult(body, job, ctx, refresh);
    return;
  }
  // Followed in the background: the view is drawn, the events keep it current.
  (async () => {
    let lastDraw = 0;
    await followEvents(job.id, (type, data) => {
      if (type === "progress") {
        job = { ...job, state: "running", progress: data };
        if ((data.phase === "train" || data.phase === "checkpoint") && Object.keys(data.losses || {}).length) {
          history.push({ step: data.step, epoch: data.epoch, losses: data.losses });
        }
        const now = Date.now();
        if (now - lastDraw > 500) { drawHeader(); drawLosses(); lastDraw = now; }
      } else if (type === "state") {
        job = { ...job, state: data.state, error: data.error ?? job.error };
        drawHeader();
        if (isTerminal(data.state)) announce(`Job ${job.id} ${data.state}`);
      }
    }, ctx.signal);
    if (ctx.signal.aborted) return;
    await refresh();
    history = (await api(`/v1/jobs/${enc(job.id)}/losses`, { signal: ctx.signal })).points;
    drawLosses();
    if (job.state === "succeeded") await drawResult(body, job, ctx, refresh);
  })().catch(ctx.fail);
}

function lines(...items) {
  return h("span", { class: "lines" }, items.map((t) => h("span", { text: t })));
}

function sensorRows(result) {
  const gt = result.ground_truth_error || null;
  return Object.entries(result.sensors).map(([sid, s]) => {
    const q = s.quality || {};
    const u = q.uncertainty || {};
    const err = gt && gt.result ? gt.result[sid] : null;
    const reasons = q.reasons || [];
    const c = s.change_from_prior;
    if (sid === result.reference_sensor) {
      return [sid, "reference: defines the frame", "—", "—", "—", h("div", { class: "reasons" }, verdictBadge(q.verdict))];
    }
    return [
      sid,
      lines(`t ${s.translation.map((v) => fmt(v, 3)).join(", ")} m`,
        `q ${s.rotation.map((v) => fmt(v, 4)).join(", ")}`,
        `δ ${fmt(1e3 * s.time_offset_s, 1)} ms`),
      lines(`${fmt(c.rotation_deg)}°`, `${fmt(100 * c.translation_m, 1)} cm`, `${fmt(c.time_offset_ms, 1)} ms`),
      err ? lines(`${fmt(err.rotation_deg)}°`, `${fmt(err.translation_cm, 1)} cm`, `${fmt(err.time_ms, 1)} ms`)
        : (gt ? "—" : "no ground truth"),
      q.uncertainty
        ? lines(`±${fmt(u.rotation_deg)}°`, `±${fmt(u.translation_cm, 1)} cm`,
          u.time_ms === null || u.time_ms === undefined ? "time kept" : `±${fmt(u.time_ms, 1)} ms`)
        : "—",
      h("div", { class: "reasons" }, verdictBadge(q.verdict), reasons.length ? ` ${reasons[0]}` : "",
        reasons.length > 1
          ? h("details", {}, h("summary", { text: `${reasons.length - 1} more reason${reasons.length > 2 ? "s" : ""}` }),
            h("ul", {}, reasons.slice(1).map((r) => h("li", { text: r }))))
          : null),
    ];
  });
}

async function drawResult(body, job, ctx, refresh) {
  const result = await api(`/v1/jobs/${enc(job.id)}/result`, { signal: ctx.signal });
  const section = h("section", { "aria-labelledby": "sensors-title" },
    h("h2", { id: "sensors-title", text: "Per sensor" }),
    table(
      `Estimates against ${result.reference_sensor}; uncertainty is one standard deviation; runtime ${fmtDuration(result.runtime_s)} on ${result.device}`,
      ["Sensor", "Estimate (t, q as w x y z, δ)", "Change from prior", "Error vs ground truth", "Uncertainty (1σ)", "Verdict and reasons"],
      sensorRows(result), [1, 2, 3, 4],
    ),
    (result.warnings || []).length
      ? h("div", { class: "notice" }, h("strong", { text: "Warnings" }), h("ul", {}, result.warnings.map((w) => h("li", { text: w }))))
      : null,
  );
  body.prepend(section);
  section.after(await previews(job, ctx));
  body.append(acceptSection(job, result, ctx, refresh));
}

async function previews(job, ctx) {
  const box = h("section", { "aria-labelledby": "previews-title" }, h("h2", { id: "previews-title", text: "LiDAR reprojection" }));
  const list = (await api(`/v1/jobs/${enc(job.id)}/previews`, { signal: ctx.signal })).previews;
  if (!list.length) {
    box.append(h("p", { class: "muted", text: "No previews: the log has no LiDAR, or no camera's preview could be drawn." }));
    return box;
  }
  const camera = h("select", { id: "preview-camera" }, list.map((p) => h("option", { value: p.sensor, text: p.sensor })));
  const frame = h("select", { id: "preview-frame" });
  const figures = h("div", { class: "previews", "aria-live": "polite" });
  let urls = [];
  ctx.signal.addEventListener("abort", () => urls.forEach((u) => URL.revokeObjectURL(u)));

  function fillFrames() {
    const p = list.find((x) => x.sensor === camera.value);
    frame.replaceChildren(...(p.frames.length ? p.frames : [{ frame: "middle" }]).map((f) => h("option", { value: String(f.frame), text: `frame ${f.frame}` })));
    frame.selectedIndex = Math.floor(frame.options.length / 2);
  }

  async function show() {
    const p = list.find((x) => x.sensor === camera.value);
    const f = p.frames.find((x) => String(x.frame) === frame.value);
    const panels = f
      ? [["Prior", f.prior_url, `LiDAR points over ${p.sensor} frame ${f.frame}, placed with the prior`],
        ["Result", f.calibrated_url, `LiDAR points over ${p.sensor} frame ${f.frame}, placed with the result`]]
      : [["Prior above result", p.url, `LiDAR points over ${p.sensor}: prior above result`]];
    try {
      const loaded = await Promise.all(panels.map(([, url]) => imageUrl(url, ctx.signal)));
      urls.forEach((u) => URL.revokeObjectURL(u));
      urls = loaded;
      figures.replaceChildren(...panels.map(([title, , alt], i) => h("figure", {},
        h("figcaption", { text: title }), h("img", { src: loaded[i], alt }))));
    } catch (err) { ctx.fail(err); }
  }

  camera.addEventListener("change", () => { fillFrames(); show(); });
  frame.addEventListener("change", show);
  fillFrames();
  box.append(
    h("p", { class: "muted", text: "Points are coloured by depth; where a calibration is off, colours spill over object edges." }),
    h("form", { class: "inline", onsubmit: (e) => e.preventDefault() },
      h("label", { for: "preview-camera" }, "Camera", camera),
      h("label", { for: "preview-frame" }, "Frame", frame)),
    figures,
  );
  await show();
  return box;
}

function acceptSection(job, result, ctx, refresh) {
  const box = h("section", { "aria-labelledby": "accept-title" }, h("h2", { id: "accept-title", text: "Accept" }));
  const status = h("div", { role: "status" });
  if (!job.vehicle_id) {
    box.append(h("p", { class: "muted", text: "The drive log names no vehicle, so there is no vehicle calibration to set." }));
    return box;
  }
  if (job.accepted_at) {
    status.append(h("p", { class: "success" }, `Accepted ${fmtTime(job.accepted_at)} as the calibration of `,
      h("a", { href: `#/vehicles/${enc(job.vehicle_id)}`, text: job.vehicle_id }), "."));
  }
  const button = h("button", {
    type: "button", class: "primary", text: job.accepted_at ? "Accept again" : "Accept this result…",
    onclick: () => openDialog(job, result, ctx, async () => {
      await refresh();
      const again = await api(`/v1/jobs/${enc(job.id)}`, { signal: ctx.signal });
      status.replaceChildren(h("p", { class: "success" }, "This result is now the calibration of ",
        h("a", { href: `#/vehicles/${enc(job.vehicle_id)}`, text: job.vehicle_id }), ` (accepted ${fmtTime(again.accepted_at)}).`));
      announce(`Accepted as ${job.vehicle_id}'s calibration`);
    }),
  });
  box.append(h("div", { class: "actions" }, button), status);
  return box;
}

async function openDialog(job, result, ctx, onAccepted) {
  let vehicle = null;
  try {
    vehicle = await api(`/v1/vehicles/${enc(job.vehicle_id)}/calibrations`, { signal: ctx.signal });
  } catch (err) {
    if (!(err instanceof ApiError && err.status === 404)) { ctx.fail(err); return; }
  }
  const current = vehicle?.current;
  const unreliable = result.verdict === "unreliable"
    || Object.values(result.sensors).some((s) => s.quality?.verdict === "unreliable");
  const reason = h("textarea", { id: "override", "aria-required": unreliable ? "true" : undefined, "aria-describedby": "override-help" });
  const error = h("p", { class: "alert", role: "alert", hidden: true });
  const drift = result.drift_from_current && current && result.drift_from_current.from_job === current.job_id
    ? result.drift_from_current.sensors : null;
  const dialog = h("dialog", { "aria-labelledby": "accept-dialog-title" });
  const form = h("form", { method: "dialog" },
    h("h2", { id: "accept-dialog-title", text: `Make this the calibration of ${job.vehicle_id}?` }),
    h("p", { text: current
      ? `It replaces the current calibration, from job ${current.job_id} accepted ${fmtTime(current.accepted_at)}. New jobs of this vehicle will start from it.`
      : `${job.vehicle_id} has no accepted calibration yet; this becomes its first, and new jobs of this vehicle will start from it.` }),
    drift ? table("Change from the current calibration", ["Sensor", "Rotation (°)", "Translation (cm)", "Time offset (ms)"],
      Object.entries(drift).map(([sid, d]) => [sid, fmt(d.rotation_deg), fmt(100 * d.translation_m, 1), fmt(d.time_offset_ms, 1)]), [1, 2, 3]) : null,
    unreliable ? h("div", {},
      h("p", { class: "alert", text: "The verdict is unreliable: the evidence does not support this result. Accepting it needs a reason, kept in the vehicle's history." }),
      h("label", { for: "override" }, "Why accept it anyway", reason),
      h("p", { id: "override-help", class: "muted", text: "For example: checked by hand against the previews." })) : null,
    error,
    h("div", { class: "actions" },
      h("button", { type: "submit", class: "primary", value: "accept", text: "Accept" }),
      h("button", { type: "button", value: "cancel", text: "Keep the current calibration", onclick: () => dialog.close() })),
  );
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    if (unreliable && !reason.value.trim()) {
      error.hidden = false;
      error.textContent = "Say why the unreliable result is accepted.";
      reason.focus();
      return;
    }
    try {
      await api(`/v1/jobs/${enc(job.id)}:accept`, { method: "POST", json: unreliable ? { override: reason.value.trim() } : {} });
      dialog.close();
      await onAccepted();
    } catch (err) {
      error.hidden = false;
      error.textContent = err.message;
    }
  });
  dialog.append(form);
  dialog.addEventListener("close", () => dialog.remove());
  document.body.append(dialog);
  dialog.showModal();
}
