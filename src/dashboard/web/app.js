// lifemap dashboard: one static script for three pages (fleet, map, job). It reads the REST API
// with the viewer's token (taken once from `#token=…` or the form, kept in sessionStorage, sent as
// `Authorization: Bearer`), draws with plain SVG and never inserts API text as HTML.
'use strict';

const TOKEN_KEY = 'lifemap.token';
const SVG = 'http://www.w3.org/2000/svg';
const PALETTE = ['#2563eb', '#dc2626', '#16a34a', '#9333ea', '#ea580c', '#0891b2', '#ca8a04', '#db2777', '#4b5563', '#65a30d'];
const STATUS_COLOURS = { localized: '#16a34a', ambiguous: '#ca8a04', not_localized: '#9ca3af', prior_rejected: '#dc2626' };
// Regions with fewer attempts than this are drawn as "too few to say".
const MIN_REGION_ATTEMPTS = 10;

// ---------------------------------------------------------------- DOM and API helpers
function el(tag, attrs, ...children) {
  const e = document.createElement(tag);
  setAttrs(e, attrs);
  append(e, children);
  return e;
}
function sv(tag, attrs, ...children) {
  const e = document.createElementNS(SVG, tag);
  setAttrs(e, attrs);
  append(e, children);
  return e;
}
function setAttrs(e, attrs) {
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === null || v === undefined || v === false) continue;
    if (k === 'class') e.setAttribute('class', v);
    else if (k === 'text') e.textContent = String(v);
    else if (k === 'onclick' || k === 'onchange' || k === 'onsubmit') e.addEventListener(k.slice(2), v);
    else e.setAttribute(k, String(v));
  }
}
function append(e, children) {
  for (const c of children.flat(Infinity)) {
    if (c === null || c === undefined || c === false) continue;
    e.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
}

function token() { return sessionStorage.getItem(TOKEN_KEY); }

function takeTokenFromFragment() {
  const m = location.hash.match(/(?:^#|&)token=([^&]+)/);
  if (m) {
    sessionStorage.setItem(TOKEN_KEY, decodeURIComponent(m[1]));
    history.replaceState(null, '', location.pathname + location.search);
  }
}

class ApiError extends Error {
  constructor(status, code, message) { super(message); this.status = status; this.code = code; }
}

async function api(path) {
  const headers = { Accept: 'application/json' };
  const t = token();
  if (t) headers.Authorization = 'Bearer ' + t;
  const r = await fetch(path, { headers });
  if (!r.ok) {
    let body = null;
    try { body = await r.json(); } catch (_) { /* not JSON */ }
    const err = body && body.error ? body.error : {};
    throw new ApiError(r.status, err.code || 'http_' + r.status, err.message || r.statusText);
  }
  return r.json();
}

// ---------------------------------------------------------------- formatting
const nf = new Intl.NumberFormat('en-US');
function int(n) { return nf.format(Math.round(n)); }
function pct(x) { return x === null || x === undefined ? '—' : (100 * x).toFixed(1) + ' %'; }
function bytes(n) {
  const u = ['B', 'KiB', 'MiB', 'GiB', 'TiB'];
  let i = 0;
  while (n >= 1024 && i < u.length - 1) { n /= 1024; i++; }
  return (i === 0 ? n : n.toFixed(1)) + ' ' + u[i];
}
function ago(t, now) {
  if (t === null || t === undefined) return 'never';
  const s = Math.max(0, now - t);
  if (s < 90) return Math.round(s) + ' s ago';
  if (s < 5400) return Math.round(s / 60) + ' min ago';
  if (s < 129600) return Math.round(s / 3600) + ' h ago';
  return Math.round(s / 86400) + ' d ago';
}
function num(x, digits) { return x === null || x === undefined || !isFinite(x) ? '—' : Number(x).toFixed(digits); }

function card(label, value, shown, testid) {
  return el('div', { class: 'card', 'data-testid': testid, 'data-value': value },
    el('div', { class: 'v', text: shown }), el('div', { class: 'k', text: label }));
}
function panel(title, ...body) {
  return el('section', { class: 'panel' }, el('h2', { text: title }), ...body);
}
function empty(text) { return el('div', { class: 'empty', text }); }
function rate(r) {
  return r.attempts === 0 ? '—' : pct(r.success_rate) + ' of ' + int(r.attempts);
}
function crumbs(...items) {
  const nav = document.getElementById('crumbs');
  nav.replaceChildren(...items.map(([text, href]) => href ? el('a', { href, text }) : el('span', { text })));
}

// ---------------------------------------------------------------- charts
function niceTicks(lo, hi, n) {
  if (!(hi > lo)) hi = lo + 1;
  const raw = (hi - lo) / (n || 5);
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const f = raw / mag;
  const step = (f >= 7.5 ? 10 : f >= 3.5 ? 5 : f >= 1.5 ? 2 : 1) * mag;
  const ticks = [];
  for (let t = Math.ceil(lo / step) * step; t <= hi + step * 1e-9; t += step) ticks.push(+t.toFixed(10));
  return ticks;
}
function tickText(t) { return Math.abs(t) >= 1000 ? int(t) : String(+t.toFixed(3)); }

// A frame with axes, grid and labels; returns the plotting scales.
function frame(svg, W, H, xr, yr, xLabel, yLabel, fmtX, xTicks) {
  const M = { l: 56, r: 12, t: 10, b: 36 };
  const xs = (x) => M.l + (x - xr[0]) / (xr[1] - xr[0] || 1) * (W - M.l - M.r);
  const ys = (y) => H - M.b - (y - yr[0]) / (yr[1] - yr[0] || 1) * (H - M.t - M.b);
  const g = sv('g', { class: 'axis' });
  for (const t of niceTicks(yr[0], yr[1], 5)) {
    g.append(sv('line', { class: 'gridline', x1: M.l, x2: W - M.r, y1: ys(t), y2: ys(t) }));
    g.append(sv('text', { x: M.l - 6, y: ys(t) + 4, 'text-anchor': 'end', text: tickText(t) }));
  }
  for (const t of xTicks || niceTicks(xr[0], xr[1], 6)) {
    g.append(sv('line', { x1: xs(t), x2: xs(t), y1: H - M.b, y2: H - M.b + 4 }));
    g.append(sv('text', { x: xs(t), y: H - M.b + 16, 'text-anchor': 'middle', text: fmtX ? fmtX(t) : tickText(t) }));
  }
  g.append(sv('path', { d: `M${M.l},${M.t}V${H - M.b}H${W - M.r}`, fill: 'none' }));
  g.append(sv('text', { x: (M.l + W - M.r) / 2, y: H - 4, 'text-anchor': 'middle', text: xLabel }));
  g.append(sv('text', { x: 12, y: (M.t + H - M.b) / 2, transform: `rotate(-90 12 ${(M.t + H - M.b) / 2})`, 'text-anchor': 'middle', text: yLabel }));
  svg.append(g);
  return { xs, ys };
}
function extent(values, zero) {
  let lo = Infinity, hi = -Infinity;
  for (const v of values) { if (v < lo) lo = v; if (v > hi) hi = v; }
  if (!isFinite(lo)) return [0, 1];
  if (zero) lo = Math.min(0, lo);
  if (hi === lo) hi = lo + 1;
  return [lo, hi];
}
function legend(items) {
  return el('div', { class: 'legend' }, items.map(([name, colour]) => el('span', {}, el('i', { style: `background:${colour}` }), name)));
}

// Lines (`series`: [{name, colour, points: [[x, y]]}]).
function lineChart(series, xLabel, yLabel, opts) {
  const o = opts || {};
  const W = o.width || 620, H = o.height || 260;
  const all = series.flatMap((s) => s.points);
  const xr = o.xRange || extent(all.map((p) => p[0]), false);
  const yr = extent(all.map((p) => p[1]), true);
  const svg = sv('svg', { width: W, height: H, viewBox: `0 0 ${W} ${H}`, 'data-testid': o.testid, 'data-series': series.length });
  const { xs, ys } = frame(svg, W, H, xr, yr, xLabel, yLabel, o.fmtX);
  for (const s of series) {
    const pts = s.points.filter((p) => p[1] !== null && p[1] !== undefined);
    if (pts.length === 0) continue;
    svg.append(sv('path', { d: 'M' + pts.map((p) => `${xs(p[0]).toFixed(1)},${ys(p[1]).toFixed(1)}`).join('L'), fill: 'none', stroke: s.colour, 'stroke-width': 1.8 }));
    if (pts.length === 1) svg.append(sv('circle', { cx: xs(pts[0][0]), cy: ys(pts[0][1]), r: 3, fill: s.colour }));
  }
  return el('div', {}, svg, legend(series.map((s) => [s.name, s.colour])));
}

// Stacked bars: `bars` [{x, parts: {name: value}}], equally spaced.
function barChart(bars, names, colours, xLabel, yLabel, opts) {
  const o = opts || {};
  const W = o.width || 620, H = o.height || 240;
  const totals = bars.map((b) => names.reduce((s, n) => s + (b.parts[n] || 0), 0));
  const svg = sv('svg', { width: W, height: H, viewBox: `0 0 ${W} ${H}`, 'data-testid': o.testid, 'data-bars': bars.length });
  const n = Math.max(bars.length, 1);
  // Category ticks: at most 12 labelled bars.
  const every = Math.max(1, Math.ceil(n / 12));
  const ticks = bars.map((_, i) => i).filter((i) => i % every === 0);
  const { xs, ys } = frame(svg, W, H, [-0.5, n - 0.5], extent(totals, true), xLabel, yLabel, (t) => (o.label ? o.label(t) : tickText(t)), ticks);
  const bw = Math.max(1, (xs(1) - xs(0)) * 0.8);
  bars.forEach((b, i) => {
    let acc = 0;
    for (const name of names) {
      const v = b.parts[name] || 0;
      if (v <= 0) continue;
      svg.append(sv('rect', { x: xs(i) - bw / 2, y: ys(acc + v), width: bw, height: Math.max(0.5, ys(acc) - ys(acc + v)), fill: colours[name] || '#64748b' },
        sv('title', { text: `${o.label ? o.label(i) : b.x}: ${name} ${int(v)}` })));
      acc += v;
    }
  });
  return el('div', {}, svg, legend(names.map((nm) => [nm, colours[nm] || '#64748b'])));
}

function regionColour(rate) {
  // red (0) → amber (0.5) → green (1)
  const h = Math.round(120 * Math.max(0, Math.min(1, rate)));
  return `hsl(${h} 70% 45%)`;
}
function experienceColour(id) {
  if (id === null || id === undefined) return '#9ca3af';
  return `hsl(${Math.round((id * 137.508) % 360)} 65% 45%)`;
}

// The floor plan: region success cells under keyframe dots (colour by session or experience).
function floorPlan(plan, regions, colourBy) {
  const W = 1200;
  const b = plan.bounds ? plan.bounds.slice() : null;
  for (const r of regions || []) {
    const [x, y] = r.origin;
    if (!b) continue;
    b[0] = Math.min(b[0], x); b[1] = Math.min(b[1], y);
    b[2] = Math.max(b[2], x + r.size_m); b[3] = Math.max(b[3], y + r.size_m);
  }
  if (!b) return empty('No keyframe of this map is in the map frame yet.');
  const pad = 1;
  const [x0, y0, x1, y1] = [b[0] - pad, b[1] - pad, b[2] + pad, b[3] + pad];
  const scale = Math.min((W - 20) / (x1 - x0), 700 / (y1 - y0));
  const H = Math.max(160, (y1 - y0) * scale + 20);
  const used = Math.max(320, (x1 - x0) * scale + 20);
  const px = (x) => 10 + (x - x0) * scale;
  const py = (y) => H - 10 - (y - y0) * scale;
  const svg = sv('svg', { width: used, height: H, viewBox: `0 0 ${used} ${H}`, 'data-testid': 'floor-plan', 'data-points': plan.shown, 'data-regions': (regions || []).length });
  svg.append(sv('defs', {}, sv('pattern', { id: 'few', width: 6, height: 6, patternUnits: 'userSpaceOnUse', patternTransform: 'rotate(45)' },
    sv('rect', { width: 6, height: 6, fill: '#f3f4f6' }), sv('line', { x1: 0, y1: 0, x2: 0, y2: 6, stroke: '#cbd5e1', 'stroke-width': 2 }))));
  for (const r of regions || []) {
    const [x, y] = r.origin;
    const few = r.attempts < MIN_REGION_ATTEMPTS;
    const [lo, hi] = r.success_rate_95;
    svg.append(sv('rect', {
      x: px(x), y: py(y + r.size_m), width: r.size_m * scale, height: r.size_m * scale,
      fill: few ? 'url(#few)' : regionColour(r.success_rate), 'fill-opacity': few ? 1 : 0.35,
      stroke: '#fff', 'data-testid': 'region', 'data-cell': r.cell.join(','), 'data-success': r.success_rate, 'data-few': few ? 1 : 0,
    }, sv('title', { text: `cell ${r.cell.join(', ')}: ${r.localized} of ${r.attempts} localized (${pct(r.success_rate)}, 95 % ${pct(lo)} – ${pct(hi)})${few ? ' — too few attempts to say' : ''}` })));
  }
  const radius = plan.shown > 2000 ? 1.3 : 2.2;
  plan.sessions.forEach((s, i) => {
    const g = sv('g', { 'data-session': s.session });
    s.points.forEach(([x, y], j) => {
      const fill = colourBy === 'experience' ? experienceColour(s.experiences[j]) : PALETTE[i % PALETTE.length];
      g.append(sv('circle', { class: 'kf', cx: px(x).toFixed(1), cy: py(y).toFixed(1), r: radius, fill }));
    });
    svg.append(g);
  });
  // Scale bar: 5 m.
  const bar = 5 * scale;
  svg.append(sv('path', { d: `M${used - 20 - bar},${H - 14}h${bar}`, stroke: '#111827', 'stroke-width': 2 }));
  svg.append(sv('text', { x: used - 20 - bar / 2, y: H - 18, 'text-anchor': 'middle', text: '5 m' }));
  return svg;
}

// ---------------------------------------------------------------- pages
async function fleetPage() {
  crumbs(['fleet']);
  const [fleet] = await Promise.all([api('/v1/dashboard')]);
  const main = document.getElementById('main');
  const total = (f) => fleet.maps.reduce((s, m) => s + f(m), 0);
  const rows = fleet.maps.map((m) => el('tr', { 'data-map': m.map },
    el('td', {}, el('a', { href: `/dashboard/maps/${encodeURIComponent(m.map)}`, text: m.name })),
    el('td', { class: 'n', 'data-field': 'keyframes', 'data-value': m.keyframes, text: int(m.keyframes) }),
    el('td', { class: 'n', 'data-field': 'places', 'data-value': m.places, text: int(m.places) }),
    el('td', { class: 'n', 'data-field': 'experiences', 'data-value': m.experiences, text: int(m.experiences) }),
    el('td', { class: 'n', 'data-field': 'sessions', 'data-value': m.sessions, text: int(m.sessions) }),
    el('td', { class: 'n', 'data-field': 'bytes', 'data-value': m.keyframe_bytes, text: bytes(m.keyframe_bytes) }),
    el('td', { 'data-field': 'last-upload', text: ago(m.last_upload, fleet.at) }),
    el('td', { class: 'n', 'data-field': 'success-hour', text: rate(m.relocalization_hour) }),
    el('td', { class: 'n', 'data-field': 'success-day', text: rate(m.relocalization_day) })));
  main.replaceChildren(
    el('h1', { text: 'Fleet maps' }),
    el('div', { class: 'cards' },
      card('maps', fleet.maps.length, int(fleet.maps.length), 'fleet-maps'),
      card('keyframes', total((m) => m.keyframes), int(total((m) => m.keyframes)), 'fleet-keyframes'),
      card('keyframe storage', total((m) => m.keyframe_bytes), bytes(total((m) => m.keyframe_bytes)), 'fleet-bytes')),
    el('section', { class: 'panel wide' },
      fleet.maps.length === 0
        ? empty('No maps yet. Create one with `lifemap maps create NAME` or POST /v1/maps.')
        : el('table', { 'data-testid': 'maps' },
          el('thead', {}, el('tr', {}, ['map', 'keyframes', 'places', 'experiences', 'sessions', 'keyframe storage', 'last upload', 'relocalized (1 h)', 'relocalized (24 h)']
            .map((h, i) => el('th', { class: i > 0 && i !== 6 ? 'n' : null, text: h })))),
          el('tbody', {}, rows))));
}

async function mapPage(mapId) {
  const enc = encodeURIComponent(mapId);
  const [info, stats, page] = await Promise.all([
    api(`/v1/maps/${enc}`), api(`/v1/maps/${enc}/stats`), api(`/v1/maps/${enc}/dashboard`)]);
  crumbs(['fleet', '/dashboard'], [info.name]);
  document.title = `${info.name} — lifemap`;
  const main = document.getElementById('main');
  const reloc = stats.relocalization;
  const plan = page.floor_plan;
  const planBox = el('div', {});
  const colourSelect = el('select', { 'data-testid': 'colour-by', onchange: () => drawPlan() },
    el('option', { value: 'session', text: 'colour by session' }), el('option', { value: 'experience', text: 'colour by experience' }));
  const drawPlan = () => planBox.replaceChildren(floorPlan(plan, reloc.regions, colourSelect.value));
  drawPlan();
  const sessionColour = new Map(plan.sessions.map((s, i) => [s.session, PALETTE[i % PALETTE.length]]));

  const growth = page.growth.length === 0 ? empty('No uploads yet.')
    : lineChart(page.growth.map((g) => ({ name: 'session ' + g.session, colour: sessionColour.get(g.session) || '#64748b', points: g.samples })),
      'distance driven by the session (m)', 'keyframes stored',
      { testid: 'growth', xRange: [0, Math.max(1, ...page.growth.flatMap((g) => g.samples.map((p) => p[0])))] });

  const hist = stats.experiences_per_place;
  const histChart = hist.items === 0 ? empty('No places yet.')
    : barChart(hist.buckets.map(([v, n]) => ({ x: v, parts: { places: n } })), ['places'], { places: '#2563eb' },
      'experiences per place', 'places', { testid: 'experiences-histogram', label: (i) => String((hist.buckets[i] || [''])[0]) });

  const bins = page.relocalization;
  const attempts = bins.reduce((s, b) => s + b.attempts, 0);
  const hoursAgo = (t) => ((t - page.at) / 3600);
  const latency = attempts === 0 ? empty('No relocalization attempts in the last 24 h.')
    : lineChart(['p50', 'p95', 'p99'].map((q, i) => ({
      name: q, colour: ['#2563eb', '#ea580c', '#dc2626'][i],
      points: bins.filter((b) => b.attempts > 0).map((b) => [hoursAgo(b.start + 43200 / bins.length), b[q + '_ms']]),
    })), 'hours (0 = now)', 'latency (ms)', { testid: 'latency', xRange: [-24, 0] });
  const statuses = [...new Set(bins.flatMap((b) => Object.keys(b.by_status)))].sort();
  const outcomes = attempts === 0 ? null
    : barChart(bins.map((b) => ({ x: b.start, parts: b.by_status })), statuses, STATUS_COLOURS, 'hours (0 = now)', 'attempts', {
      testid: 'outcomes', label: (i) => (bins[i] ? hoursAgo(bins[i].start).toFixed(0) : ''),
    });

  const jobs = page.jobs.length === 0 ? empty('No jobs yet.')
    : el('table', { 'data-testid': 'jobs' },
      el('thead', {}, el('tr', {}, ['job', 'kind', 'state', 'progress', 'created', 'updated'].map((h) => el('th', { text: h })))),
      el('tbody', {}, page.jobs.map((j) => el('tr', { 'data-job': j.job },
        el('td', {}, el('a', { href: `/dashboard/maps/${enc}/jobs/${encodeURIComponent(j.job)}`, text: j.job })),
        el('td', { text: j.kind }), el('td', { 'data-field': 'state', text: j.state }),
        el('td', {}, el('span', { class: 'bar' }, el('span', { style: `width:${Math.round(100 * j.progress)}%` })), ' ' + Math.round(100 * j.progress) + ' %'),
        el('td', { text: ago(j.created_at, page.at) }), el('td', { text: ago(j.updated_at, page.at) })))));

  const shownNote = plan.stride > 1
    ? `${int(plan.shown)} of ${int(plan.in_map_frame)} map-frame keyframes drawn (every ${plan.stride}th of each session)`
    : `${int(plan.shown)} keyframes drawn`;
  const outside = plan.keyframes - plan.in_map_frame;
  main.replaceChildren(
    el('h1', { text: info.name }),
    el('div', { class: 'muted', text: `map ${info.id || mapId}` }),
    el('div', { class: 'cards' },
      card('keyframes', stats.keyframes, int(stats.keyframes), 'stat-keyframes'),
      card('map points', stats.map_points, int(stats.map_points), 'stat-map-points'),
      card('places', stats.places, int(stats.places), 'stat-places'),
      card('experiences', stats.experiences, int(stats.experiences), 'stat-experiences'),
      card('sessions', stats.sessions, int(stats.sessions), 'stat-sessions'),
      card('distance driven', stats.distance_m, int(stats.distance_m) + ' m', 'stat-distance'),
      card('database file', stats.bytes.database_file, bytes(stats.bytes.database_file), 'stat-disk'),
      card('relocalized', reloc.success_rate, reloc.attempts === 0 ? '—' : pct(reloc.success_rate), 'stat-success'),
      card('attempts', reloc.attempts, int(reloc.attempts), 'stat-attempts')),
    el('div', { class: 'grid' },
      el('section', { class: 'panel wide' },
        el('h2', {}, 'Floor plan', colourSelect),
        el('div', { class: 'muted', 'data-testid': 'plan-note', text: shownNote + (outside > 0 ? `; ${int(outside)} keyframes of sessions not yet in the map frame` : '') +
          (reloc.regions.length
            ? `; cells: relocalization success per ${reloc.regions[0].size_m} m region (hatched: fewer than ${MIN_REGION_ATTEMPTS} attempts; hover for the 95 % interval)`
            : '; no relocalization attempts yet, so no region cells') }),
        planBox,
        legend(plan.sessions.filter((s) => s.points.length > 0).map((s) => ['session ' + s.session + ' (' + s.robot + ')', sessionColour.get(s.session)]))),
      panel('Map growth: keyframes against distance', growth,
        stats.growth ? el('div', { class: 'muted', text: `map: ${num(stats.growth.overall_per_metre, 2)} keyframes/m overall, ${num(stats.growth.recent_per_metre, 2)} over the last quarter of the distance (flat when the bounds work)` }) : null),
      panel('Experiences per place', histChart,
        el('div', { class: 'muted', text: `${int(hist.items)} places, mean ${num(hist.mean, 2)}, max ${hist.max}` })),
      panel('Relocalization latency (last 24 h)', latency),
      panel('Relocalization outcomes (last 24 h)', outcomes || empty('No relocalization attempts in the last 24 h.'),
        el('div', { class: 'muted', text: Object.entries(reloc.by_status).map(([k, v]) => `${k}: ${int(v)}`).join(' · ') || 'no attempts recorded' })),
      el('section', { class: 'panel wide' }, el('h2', { text: 'Jobs' }), jobs)));
}

async function jobPage(mapId, jobId) {
  const enc = encodeURIComponent(mapId);
  const [info, job] = await Promise.all([api(`/v1/maps/${enc}`), api(`/v1/jobs/${encodeURIComponent(jobId)}`)]);
  crumbs(['fleet', '/dashboard'], [info.name, `/dashboard/maps/${enc}`], ['job ' + jobId]);
  const main = document.getElementById('main');
  const report = job.report || {};
  const head = [
    el('h1', { text: `${job.kind || 'job'} ${jobId}` }),
    el('div', { class: 'cards' },
      card('state', job.state, job.state, 'job-state'),
      card('progress', job.progress, Math.round(100 * job.progress) + ' %', 'job-progress')),
  ];
  const merge = report.merge;
  if (!merge) {
    main.replaceChildren(...head, panel('Report', report.error ? el('div', { class: 'error', text: report.error })
      : el('pre', { 'data-testid': 'report', text: JSON.stringify(report, null, 2) })));
    return;
  }
  if (report.dry_run) head[1].append(card('dry run', 1, 'nothing written', 'dry-run'));
  const c = merge.closures;
  const ate = merge.ate;
  head[1].append(
    card('sessions merged', (report.merged_sessions || []).length, int((report.merged_sessions || []).length), 'merged-sessions'),
    card('keyframes moved', report.keyframes_moved, int(report.keyframes_moved || 0), 'keyframes-moved'),
    card('closures used', c.used, int(c.used), 'closures-used'),
    card('ATE before', ate ? ate.unmerged_m : '', ate ? num(ate.unmerged_m, 3) + ' m' : 'no truth', 'ate-before'),
    card('ATE after', ate ? ate.merged_m : '', ate ? num(ate.merged_m, 3) + ' m' : 'no truth', 'ate-after'));
  const kv = (rows, testid) => el('table', { 'data-testid': testid }, el('tbody', {}, rows.map(([k, v]) => el('tr', {}, el('th', { text: k }), el('td', { class: 'n', text: v })))));
  const closures = kv([
    ['queries tried', int(c.tried)], ['verified', int(c.verified)], ['unusable', int(c.unusable)],
    ['used (inter-session)', int(c.used_inter_session)], ['used (intra-session)', int(c.used_intra_session)],
    ['rejected: inconsistent', int(c.rejected_by_consistency)], ['of those, by the drift gate', int(c.rejected_by_drift_gate)]], 'closures');
  const sessions = el('table', { 'data-testid': 'sessions' },
    el('thead', {}, el('tr', {}, ['session', 'status', 'keyframes', 'closures verified', 'closures used', 'consensus', 'seam before (m)', 'seam after (m)'].map((h) => el('th', { text: h })))),
    el('tbody', {}, merge.sessions.map((s) => el('tr', { 'data-session': s.session },
      el('td', { text: s.session }), el('td', { 'data-field': 'status', text: s.status.state + (s.status.reason ? ': ' + s.status.reason : '') }), el('td', { class: 'n', text: int(s.keyframes) }),
      el('td', { class: 'n', text: int(s.closures_verified) }), el('td', { class: 'n', text: int(s.closures_used) }), el('td', { class: 'n', text: int(s.consensus_support) }),
      el('td', { class: 'n', text: s.seam ? num(s.seam.before_m, 3) : '—' }), el('td', { class: 'n', text: s.seam ? num(s.seam.after_m, 3) : '—' })))));
  const g = merge.graph;
  const loops = !g || g.loops_down_weighted.length === 0 ? empty('No loop factor was down-weighted.')
    : el('table', { 'data-testid': 'down-weighted' },
      el('thead', {}, el('tr', {}, ['keyframe', 'keyframe', 'χ²', 'DCS scale'].map((h) => el('th', { text: h })))),
      el('tbody', {}, g.loops_down_weighted.map((l) => el('tr', {}, el('td', { text: l.from }), el('td', { text: l.to }), el('td', { class: 'n', text: num(l.chi2, 2) }), el('td', { class: 'n', text: num(l.dcs_scale, 3) })))));
  const tracks = report.trajectories || [];
  const plot = (key) => {
    const pts = tracks.flatMap((t) => t[key] || []);
    if (pts.length === 0) return empty('No trajectory recorded.');
    const series = tracks.filter((t) => (t[key] || []).length).map((t, i) => ({ name: 'session ' + t.session, colour: PALETTE[i % PALETTE.length], points: t[key] }));
    return trajectoryPlot(series, 'trajectories-' + key);
  };
  main.replaceChildren(...head,
    el('div', { class: 'grid' },
      panel('Trajectories before (consensus alignment only)', plot('before')),
      panel('Trajectories after the pose-graph solve', plot('after')),
      panel('Closures', closures),
      panel('Pose graph', g ? kv([['keyframes', int(g.keyframes)], ['odometry factors', int(g.odometry_factors)], ['loop factors', int(g.loop_factors)],
        ['cost before', num(g.cost_before, 2)], ['cost after', num(g.cost_after, 2)], ['iterations', int(g.iterations)], ['converged', String(g.converged)]], 'graph') : empty('Nothing was connected: no graph was solved.')),
      el('section', { class: 'panel wide' }, el('h2', { text: 'Sessions' }), sessions),
      panel('Down-weighted loops', loops),
      panel('Timings (s)', kv(Object.entries(merge.timings).map(([k, v]) => [k, num(v, 2)]).concat([['write_back_s', num(report.write_back_seconds, 2)]]), 'timings'))));
}

// Top-down paths at equal scale in x and y.
function trajectoryPlot(series, testid) {
  const W = 620, H = 360;
  const all = series.flatMap((s) => s.points);
  const xr = extent(all.map((p) => p[0])), yr = extent(all.map((p) => p[1]));
  const span = Math.max(xr[1] - xr[0], (yr[1] - yr[0]) * (W - 68) / (H - 46));
  const cx = (xr[0] + xr[1]) / 2, cy = (yr[0] + yr[1]) / 2;
  const ySpan = span * (H - 46) / (W - 68);
  const svg = sv('svg', { width: W, height: H, viewBox: `0 0 ${W} ${H}`, 'data-testid': testid, 'data-points': all.length });
  const { xs, ys } = frame(svg, W, H, [cx - span / 2, cx + span / 2], [cy - ySpan / 2, cy + ySpan / 2], 'x (m)', 'y (m)');
  for (const s of series) {
    svg.append(sv('path', { d: 'M' + s.points.map((p) => `${xs(p[0]).toFixed(1)},${ys(p[1]).toFixed(1)}`).join('L'), fill: 'none', stroke: s.colour, 'stroke-width': 1.5 }));
  }
  return el('div', {}, svg, legend(series.map((s) => [s.name, s.colour])));
}

// ---------------------------------------------------------------- start
function tokenForm(message) {
  const input = el('input', { type: 'password', autocomplete: 'off', placeholder: 'lm_…', 'aria-label': 'access token' });
  return el('form', {
    class: 'token', onsubmit: (e) => { e.preventDefault(); sessionStorage.setItem(TOKEN_KEY, input.value.trim()); location.reload(); },
  }, el('h2', { text: 'Sign in' }), el('div', { class: 'muted', text: message }), input, el('button', { type: 'submit', text: 'open the dashboard' }));
}

async function start() {
  takeTokenFromFragment();
  const signout = document.getElementById('signout');
  if (token()) {
    signout.hidden = false;
    signout.addEventListener('click', () => { sessionStorage.removeItem(TOKEN_KEY); location.reload(); });
  }
  const path = location.pathname.replace(/\/+$/, '');
  let m;
  try {
    if ((m = path.match(/^\/dashboard\/maps\/([^/]+)\/jobs\/([^/]+)$/))) await jobPage(decodeURIComponent(m[1]), decodeURIComponent(m[2]));
    else if ((m = path.match(/^\/dashboard\/maps\/([^/]+)$/))) await mapPage(decodeURIComponent(m[1]));
    else await fleetPage();
    document.body.dataset.state = 'ready';
  } catch (e) {
    const main = document.getElementById('main');
    if (e instanceof ApiError && e.status === 401) {
      main.replaceChildren(tokenForm('A viewer token is needed (ask an operator, or `lifemap token create --role viewer`).'));
      document.body.dataset.state = 'unauthorized';
    } else if (e instanceof ApiError && (e.status === 404 || e.status === 403)) {
      main.replaceChildren(el('h1', { text: 'Not found' }),
        el('div', { class: 'error', 'data-testid': 'not-found', text: 'No such map or job, or this token may not see it.' }),
        el('p', {}, el('a', { href: '/dashboard', text: '← all maps' })));
      document.body.dataset.state = 'not-found';
    } else {
      main.replaceChildren(el('div', { class: 'error', 'data-testid': 'error', text: `Could not load the page: ${e.code || ''} ${e.message}` }));
      document.body.dataset.state = 'error';
    }
  }
}
start();
