// The console's only way to the API: every call carries the key as a bearer token. The key
// lives in sessionStorage (gone with the tab), never in a URL, a cookie or a log line.

const KEY = "soac.apiKey";

export const getKey = () => sessionStorage.getItem(KEY);
export const setKey = (key) => sessionStorage.setItem(KEY, key);
export const clearKey = () => sessionStorage.removeItem(KEY);

export class ApiError extends Error {
  constructor(status, message, problems = []) {
    super(message);
    this.status = status;
    this.problems = problems;
  }
}

/** The error of a failed response, in words: the problem details' `detail` and `problems`. */
async function errorOf(resp) {
  let body = null;
  try { body = await resp.json(); } catch { /* not JSON */ }
  let message = `${resp.status} ${resp.statusText}`.trim();
  let problems = [];
  if (body && typeof body.detail === "string") {
    message = body.detail;
    problems = Array.isArray(body.problems) ? body.problems : [];
  }
  if (resp.status === 401) message = "the API key was not accepted";
  return new ApiError(resp.status, message, problems);
}

function authHeaders(extra = {}) {
  return { Authorization: `Bearer ${getKey()}`, ...extra };
}

/** JSON from `path`; throws ApiError on a non-2xx answer. */
export async function api(path, { method = "GET", json, signal, headers } = {}) {
  const init = { method, headers: authHeaders(headers), cache: "no-store", signal };
  if (json !== undefined) {
    init.body = JSON.stringify(json);
    init.headers["Content-Type"] = "application/json";
  }
  const resp = await fetch(path, init);
  if (!resp.ok) throw await errorOf(resp);
  return resp.status === 204 ? null : resp.json();
}

/** An object URL of an image that needs the key (an <img src> cannot send it). */
export async function imageUrl(path, signal) {
  const resp = await fetch(path, { headers: authHeaders(), cache: "no-store", signal });
  if (!resp.ok) throw await errorOf(resp);
  return URL.createObjectURL(await resp.blob());
}

function mediaType(name) {
  const n = name.toLowerCase();
  if (n.endsWith(".zip")) return "application/zip";
  if (n.endsWith(".tar.gz") || n.endsWith(".tgz")) return "application/gzip";
  if (n.endsWith(".tar")) return "application/x-tar";
  return "application/octet-stream";
}

/**
 * Upload a drive-log archive as the request body; `onProgress(sent, total)` while it goes.
 * XMLHttpRequest, because fetch reports no upload progress.
 */
export function uploadLog(file, onProgress) {
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    xhr.open("POST", "/v1/drive-logs");
    xhr.setRequestHeader("Authorization", `Bearer ${getKey()}`);
    xhr.setRequestHeader("Content-Type", mediaType(file.name));
    xhr.upload.addEventListener("progress", (e) => onProgress(e.loaded, e.lengthComputable ? e.total : file.size));
    xhr.addEventListener("load", async () => {
      const resp = new Response(xhr.responseText, { status: xhr.status, statusText: xhr.statusText });
      if (xhr.status >= 200 && xhr.status < 300) resolve(await resp.json());
      else reject(await errorOf(resp));
    });
    xhr.addEventListener("error", () => reject(new ApiError(0, "the upload was cut off (network error)")));
    xhr.send(file);
  });
}

/**
 * The log once the service has validated it (uploads answer `validating` at once): resolves
 * with a `ready` log, rejects with an ApiError listing the problems of an `invalid` one.
 */
export async function waitValidated(log, signal, pollMs = 500) {
  while (log.state === "validating") {
    await new Promise((done) => setTimeout(done, pollMs));
    if (signal && signal.aborted) throw new ApiError(0, "left the page");
    log = await api(`/v1/drive-logs/${encodeURIComponent(log.id)}`, { signal });
  }
  if (log.state === "invalid") throw new ApiError(422, "it is not a valid drive log", log.problems || []);
  return log;
}

const TERMINAL = new Set(["succeeded", "failed", "cancelled"]);
export const isTerminal = (state) => TERMINAL.has(state);

/**
 * Follow a job's server-sent events until it ends or `signal` aborts: `onEvent(type, data)`
 * for each `progress` and `state`. Read with fetch (EventSource cannot send the key); after
 * a dropped connection it reconnects with `Last-Event-ID`, so no event is lost or repeated.
 */
export async function followEvents(jobId, onEvent, signal) {
  let lastId = null;
  let ended = false;
  while (!ended && !signal.aborted) {
    try {
      const headers = authHeaders({ Accept: "text/event-stream" });
      if (lastId) headers["Last-Event-ID"] = lastId;
      const resp = await fetch(`/v1/jobs/${encodeURIComponent(jobId)}/events`, { headers, signal, cache: "no-store" });
      if (!resp.ok) throw await errorOf(resp);
      const reader = resp.body.pipeThrough(new TextDecoderStream()).getReader();
      let buffer = "";
      for (;;) {
        const { value, done } = await reader.read();
        if (done) break;
        buffer += value;
        let cut;
        while ((cut = buffer.indexOf("\n\n")) >= 0) {
          const block = buffer.slice(0, cut);
          buffer = buffer.slice(cut + 2);
          const event = { type: "message", data: "", id: null };
          for (const line of block.split("\n")) {
            if (line.startsWith("event:")) event.type = line.slice(6).trim();
            else if (line.startsWith("data:")) event.data += line.slice(5).trim();
            else if (line.startsWith("id:")) event.id = line.slice(3).trim();
          }
          if (event.id) lastId = event.id;
          if (!event.data) continue;
          const data = JSON.parse(event.data);
          onEvent(event.type, data);
          if (event.type === "state" && isTerminal(data.state)) ended = true;
        }
      }
      // Cut before a terminal state (a proxy's timeout, a restart): go on from lastId.
      if (!ended) await new Promise((r) => setTimeout(r, 1000));
    } catch (err) {
      if (signal.aborted) return;
      if (err instanceof ApiError && err.status !== 0) throw err;
      await new Promise((r) => setTimeout(r, 2000));
    }
  }
}
