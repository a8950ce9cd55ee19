// The console: sign-in, then one view per address (#/jobs, #/jobs/ID, #/vehicles/ID,
// #/upload). Addresses hold ids and filters only, never the key.

import { ApiError, api, clearKey, getKey, setKey } from "./api.js";
import { announce, clear, h } from "./dom.js";
import { jobView } from "./views/job.js";
import { jobsView } from "./views/jobs.js";
import { uploadView } from "./views/upload.js";
import { vehicleView } from "./views/vehicle.js";

const main = document.getElementById("main");
const nav = document.getElementById("nav");
let cleanup = () => {};

function parseRoute() {
  const raw = location.hash.replace(/^#\/?/, "");
  const [path, query = ""] = raw.split("?");
  const parts = path.split("/").filter(Boolean).map(decodeURIComponent);
  return { parts, params: new URLSearchParams(query) };
}

/** What a view gets: where to draw, how to go elsewhere, and how to report a failure. */
function context(signal) {
  return {
    signal,
    go: (hash) => { location.hash = hash; },
    fail: (err) => { if (!signal.aborted) showError(err); },
  };
}

function showError(err) {
  if (err instanceof ApiError && err.status === 401) {
    clearKey();
    signIn("That API key was not accepted (it is unknown or was revoked). Sign in again.");
    return;
  }
  if (err && err.name === "AbortError") return;
  const message = err instanceof ApiError ? err.message : `Something went wrong: ${err?.message || err}`;
  main.append(h("p", { class: "alert", role: "alert", text: message }));
}

async function route() {
  cleanup();
  clear(main);
  if (!getKey()) { signIn(); return; }
  nav.hidden = false;
  const { parts, params } = parseRoute();
  const section = parts[0] || "jobs";
  for (const a of nav.querySelectorAll("a")) {
    if (a.dataset.route === section) a.setAttribute("aria-current", "page");
    else a.removeAttribute("aria-current");
  }
  const controller = new AbortController();
  cleanup = () => controller.abort();
  const ctx = context(controller.signal);
  try {
    if (section === "jobs" && parts[1]) await jobView(main, parts[1], ctx);
    else if (section === "jobs") await jobsView(main, params, ctx);
    else if (section === "vehicles" && parts[1]) await vehicleView(main, parts[1], ctx);
    else if (section === "upload") await uploadView(main, ctx);
    else {
      main.append(h("h1", { tabindex: "-1", text: "Not found" }),
        h("p", { class: "alert", role: "alert", text: `There is no page at #/${parts.join("/")}.` }),
        h("p", {}, h("a", { href: "#/jobs", text: "Go to the jobs" })));
    }
  } catch (err) {
    showError(err);
  }
  const heading = main.querySelector("h1");
  if (heading) {
    document.title = `${heading.textContent} · SOAC console`;
    heading.setAttribute("tabindex", "-1");
    heading.focus();
  }
}

function signIn(message) {
  cleanup();
  clear(main);
  nav.hidden = true;
  document.title = "Sign in · SOAC console";
  const input = h("input", { id: "api-key", type: "password", autocomplete: "off", required: true, spellcheck: "false" });
  const error = h("p", { class: "alert", role: "alert", hidden: !message, text: message || "" });
  const button = h("button", { type: "submit", class: "primary", text: "Sign in" });
  const form = h("form", {
    onsubmit: async (e) => {
      e.preventDefault();
      const key = input.value.trim();
      if (!key) return;
      button.disabled = true;
      setKey(key);
      try {
        await api("/v1/jobs?limit=1");
        input.value = "";
        announce("Signed in");
        if (!location.hash || location.hash === "#/") location.hash = "#/jobs";
        else await route();
      } catch (err) {
        clearKey();
        error.hidden = false;
        error.textContent = err instanceof ApiError && err.status === 401
          ? "That API key was not accepted. Check it and try again."
          : `Could not reach the service: ${err.message}`;
        button.disabled = false;
        input.focus();
      }
    },
  },
  h("label", { for: "api-key" }, "API key", input),
  h("p", { class: "muted", text: "Made with soac keys create TENANT. It is kept in this tab only, until you sign out or close it." }),
  button, error);
  main.append(h("section", { class: "signin", "aria-labelledby": "signin-title" },
    h("h1", { id: "signin-title", text: "Sign in" }), form));
  input.focus();
}

document.getElementById("sign-out").addEventListener("click", () => {
  clearKey();
  announce("Signed out");
  signIn();
});
window.addEventListener("hashchange", route);
route();
