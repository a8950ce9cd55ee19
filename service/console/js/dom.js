// Building the page from data: elements and text nodes only, never HTML strings, so that
// nothing a drive log or an error carries can run as markup.

/**
 * Create an element. `attrs`: `class`, `text`, `on<event>` handlers, boolean properties
 * (`hidden`, `disabled`, ...) and any attribute; `children`: nodes, strings or arrays.
 */
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (value === undefined || value === null || value === false) continue;
    if (key === "text") el.textContent = String(value);
    else if (key.startsWith("on") && typeof value === "function") {
      el.addEventListener(key.slice(2), value);
    } else if (value === true) el.setAttribute(key, "");
    else el.setAttribute(key, String(value));
  }
  append(el, children);
  return el;
}

/** An SVG element (plots). */
export function s(tag, attrs = {}, ...children) {
  const el = document.createElementNS("http://www.w3.org/2000/svg", tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (value === undefined || value === null) continue;
    if (key === "text") el.textContent = String(value);
    else el.setAttribute(key, String(value));
  }
  append(el, children);
  return el;
}

function append(el, children) {
  for (const child of children.flat(Infinity)) {
    if (child === null || child === undefined || child === false) continue;
    el.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
}

export function clear(el) {
  while (el.firstChild) el.firstChild.remove();
}

/** Say something to screen readers without moving focus. */
export function announce(message) {
  const region = document.getElementById("announcer");
  region.textContent = "";
  // A new node after a tick is read even when the text repeats.
  setTimeout(() => { region.textContent = message; }, 50);
}

export function fmtTime(iso) {
  if (!iso) return "—";
  const d = new Date(iso);
  return Number.isNaN(d.getTime()) ? String(iso) : d.toLocaleString();
}

export function fmt(x, digits = 2) {
  if (x === null || x === undefined || Number.isNaN(x)) return "—";
  return Number(x).toFixed(digits);
}

export function fmtDuration(seconds) {
  if (seconds === null || seconds === undefined) return "—";
  const s = Math.max(0, Math.round(seconds));
  if (s < 60) return `${s} s`;
  const m = Math.floor(s / 60);
  if (m < 60) return `${m} min ${s % 60} s`;
  return `${Math.floor(m / 60)} h ${m % 60} min`;
}

/** `<dl>` of label → value pairs; a value may be a node. */
export function facts(pairs) {
  return h("dl", { class: "facts" },
    pairs.filter(Boolean).map(([label, value]) => h("div", {}, h("dt", { text: label }), h("dd", {}, value ?? "—"))));
}

export function stateBadge(state) {
  return h("span", { class: `state state-${state}`, text: state });
}

export function verdictBadge(verdict) {
  if (!verdict) return h("span", { class: "muted", text: "—" });
  return h("span", { class: `verdict verdict-${verdict}`, text: verdict });
}

/** A table inside a scrolling wrapper; `rows` are arrays of cells (nodes or strings). */
export function table(caption, headers, rows, numeric = []) {
  return h("div", { class: "table-wrap" },
    h("table", {},
      h("caption", { text: caption }),
      h("thead", {}, h("tr", {}, headers.map((t) => h("th", { scope: "col", text: t })))),
      h("tbody", {}, rows.map((cells) => h("tr", {}, cells.map((c, i) => (i === 0
        ? h("th", { scope: "row" }, c)
        : h("td", { class: numeric.includes(i) ? "num" : undefined }, c))))))));
}
