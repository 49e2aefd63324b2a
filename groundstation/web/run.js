/* Run screen: flight, planning, upload / verify / arm / start, pre-start checks, live envelope. */
'use strict';

(function () {
  const {$, el, api, act, fmt} = hapgs;
  const TERMINAL = ['completed', 'aborted', 'failed'];
  // Indicative thresholds until GET /aircraft answers: HAP-alpha's (groundstation.envelope.rules
  // defaults, Table 4). The service decides; the console only shows the aircraft's own numbers.
  const TABLE4 = {v_s_m_s: 6.5, v_o_min_m_s: 9.1, v_o_max_m_s: 11.0, v_ne_m_s: 14.5,
                  prestart_v_std_max_m_s: 0.3, prestart_bank_max_deg: 2.0};
  const envelope = () => (hapgs.state.aircraft && hapgs.state.aircraft.envelope) || TABLE4;
  const startModes = () => (hapgs.state.aircraft && hapgs.state.aircraft.start_modes) || ['HOLD'];
  // One row per envelope rule: the service's margin keys (docs/api.md spelling as fallback),
  // label, unit, the margin drawn as a full bar, and below what margin the row turns amber.
  const MARGINS = [
    [['v_s', 'v_s_m_s'], 'V_TAS above V_S', 'm/s', 4.0, 1.0],
    [['v_o_min', 'v_o_min_m_s'], 'V_TAS above V_O,min', 'm/s', 1.5, 0.3],
    [['v_o_max', 'v_o_max_m_s'], 'V_TAS below V_O,max', 'm/s', 1.5, 0.3],
    [['v_ne', 'v_ne_m_s'], 'V_TAS below V_NE', 'm/s', 5.0, 1.0],
    [['bank', 'phi_deg'], 'bank to limit', 'deg', 7.0, 2.0],
    [['nz_min', 'nz'], 'n_z above its minimum', '–', 0.5, 0.1],
    [['nz_max'], 'n_z below its maximum', '–', 0.5, 0.1],
    [['load_ratio'], 'load to 50 % of target', '–', 0.5, 0.1],
    [['telemetry'], 'telemetry age to timeout', 's', 1.0, 0.2],
    [['heartbeat'], 'heartbeat age to timeout', 's', 3.0, 0.5],
  ];
  const margin = (m, keys) => { for (const k of keys) if (m && m[k] != null) return m[k]; return null; };
  const vtas = [];          // [t_s, v] of the last 60 s
  let lastStrip = 0;
  let refusal = null;       // failed_checks of the last refused start

  /* ---------------------------------------------------------------- flight */

  async function loadFlight() {
    const flights = await api('GET', '/flights');
    const open = flights.find(f => f.state === 'open') || null;
    hapgs.state.flight = open || flights.reduce((a, b) => (!a || b.id > a.id ? b : a), null);
    const f = hapgs.state.flight;
    $('#flight-info').replaceChildren(f
      ? el('span', {}, el('b', {}, `flight ${f.id} ${f.name}`), ` ${f.state}, opened by ${f.opened_by} at ${hapgs.time(f.opened_at)}`,
          f.recording ? el('span', {class: 'dim'}, ` — ${f.recording.file}, ${f.recording.messages || 0} messages`) : '')
      : 'no flight yet');
    $('#flight-open-form').hidden = !!open;
    $('#flight-close').hidden = !open;
    return f;
  }
  hapgs.loadFlight = loadFlight;

  /* ---------------------------------------------------------------- run */

  function renderRun() {
    const run = hapgs.state.run;
    $('#run-id').textContent = run ? `#${run.id}` : '';
    const state = run ? run.state : 'none';
    $('#run-state').textContent = state;
    $('#run-state').className = 'state s-' + state;
    $('#run-manoeuvre').textContent = run
      ? `${run.manoeuvre_id}${run.card_id ? ` — card ${run.card_id} entry ${run.card_index + 1}` : ''} — ${run.content_hash || ''}` : 'no run planned';
    $('#run-reason').hidden = !(run && run.reason);
    $('#run-reason').textContent = run && run.reason ? `${run.state}: ${run.reason}${run.interrupted ? ' (interrupted)' : ''}` : '';
    hapgs.setEnabled($('#btn-upload'), !!run && run.state === 'planned');
    hapgs.setEnabled($('#btn-arm'), !!run && run.state === 'verified');
    hapgs.setEnabled($('#btn-start'), !!run && run.state === 'armed');
    const up = run && run.upload;
    $('#run-upload').textContent = up
      ? `verified on the autopilot: ${up.remote_path}, ${up.bytes} bytes, CRC32 ${typeof up.crc32 === 'number' ? '0x' + (up.crc32 >>> 0).toString(16).padStart(8, '0') : up.crc32}, table ${String(up.table_sha256).slice(0, 16)}…` : '';
    const verdict = run && run.verdict;
    $('#run-verdict').hidden = !verdict;
    $('#run-verdict').textContent = hapgs.verdictText ? hapgs.verdictText(verdict) : '';
    $('#run-verdict').className = 'verdict ' + (hapgs.verdictClass ? hapgs.verdictClass(verdict) : '');
    $('#run-history').replaceChildren(...(run ? run.history : []).map(h =>
      el('li', {}, `${hapgs.time(h.at)} ${h.state}`, h.by ? ` by ${h.by}` : '', h.reason ? ` — ${h.reason}` : '')));
    $('#prestart-refusal').hidden = !refusal;
    if (refusal) {
      $('#prestart-refusal').replaceChildren('Start refused: ',
        ...refusal.map(c => el('div', {class: 'failed-check'}, el('b', {}, c.check), ': ', c.detail)));
    }
    document.body.dataset.runState = state;
  }

  hapgs.renderRun = () => { if (document.body.dataset.screen === 'run') renderRun(); };

  async function step(button, label, path) {
    const run = hapgs.state.run;
    if (!run) return;
    refusal = null;
    try {
      hapgs.state.run = await act(button, label, () => api('POST', `/runs/${run.id}/${path}`));
    } catch (err) {
      if (err.data && err.data.failed_checks) refusal = err.data.failed_checks;
      try { hapgs.state.run = await api('GET', `/runs/${run.id}`); } catch (_) { /* keep */ }
    }
    renderRun();
  }

  /* ---------------------------------------------------------------- pre-start checks */

  function vStd(windowS) {
    if (!vtas.length) return null;
    const tEnd = vtas[vtas.length - 1][0];
    const xs = vtas.filter(([t]) => t >= tEnd - windowS).map(([, v]) => v);
    if (xs.length < 3) return null;
    const mean = xs.reduce((a, b) => a + b, 0) / xs.length;
    return Math.sqrt(xs.reduce((a, b) => a + (b - mean) ** 2, 0) / xs.length);
  }

  function renderChecks() {
    const st = hapgs.state, v = st.vehicle, env = st.envelope, tel = st.telemetry;
    const m = env && env.margins ? env.margins : {};
    const lo = margin(m, ['v_o_min', 'v_o_min_m_s']), hi = margin(m, ['v_o_max', 'v_o_max_m_s']);
    const std = vStd(3.0);
    const lim = envelope(), modes = startModes();
    const vStdMax = lim.prestart_v_std_max_m_s, bankMax = lim.prestart_bank_max_deg;
    const active = Object.keys(st.activeAlerts);
    const checks = [
      ['link', v ? v.link_alive : null, v ? `heartbeat ${fmt(v.heartbeat_age_s, 1, 's')} ago` : 'no vehicle message yet'],
      ['mode', v ? modes.includes(v.mode) : null, v ? `mode ${v.mode} (starts in ${modes.join(', ')}), player ${v.player_state}` : '—'],
      ['v_tas_band', lo == null || hi == null ? null : lo >= 0 && hi >= 0,
        tel ? `V_TAS ${fmt(tel.v_tas_m_s, 2, 'm/s')}` : '—'],
      ['v_tas_steady', std === null ? null : std <= vStdMax, `σ(3 s) ${fmt(std, 2, 'm/s')} ≤ ${vStdMax}`],
      ['wings_level', tel && tel.phi_deg != null ? Math.abs(tel.phi_deg) <= bankMax : null,
        tel ? `φ ${fmt(tel.phi_deg, 1, '°')} (≤ ${bankMax}°)` : '—'],
      ['no_alert', active.length === 0, active.length ? active.join(', ') : 'none'],
    ];
    $('#prestart').replaceChildren(...checks.map(([name, ok, detail]) =>
      el('li', {class: ok === null ? 'unknown' : ok ? 'pass' : 'fail', dataset: {check: name}},
        el('span', {class: 'mark'}, ok === null ? '?' : ok ? '✓' : '✗'), ` ${name} `, el('span', {class: 'dim'}, detail))));
  }

  /* ---------------------------------------------------------------- envelope + telemetry */

  function limitsFrom(tel, m) {
    const lim = envelope();
    if (!tel || tel.v_tas_m_s == null || !m) return lim;
    const v = tel.v_tas_m_s;
    const pick = (key, sign) => { const d = margin(m, [key.replace('_m_s', ''), key]); return d == null ? lim[key] : v + sign * d; };
    return {v_s_m_s: pick('v_s_m_s', -1), v_o_min_m_s: pick('v_o_min_m_s', -1), v_o_max_m_s: pick('v_o_max_m_s', 1), v_ne_m_s: pick('v_ne_m_s', 1)};
  }

  function renderEnvelope() {
    const env = hapgs.state.envelope;
    const status = env ? env.status : '?';
    $('#env-status').textContent = status + (env && env.armed ? ' · armed: a violation aborts now' : '');
    $('#env-status').className = 'state env-' + status;
    const ttl = env ? env.time_to_limit_s : null;
    $('#ttl').textContent = ttl == null || ttl > 600 ? 'time to limit: — (not approaching a limit)'
      : ttl <= 0 ? `beyond the limit: ${env.limit || '?'}`
      : `time to limit: ${fmt(ttl, 1, 's')}${env.limit ? ` (${env.limit})` : ''}`;
    $('#ttl').className = 'ttl' + (ttl != null && ttl < 5 ? ' urgent' : '');
    const m = env && env.margins ? env.margins : {};
    $('#margins').replaceChildren(...MARGINS.map(([keys, label, unit, scale, warn]) => {
      const value = margin(m, keys);
      const key = keys[0];
      const cls = value == null ? 'unknown' : value < 0 ? 'beyond' : value < warn ? 'warn' : 'ok';
      const width = value == null ? 0 : Math.max(0, Math.min(1, value / scale)) * 100;
      return el('tr', {class: cls, dataset: {margin: key}},
        el('th', {}, label), el('td', {class: 'num'}, fmt(value, 2, unit)),
        el('td', {class: 'bar'}, el('div', {style: `width:${width.toFixed(0)}%`})));
    }));
  }

  function renderTelemetry() {
    const t = hapgs.state.telemetry;
    const s = t && t.surfaces_deg ? t.surfaces_deg : {};
    const rows = [
      ['V_TAS', fmt(t && t.v_tas_m_s, 2, 'm/s')], ['bank φ', fmt(t && t.phi_deg, 1, '°')],
      ['pitch θ', fmt(t && t.theta_deg, 1, '°')], ['heading ψ', fmt(t && t.psi_deg, 0, '°')],
      ['n_z', fmt(t && t.nz, 2)], ['altitude', fmt(t && t.alt_m, 1, 'm')],
      ['surfaces', `stab ${fmt(s.stabiliser, 1)}° ail ${fmt(s.aileron, 1)}° rud ${fmt(s.rudder, 1)}°`],
      ['load / target', fmt(t && t.load_ratio_max, 2)],
    ];
    $('#telemetry').replaceChildren(...rows.map(([k, v]) => el('tr', {}, el('th', {}, k), el('td', {class: 'num'}, v))));
  }

  function renderStrip() {
    const now = performance.now();
    if (now - lastStrip < 200 || document.body.dataset.screen !== 'run') return;
    lastStrip = now;
    const lim = limitsFrom(hapgs.state.telemetry, hapgs.state.envelope && hapgs.state.envelope.margins);
    const t0 = vtas.length ? vtas[vtas.length - 1][0] : 0;
    hapgs.plot.linePlot($('#vtas-strip'), {
      series: [{x: vtas.map(([t]) => t - t0), y: vtas.map(([, v]) => v), cls: 'executed', label: 'V_TAS [m/s]'}],
      hlines: [
        {y: lim.v_s_m_s, cls: 'hard', label: 'V_S'}, {y: lim.v_o_min_m_s, cls: 'soft', label: 'V_O,min'},
        {y: lim.v_o_max_m_s, cls: 'soft', label: 'V_O,max'}, {y: lim.v_ne_m_s, cls: 'hard', label: 'V_NE'},
      ],
      yRange: [Math.floor(envelope().v_s_m_s - 1), Math.ceil(envelope().v_ne_m_s + 1)], xlabel: 't [s]',
    });
  }

  hapgs.on('telemetry', msg => {
    if (msg.v_tas_m_s != null && msg.t_ns != null) {
      vtas.push([msg.t_ns / 1e9, msg.v_tas_m_s]);
      const cutoff = msg.t_ns / 1e9 - 60;
      while (vtas.length && vtas[0][0] < cutoff) vtas.shift();
    }
    if (document.body.dataset.screen === 'run') { renderTelemetry(); renderStrip(); renderChecks(); }
  });
  hapgs.on('envelope', () => { if (document.body.dataset.screen === 'run') { renderEnvelope(); renderChecks(); } });
  hapgs.on('vehicle', () => { if (document.body.dataset.screen === 'run') renderChecks(); });
  hapgs.on('alert', () => { if (document.body.dataset.screen === 'run') renderChecks(); });
  hapgs.on('run', msg => {
    const before = hapgs.state.flight && hapgs.state.flight.id;
    if (document.body.dataset.screen === 'run') renderRun();
    if (msg.run && msg.run.flight_id !== before && hapgs.state.me) loadFlight().catch(() => {});
  });

  /* ---------------------------------------------------------------- aircraft */

  // The aircraft the service flies (hapgs serve --aircraft): its name and speed band on every screen.
  async function loadAircraft() {
    if (!hapgs.state.aircraft) hapgs.state.aircraft = await api('GET', '/aircraft');
    const a = hapgs.state.aircraft, e = a.envelope;
    const info = $('#aircraft-info');
    info.textContent = `${a.name} · V_O ${fmt(e.v_o_min_m_s, 1)}–${fmt(e.v_o_max_m_s, 1)} m/s`;
    info.title = `${a.label} (${a.autopilot}): V_S ${e.v_s_m_s} m/s, V_O ${e.v_o_min_m_s}–${e.v_o_max_m_s} m/s, ` +
      `V_NE ${e.v_ne_m_s} m/s, bank ≤ ${e.bank_limit_deg}°; starts in ${a.start_modes.join(', ')}`;
    info.dataset.aircraft = a.name;
    info.className = 'pill';
    return a;
  }
  hapgs.loadAircraft = loadAircraft;

  async function refresh() {
    await Promise.all([
      loadAircraft(),
      loadFlight(),
      hapgs.loadCatalogue(),
      api('GET', '/runs?limit=1').then(runs => { if (runs.length && (!hapgs.state.run || runs[0].id >= hapgs.state.run.id)) hapgs.state.run = runs[0]; }),
    ]);
    renderRun(); renderChecks(); renderEnvelope(); renderTelemetry();
    lastStrip = 0; renderStrip();
    hapgs.applyRoles();
  }

  // Without the live stream (reconnecting), keep the run state current by polling.
  setInterval(() => {
    const st = hapgs.state;
    const live = st.ws && st.ws.readyState === 1;
    if (live || !st.me || !st.run || TERMINAL.includes(st.run.state)) return;
    api('GET', `/runs/${st.run.id}`).then(run => { st.run = run; renderRun(); }).catch(() => {});
  }, 2000);

  hapgs.screens.run = {
    show: refresh,
    refresh: () => refresh().catch(() => {}),
    init() {
      $('#btn-upload').addEventListener('click', () => step($('#btn-upload'), 'uploading + verifying…', 'upload'));
      $('#btn-arm').addEventListener('click', () => step($('#btn-arm'), 'arming…', 'arm'));
      $('#btn-start').addEventListener('click', () => step($('#btn-start'), 'starting…', 'start'));
      $('#plan-form').addEventListener('submit', event => {
        event.preventDefault();
        act($('#plan-form button'), 'planning…', async () => {
          refusal = null;
          hapgs.state.run = await api('POST', '/runs', {manoeuvre_id: $('#plan-manoeuvre').value});
          renderRun();
        }).catch(() => {});
      });
      $('#flight-open-form').addEventListener('submit', event => {
        event.preventDefault();
        act($('#flight-open-form button'), 'opening…', async () => {
          await api('POST', '/flights', {name: $('#flight-name').value.trim(), notes: '', metadata: {opened_from: 'console'}});
          $('#flight-name').value = '';
          await loadFlight();
        }).catch(() => {});
      });
      $('#flight-close').addEventListener('click', () => act($('#flight-close'), 'closing…', async () => {
        await api('POST', `/flights/${hapgs.state.flight.id}/close`);
        await loadFlight();
      }).catch(() => {}));
    },
  };
})();
