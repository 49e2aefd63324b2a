/* Tiny SVG line plots for the console: no library, no build step.
 *
 * linePlot(svg, {series: [{x: [...], y: [...], cls, label, dash}], hlines: [{y, cls, label}], vlines: [{x, cls, label}],
 *                xlabel, ylabel, yRange: [lo, hi] | undefined})
 * draws into the <svg> (its viewBox gives the size) and returns the number of points drawn.
 */
'use strict';

const SVG_NS = 'http://www.w3.org/2000/svg';

function svgEl(name, attrs, text) {
  const el = document.createElementNS(SVG_NS, name);
  for (const [k, v] of Object.entries(attrs || {})) el.setAttribute(k, v);
  if (text !== undefined) el.textContent = text;
  return el;
}

/* Keep at most ~maxPoints per series, keeping each bucket's min and max so peaks survive. */
function decimate(x, y, maxPoints) {
  const n = Math.min(x.length, y.length);
  if (n <= maxPoints) return [x.slice(0, n), y.slice(0, n)];
  const bucket = Math.ceil(n / (maxPoints / 2));
  const xs = [], ys = [];
  for (let i = 0; i < n; i += bucket) {
    let lo = i, hi = i;
    for (let j = i; j < Math.min(i + bucket, n); j++) {
      if (y[j] < y[lo]) lo = j;
      if (y[j] > y[hi]) hi = j;
    }
    for (const j of lo <= hi ? [lo, hi] : [hi, lo]) { xs.push(x[j]); ys.push(y[j]); }
  }
  return [xs, ys];
}

function niceTicks(lo, hi, count) {
  const span = hi - lo || 1;
  const raw = span / Math.max(1, count);
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const step = [1, 2, 2.5, 5, 10].map(m => m * mag).find(s => s >= raw) || raw;
  const ticks = [];
  for (let t = Math.ceil(lo / step) * step; t <= hi + 1e-9; t += step) ticks.push(+t.toFixed(10));
  return ticks;
}

function linePlot(svg, opts) {
  const box = svg.viewBox.baseVal;
  const W = box && box.width ? box.width : 640, H = box && box.height ? box.height : 240;
  const m = {l: 48, r: 10, t: 10, b: 34};
  while (svg.firstChild) svg.removeChild(svg.firstChild);
  const series = (opts.series || []).filter(s => s.x && s.x.length);
  const hlines = opts.hlines || [];
  let xmin = Infinity, xmax = -Infinity, ymin = Infinity, ymax = -Infinity;
  for (const s of series) {
    for (const v of s.x) { if (v < xmin) xmin = v; if (v > xmax) xmax = v; }
    for (const v of s.y) { if (v < ymin) ymin = v; if (v > ymax) ymax = v; }
  }
  for (const h of hlines) { if (h.y < ymin) ymin = h.y; if (h.y > ymax) ymax = h.y; }
  if (opts.yRange) [ymin, ymax] = opts.yRange;
  if (!isFinite(xmin)) { xmin = 0; xmax = 1; }
  if (!isFinite(ymin)) { ymin = -1; ymax = 1; }
  if (xmax === xmin) xmax = xmin + 1;
  if (ymax === ymin) { ymin -= 1; ymax += 1; }
  const pad = (ymax - ymin) * 0.08;
  if (!opts.yRange) { ymin -= pad; ymax += pad; }
  const sx = v => m.l + (v - xmin) / (xmax - xmin) * (W - m.l - m.r);
  const sy = v => H - m.b - (v - ymin) / (ymax - ymin) * (H - m.t - m.b);

  const axes = svgEl('g', {class: 'axes'});
  for (const t of niceTicks(ymin, ymax, 5)) {
    axes.appendChild(svgEl('line', {x1: m.l, x2: W - m.r, y1: sy(t), y2: sy(t), class: 'grid'}));
    axes.appendChild(svgEl('text', {x: m.l - 4, y: sy(t) + 4, 'text-anchor': 'end'}, String(t)));
  }
  for (const t of niceTicks(xmin, xmax, 8)) {
    axes.appendChild(svgEl('line', {x1: sx(t), x2: sx(t), y1: m.t, y2: H - m.b, class: 'grid'}));
    axes.appendChild(svgEl('text', {x: sx(t), y: H - m.b + 14, 'text-anchor': 'middle'}, String(t)));
  }
  axes.appendChild(svgEl('rect', {x: m.l, y: m.t, width: W - m.l - m.r, height: H - m.t - m.b, class: 'frame'}));
  if (opts.xlabel) axes.appendChild(svgEl('text', {x: W - m.r, y: H - 2, 'text-anchor': 'end'}, opts.xlabel));
  if (opts.ylabel) axes.appendChild(svgEl('text', {x: 4, y: m.t + 10}, opts.ylabel));
  svg.appendChild(axes);

  for (const h of hlines) {
    svg.appendChild(svgEl('line', {x1: m.l, x2: W - m.r, y1: sy(h.y), y2: sy(h.y), class: 'limit ' + (h.cls || '')}));
    if (h.label) svg.appendChild(svgEl('text', {x: m.l + 4, y: sy(h.y) - 3, class: 'limit-label'}, h.label));
  }
  for (const v of opts.vlines || []) {
    if (v.x < xmin || v.x > xmax) continue;
    svg.appendChild(svgEl('line', {x1: sx(v.x), x2: sx(v.x), y1: m.t, y2: H - m.b, class: 'limit ' + (v.cls || '')}));
    if (v.label) svg.appendChild(svgEl('text', {x: sx(v.x) + 3, y: m.t + 12, class: 'limit-label'}, v.label));
  }
  let drawn = 0;
  series.forEach((s, i) => {
    const [xs, ys] = decimate(s.x, s.y, opts.maxPoints || 1200);
    let d = '';
    for (let k = 0; k < xs.length; k++) d += (k ? 'L' : 'M') + sx(xs[k]).toFixed(1) + ',' + sy(ys[k]).toFixed(1);
    const path = svgEl('path', {d, class: 'series ' + (s.cls || 'series-' + i)});
    if (s.dash) path.setAttribute('stroke-dasharray', s.dash);
    if (s.label) path.appendChild(svgEl('title', {}, s.label));
    svg.appendChild(path);
    drawn += xs.length;
    // Legends sit in the bottom margin, left of the x label, clear of the curves.
    if (s.label) svg.appendChild(svgEl('text', {x: m.l + 180 * i, y: H - 2, class: 'legend ' + (s.cls || 'series-' + i)}, '— ' + s.label));
  });
  svg.dataset.points = String(drawn);
  return drawn;
}

window.hapgsPlot = {linePlot, decimate, niceTicks};
