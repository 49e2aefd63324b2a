/* Alerts screen (from the live stream) and the flight's audit trail. */
'use strict';

(function () {
  const {$, el, api} = hapgs;

  function alertTime(a) {
    return a.t_ns ? new Date(a.t_ns / 1e6).toISOString().replace('T', ' ').replace('Z', '') : '—';
  }

  function renderAlerts() {
    const alerts = hapgs.state.alerts;
    if (!alerts.length) { $('#alerts-table').replaceChildren(el('tr', {}, el('td', {class: 'dim'}, 'no alerts since sign-in'))); return; }
    $('#alerts-table').replaceChildren(
      el('tr', {}, ...['time (UTC)', 'rule', 'severity', 'value', 'message'].map(h => el('th', {}, h))),
      ...alerts.map(a => el('tr', {class: 'severity-' + a.severity + (a.active ? ' active' : ''), dataset: {rule: a.rule}},
        el('td', {class: 'mono'}, alertTime(a)), el('td', {}, a.rule), el('td', {}, a.severity),
        el('td', {}, a.value == null ? '' : `${hapgs.fmt(a.value, 2)} (limit ${hapgs.fmt(a.limit, 2)})`),
        el('td', {}, hapgs.alertText(a)))));
  }

  hapgs.on('alert', () => { if (document.body.dataset.screen === 'alerts') renderAlerts(); });
  hapgs.screens.alerts = {show: async () => renderAlerts()};

  /* ---------------------------------------------------------------- audit */

  async function renderAudit() {
    const all = $('#audit-all').checked;
    const flight = hapgs.state.flight || (hapgs.loadFlight ? await hapgs.loadFlight() : null);
    const entries = await api('GET', '/audit?limit=500');
    let shown = entries;
    if (!all && flight) {
      // The flight's trail: everything recorded while it was open (requests, run transitions,
      // vehicle commands and acks, envelope alerts and aborts), plus its own records.
      const opened = Date.parse(flight.opened_at) - 1000;
      const closed = flight.closed_at ? Date.parse(flight.closed_at) + 1000 : Infinity;
      shown = entries.filter(e => e.target === `flight:${flight.id}` ||
        (Date.parse(e.at) >= opened && Date.parse(e.at) <= closed));
    }
    $('#audit-scope').textContent = !all && flight ? `flight ${flight.id} ${flight.name}` : 'all entries';
    $('#audit-table').replaceChildren(
      el('tr', {}, ...['#', 'time (UTC)', 'actor', 'role', 'action', 'target', 'result', 'detail'].map(h => el('th', {}, h))),
      ...shown.map(e => el('tr', {class: e.result === 'ok' ? '' : 'refused', dataset: {action: e.action}},
        el('td', {}, String(e.id)), el('td', {class: 'mono'}, hapgs.time(e.at)), el('td', {}, e.actor), el('td', {}, e.role || ''),
        el('td', {}, e.action), el('td', {}, e.target || ''), el('td', {}, e.result),
        el('td', {class: 'mono small-text'}, e.detail ? JSON.stringify(e.detail) : ''))));
  }

  hapgs.screens.audit = {
    show: renderAudit,
    init() {
      $('#audit-refresh').addEventListener('click', () => renderAudit().catch(err => hapgs.toast(err.message, 'error')));
      $('#audit-all').addEventListener('change', () => renderAudit().catch(err => hapgs.toast(err.message, 'error')));
    },
  };
})();
