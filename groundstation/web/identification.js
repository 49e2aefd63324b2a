/* Identification screen: each run's quick-look verdict, and the full estimation of a closed flight
 * (POST /flights/{id}/identification, in the background) with its Table 6 and plots.
 * Also the verdict line of the run panel (hapgs.verdictText). */
'use strict';

(function () {
  const {$, el, api, act, fmt} = hapgs;
  let selected = null;      // flight id shown
  let job = null;           // its newest estimation
  const plotUrls = [];      // object URLs of the shown plots (revoked on redraw)

  /* One line for a verdict: "adequate — all 2 targets within 5 % (worst a_4_4 2.1 %)". */
  hapgs.verdictText = function verdictText(v) {
    if (!v) return '';
    if (v.status === 'pending') return 'quick look: computing…';
    if (v.status === 'error') return `quick look failed: ${v.reason}`;
    return `quick look: ${v.verdict} — ${v.reason}`;
  };
  hapgs.verdictClass = v => 'v-' + (!v ? 'none' : v.status === 'done' ? v.verdict : v.status);

  async function renderFlights() {
    const flights = await api('GET', '/flights');
    if (selected === null && flights.length) {
      const closed = flights.find(f => f.state === 'closed');
      selected = (closed || flights[0]).id;
    }
    $('#ident-flights').replaceChildren(
      el('tr', {}, ...['#', 'flight', 'state', 'opened (UTC)'].map(h => el('th', {}, h))),
      ...flights.map(f => el('tr', {class: f.id === selected ? 'selected' : '', dataset: {flightId: String(f.id)},
                                    onclick: () => { selected = f.id; render().catch(err => hapgs.toast(err.message, 'error')); }},
        el('td', {}, String(f.id)), el('td', {}, f.name), el('td', {}, f.state), el('td', {class: 'mono'}, hapgs.time(f.opened_at)))));
    return flights.find(f => f.id === selected) || null;
  }

  async function renderVerdicts(flight) {
    const runs = flight ? await api('GET', `/runs?flight_id=${flight.id}&limit=1000`) : [];
    if (!runs.length) { $('#ident-verdicts').replaceChildren(el('tr', {}, el('td', {class: 'dim'}, 'no runs in this flight'))); return; }
    $('#ident-verdicts').replaceChildren(
      el('tr', {}, ...['run', 'manoeuvre', 'state', 'verdict', 'targets (σ/|θ| against the threshold)'].map(h => el('th', {}, h))),
      ...runs.slice().reverse().map(r => {
        const v = r.verdict;
        const checks = v && v.checks ? v.checks.map(c => `${c.name} ${c.relative_std == null ? 'not excited' : fmt(100 * c.relative_std, 1) + ' %'}` +
          ` ${c.ok ? '≤' : '>'} ${fmt(100 * c.threshold, 0)} %`).join(', ') : '';
        return el('tr', {dataset: {runId: String(r.id)}},
          el('td', {}, String(r.id)), el('td', {}, r.manoeuvre_id), el('td', {}, r.state),
          el('td', {class: 'verdict-cell ' + hapgs.verdictClass(v)},
            !v ? '—' : v.status === 'done' ? v.verdict : v.status === 'pending' ? 'computing…' : 'error'),
          el('td', {class: 'small-text'}, v ? (checks || v.reason || '') : ''));
      }));
  }

  function renderJob(flight) {
    const form = $('#ident-form button');
    const closed = flight && flight.state === 'closed';
    const active = job && (job.state === 'queued' || job.state === 'running');
    hapgs.setEnabled(form, !!closed && !active);
    let status;
    if (!flight) status = 'no flight';
    else if (!closed) status = 'close the flight to identify its recording (each run gets its quick-look verdict meanwhile)';
    else if (!job) status = 'no estimation yet';
    else if (active) status = `estimation ${job.id} ${job.state} (${job.options.method}, started by ${job.requested_by} at ${hapgs.time(job.started_at || job.created_at)})…`;
    else if (job.state === 'failed') status = `estimation ${job.id} failed${job.interrupted ? ' (interrupted)' : ''}: ${job.error}`;
    else status = `estimation ${job.id} completed at ${hapgs.time(job.finished_at)}: ${job.result.estimate.message}`;
    $('#ident-status').textContent = status;
    $('#ident-status').dataset.state = job ? job.state : 'none';
    $('#ident-job').textContent = job && job.result ? `estimation ${job.id}, ${job.result.estimate.method === 'fem' ? 'filter error' : 'output error'}, ` +
      `${job.result.manoeuvres.length} manoeuvres (${job.result.level})` : '';
    renderTable(job && job.result);
    renderPlots(job);
  }

  function renderTable(result) {
    if (!result) { $('#ident-table').replaceChildren(el('tr', {}, el('td', {class: 'dim'}, 'no estimate'))); $('#ident-fit').textContent = ''; return; }
    const truth = result.rows.some(r => r.true_sitl != null);
    const head = ['parameter', 'derivative', 'linear model', 'start', 'estimate', 'σ', 'σ/|θ| %',
      ...(truth ? ['SITL true', 'Δ/σ'] : []), 'paper estimate', 'paper σ', 'paper %', 'flag'];
    $('#ident-table').replaceChildren(el('tr', {}, ...head.map(h => el('th', {}, h))),
      ...result.rows.map(r => el('tr', {class: r.flag === 'ok' ? '' : 'flagged', dataset: {parameter: r.parameter}},
        el('td', {class: 'mono'}, r.parameter), el('td', {}, r.derivative || ''),
        el('td', {class: 'num'}, fmt(r.linear_model, 4)), el('td', {class: 'num'}, fmt(r.start, 4)),
        el('td', {class: 'num estimate'}, fmt(r.estimate, 4) + (r.flag === 'ok' ? '' : ' ⚑')),
        el('td', {class: 'num'}, r.std == null ? '∞' : fmt(r.std, 4)), el('td', {class: 'num'}, fmt(r.relative_error_pct, 2)),
        ...(truth ? [el('td', {class: 'num'}, fmt(r.true_sitl, 4)), el('td', {class: 'num'}, fmt(r.distance_sigma, 2))] : []),
        el('td', {class: 'num'}, fmt(r.paper_estimate, 4)), el('td', {class: 'num'}, fmt(r.paper_std, 4)),
        el('td', {class: 'num'}, fmt(r.paper_relative_error_pct, 2)), el('td', {class: 'small-text'}, r.flag))));
    const fit = result.estimate.fit || {};
    $('#ident-fit').textContent = `${result.estimate.iterations} iterations, ${result.estimate.converged ? 'converged' : 'NOT converged'}; ` +
      Object.entries(fit).map(([k, f]) => `${k} Theil ${fmt(f.theil, 3)} R² ${fmt(f.r2, 3)}`).join(' · ') +
      `; ${fmt(result.timings_s.estimate, 1)} s`;
  }

  async function renderPlots(current) {
    const box = $('#ident-plots');
    while (plotUrls.length) URL.revokeObjectURL(plotUrls.pop());
    box.replaceChildren();
    if (!current || !current.plots.length) return;
    for (const path of current.plots) {
      // the plots need the token like every API read: fetched, then shown from a blob URL
      const response = await fetch(path, {headers: {Authorization: 'Bearer ' + hapgs.state.token}});
      if (!response.ok || job !== current) continue;
      const url = URL.createObjectURL(await response.blob());
      plotUrls.push(url);
      box.appendChild(el('img', {src: url, alt: path.split('/').pop(), dataset: {plot: path.split('/').pop()}}));
    }
  }

  async function render() {
    const flight = await renderFlights();
    $('#ident-title').textContent = flight ? `Flight ${flight.id} ${flight.name} (${flight.state})` : 'Select a flight';
    await renderVerdicts(flight);
    job = null;
    if (flight) {
      try { job = await api('GET', `/flights/${flight.id}/identification`); } catch (err) { if (err.status !== 404) throw err; }
    }
    renderJob(flight);
    hapgs.applyRoles();
  }

  const shown = () => document.body.dataset.screen === 'identification';

  hapgs.on('identification', msg => {
    const j = msg.identification;
    if (!shown() || !j || j.flight_id !== selected) return;
    if (j.state === 'completed' || j.state === 'failed' || !job || job.id !== j.id) render().catch(() => {});
    else { job = {...job, ...j, result: job.result}; $('#ident-status').dataset.state = j.state; renderJob({id: selected, state: 'closed'}); }
  });
  hapgs.on('verdict', msg => {
    const st = hapgs.state;
    if (st.run && st.run.id === msg.run_id) { st.run = {...st.run, verdict: msg.verdict}; if (hapgs.renderRun) hapgs.renderRun(); }
    if (shown()) render().catch(() => {});
  });

  hapgs.screens.identification = {
    show: render,
    init() {
      $('#ident-form').addEventListener('submit', event => {
        event.preventDefault();
        if (selected === null) return;
        act($('#ident-form button'), 'starting…', async () => {
          job = await api('POST', `/flights/${selected}/identification`, {
            method: $('#ident-method').value, start: $('#ident-start').value, amplitude_check: $('#ident-amplitude').checked,
            free: $('#ident-free').value.split(',').map(x => x.trim().toLowerCase()).filter(Boolean),
          });
          renderJob({id: selected, state: 'closed'});
        }).catch(() => {});
      });
    },
  };
})();
