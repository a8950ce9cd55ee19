// Line plots as SVG: losses over a run, drift over a vehicle's calibrations. Each plot comes
// with its numbers in a table for screen readers and for anyone who wants the values.

import { h, s } from "./dom.js";

const COLOURS = ["#0a58ca", "#cf222e", "#1a7f37", "#9a6700", "#8250df", "#bc4c00", "#1b7c83", "#57606a"];
const W = 640;
const H = 300;
const PAD = { left: 64, right: 16, top: 16, bottom: 44 };

function ticks(lo, hi, n = 5) {
  if (hi <= lo) return [lo];
  const step = 10 ** Math.floor(Math.log10((hi - lo) / n));
  const err = ((hi - lo) / n) / step;
  const nice = step * (err >= 7.5 ? 10 : err >= 3.5 ? 5 : err >= 1.5 ? 2 : 1);
  const out = [];
  for (let v = Math.ceil(lo / nice) * nice; v <= hi + nice * 1e-9; v += nice) out.push(v);
  return out;
}

function label(v) {
  const a = Math.abs(v);
  if (a !== 0 && (a < 1e-3 || a >= 1e5)) return v.toExponential(1);
  return Number(v.toPrecision(4)).toString();
}

/**
 * A line plot. `series`: `[{name, points: [[x, y], ...]}]`; `opts`: `title` (the accessible
 * name), `xLabel`, `yLabel`, `logY` (where every y is positive), `xFormat` (x → tick text),
 * `xDetail` (x → its text in the values table), `integerX` (ticks on whole numbers only),
 * `empty` (what to say when there is nothing).
 */
export function linePlot(series, opts) {
  const pts = series.flatMap((sr) => sr.points).filter(([x, y]) => Number.isFinite(x) && Number.isFinite(y));
  const figure = h("figure", { class: "plot" }, h("figcaption", { text: opts.title }));
  if (!pts.length) {
    figure.append(h("p", { class: "muted", text: opts.empty || "Nothing to plot yet." }));
    return figure;
  }
  const logY = Boolean(opts.logY) && pts.every(([, y]) => y > 0);
  const fy = logY ? Math.log10 : (y) => y;
  let [x0, x1] = [Math.min(...pts.map((p) => p[0])), Math.max(...pts.map((p) => p[0]))];
  let [y0, y1] = [Math.min(...pts.map((p) => fy(p[1]))), Math.max(...pts.map((p) => fy(p[1])))];
  if (x1 === x0) { x0 -= 1; x1 += 1; }
  if (y1 === y0) { y0 -= logY ? 0.5 : Math.abs(y0) * 0.1 + 1; y1 += logY ? 0.5 : Math.abs(y1) * 0.1 + 1; }
  if (!logY && y0 > 0 && y0 < (y1 - y0)) y0 = 0;
  const px = (x) => PAD.left + ((x - x0) / (x1 - x0)) * (W - PAD.left - PAD.right);
  const py = (y) => H - PAD.bottom - ((fy(y) - y0) / (y1 - y0)) * (H - PAD.top - PAD.bottom);
  const xFormat = opts.xFormat || label;

  const svg = s("svg", { viewBox: `0 0 ${W} ${H}`, role: "img", "aria-label": `${opts.title}; values in the table below` });
  const grid = s("g", { stroke: "#d0d7de", "stroke-width": 1 });
  const text = s("g", { fill: "#57606a", "font-size": 11, "font-family": "system-ui, sans-serif" });
  const xTicks = ticks(x0, x1).filter((t) => !opts.integerX || Number.isInteger(t));
  for (const t of xTicks) {
    grid.append(s("line", { x1: px(t), x2: px(t), y1: PAD.top, y2: H - PAD.bottom }));
    text.append(s("text", { x: px(t), y: H - PAD.bottom + 16, "text-anchor": "middle", text: xFormat(t) }));
  }
  const yTicks = logY
    ? ticks(Math.floor(y0), Math.ceil(y1)).filter((t) => Number.isInteger(t) && t >= y0 - 1e-9 && t <= y1 + 1e-9)
    : ticks(y0, y1);
  for (const t of yTicks) {
    const y = logY ? 10 ** t : t;
    grid.append(s("line", { x1: PAD.left, x2: W - PAD.right, y1: py(y), y2: py(y) }));
    text.append(s("text", { x: PAD.left - 6, y: py(y) + 4, "text-anchor": "end", text: label(y) }));
  }
  text.append(s("text", { x: (PAD.left + W - PAD.right) / 2, y: H - 8, "text-anchor": "middle", text: opts.xLabel }));
  text.append(s("text", {
    x: 14, y: (PAD.top + H - PAD.bottom) / 2, "text-anchor": "middle",
    transform: `rotate(-90 14 ${(PAD.top + H - PAD.bottom) / 2})`,
    text: opts.yLabel + (logY ? " (log scale)" : ""),
  }));
  svg.append(grid, text);
  series.forEach((sr, i) => {
    const ok = sr.points.filter(([x, y]) => Number.isFinite(x) && Number.isFinite(y) && (!logY || y > 0));
    if (!ok.length) return;
    const colour = COLOURS[i % COLOURS.length];
    svg.append(s("polyline", {
      fill: "none", stroke: colour, "stroke-width": 2,
      points: ok.map(([x, y]) => `${px(x).toFixed(1)},${py(y).toFixed(1)}`).join(" "),
    }));
    if (ok.length < 40) {
      for (const [x, y] of ok) svg.append(s("circle", { cx: px(x), cy: py(y), r: 3, fill: colour }));
    }
  });
  figure.append(svg);
  figure.append(h("ul", { class: "legend" }, series.map((sr, i) => {
    const swatch = h("span", { "aria-hidden": "true" });
    swatch.style.background = COLOURS[i % COLOURS.length]; // CSSOM: allowed by the CSP
    return h("li", {}, swatch, sr.name);
  })));
  figure.append(dataTable(series, opts));
  return figure;
}

function dataTable(series, opts) {
  const xs = [...new Set(series.flatMap((sr) => sr.points.map((p) => p[0])))].sort((a, b) => a - b);
  const byName = series.map((sr) => new Map(sr.points.map(([x, y]) => [x, y])));
  return h("details", {},
    h("summary", { text: "Values" }),
    h("div", { class: "table-wrap" }, h("table", {},
      h("thead", {}, h("tr", {}, h("th", { scope: "col", text: opts.xLabel }),
        series.map((sr) => h("th", { scope: "col", text: sr.name })))),
      h("tbody", {}, xs.map((x) => h("tr", {}, h("th", { scope: "row", text: (opts.xDetail || opts.xFormat || label)(x) }),
        byName.map((m) => h("td", { class: "num", text: m.has(x) ? label(m.get(x)) : "—" }))))))));
}
