/* Catalogue screen (manoeuvres, signal plots, proposals, approval) and test-card screen. */
'use strict';

(function () {
  const {$, el, api, act, fmt} = hapgs;
  let selected = null;       // manoeuvre id shown in the detail panel
  let pending = [];          // pending proposals
  const basisDraft = {};     // proposal id -> basis typed so far (survives re-rendering)

  async function loadCatalogue() {
    hapgs.state.catalogue = await api('GET', '/catalogue');
    hapgs.fillManoeuvreSelects();
    return hapgs.state.catalogue;
  }
  hapgs.loadCatalogue = loadCatalogue;

  /* Every <select> of manoeuvres: the run planner offers approved ones only. */
  hapgs.fillManoeuvreSelects = function fillManoeuvreSelects() {
    const cat = hapgs.state.catalogue;
    for (const [sel, approvedOnly] of [['#plan-manoeuvre', true], ['#card-add-select', false]]) {
      const box = $(sel);
      const keep = box.value;
      box.replaceChildren(...cat.filter(m => !approvedOnly || m.approved)
        .map(m => el('option', {value: m.id}, m.id + (m.approved ? '' : ' (not approved)'))));
      if (keep && [...box.options].some(o => o.value === keep)) box.value = keep;
    }
  };

  function badge(m) {
    return m.approved ? el('span', {class: 'badge ok'}, 'approved') : el('span', {class: 'badge bad'}, 'NOT APPROVED');
  }

  function renderList() {
    const rows = hapgs.state.catalogue.map(m => el('tr', {
      class: m.id === selected ? 'selected' : '', dataset: {id: m.id},
      onclick: () => showDetailSafe(m.id),
    }, el('td', {}, m.id), el('td', {}, m.surface), el('td', {}, m.kind), el('td', {}, m.direction),
       el('td', {}, badge(m), m.source === 'packaged' ? '' : el('span', {class: 'dim small-text'}, ` ${m.source}`)),
       el('td', {}, m.pending_proposals ? el('span', {class: 'badge warn'}, `${m.pending_proposals} pending`) : '')));
    const pendingNew = pending.filter(p => !hapgs.state.catalogue.some(m => m.id === p.manoeuvre_id));
    for (const p of pendingNew) {
      rows.push(el('tr', {class: 'new-proposal', dataset: {id: p.manoeuvre_id}, onclick: () => showDetailSafe(p.manoeuvre_id)},
        el('td', {}, p.manoeuvre_id), el('td', {}, p.spec.surface), el('td', {}, p.spec.kind),
        el('td', {}, p.spec.direction), el('td', {}, el('span', {class: 'badge bad'}, 'NEW, NOT APPROVED')),
        el('td', {}, el('span', {class: 'badge warn'}, '1 pending'))));
    }
    $('#catalogue-table').replaceChildren(
      el('tr', {}, ...['id', 'surface', 'kind', 'first', 'status', 'proposals'].map(h => el('th', {}, h))), ...rows);
  }

  function showDetailSafe(id) {
    showDetail(id).catch(err => hapgs.toast(err instanceof hapgs.ApiError ? `${err.code}: ${err.message}` : String(err.message || err), 'error'));
  }

  async function showDetail(id) {
    selected = id;
    delete $('#detail-plot').dataset.manoeuvre;
    renderList();
    const known = hapgs.state.catalogue.some(m => m.id === id);
    $('#detail-title').textContent = id;
    const proposals = pending.filter(p => p.manoeuvre_id === id);
    if (!known) {
      renderProposals(proposals, {});
      $('#detail-approval').replaceChildren(el('p', {class: 'error'}, 'New manoeuvre: nothing flies until a proposal is approved.'));
      $('#detail-properties').replaceChildren();
      hapgs.plot.linePlot($('#detail-plot'), {series: []});
      $('#detail-plot').dataset.manoeuvre = id;
      $('#propose-spec').value = JSON.stringify(proposals[0] ? proposals[0].spec : {}, null, 2);
      return;
    }
    const [detail, executed, ideal] = await Promise.all([
      api('GET', `/catalogue/${encodeURIComponent(id)}`),
      api('GET', `/catalogue/${encodeURIComponent(id)}/preview?rate_hz=100`),
      api('GET', `/catalogue/${encodeURIComponent(id)}/preview?rate_hz=100&ideal=true`),
    ]);
    if (selected !== id) return;
    const column = detail.spec.surface + '_deg';
    hapgs.plot.linePlot($('#detail-plot'), {
      series: [
        {x: ideal.t_s, y: ideal[column], cls: 'ideal', label: 'ideal', dash: '5,4'},
        {x: executed.t_s, y: executed[column], cls: 'executed', label: `executed (rate limit ${detail.spec.rate_limit_deg_s} °/s)`},
      ],
      hlines: [{y: 0, cls: 'zero'}],
      xlabel: 't [s]', ylabel: `${detail.spec.surface} [deg]`,
    });
    $('#detail-plot').dataset.manoeuvre = id;
    const a = detail.approval;
    $('#detail-approval').replaceChildren(
      el('p', {}, badge(detail), ' ', a ? `by ${a.approved_by} at ${hapgs.time(a.approved_at)} — ${a.basis}` : 'never approved'),
      el('p', {class: 'dim small-text mono'}, detail.content_hash));
    const props = Object.entries(detail.properties || {}).map(([k, v]) =>
      el('tr', {}, el('th', {}, k), el('td', {}, typeof v === 'number' ? fmt(v, 3)
        : Array.isArray(v) ? `${v.length} values` : JSON.stringify(v))));
    const spec = Object.entries(detail.spec).filter(([, v]) => v !== null)
      .map(([k, v]) => el('tr', {}, el('th', {}, k), el('td', {}, Array.isArray(v) ? v.join(', ') : String(v))));
    $('#detail-properties').replaceChildren(...spec, ...props);
    $('#propose-spec').value = JSON.stringify(detail.spec, null, 2);
    renderProposals(proposals, detail.spec);
  }

  /* Each pending proposal with what it changes: a new manoeuvre shows every field, a change
   * shows the fields that differ from the definition that flies now. */
  function renderProposals(proposals, effectiveSpec) {
    if (!proposals.length) { $('#detail-proposals').replaceChildren('none pending'); return; }
    $('#detail-proposals').replaceChildren(...proposals.map(p => {
      const current = p.kind === 'new' ? {} : effectiveSpec;
      const changed = Object.entries(p.spec).filter(([k, v]) => JSON.stringify(v) !== JSON.stringify(current[k]) && v !== null);
      const basis = el('input', {placeholder: 'basis, e.g. loads clearance memo 12', class: 'basis', required: true});
      basis.value = basisDraft[p.proposal_id] || '';
      basis.addEventListener('input', () => { basisDraft[p.proposal_id] = basis.value; });
      const button = el('button', {class: 'approve', dataset: {role: 'approver', proposal: String(p.proposal_id)}}, 'Approve');
      button.addEventListener('click', () => act(button, 'approving…', async () => {
        if (!basis.value.trim()) throw new Error('write the basis of the approval first');
        await api('POST', `/catalogue/proposals/${p.proposal_id}/approve`, {basis: basis.value.trim(), content_hash: p.content_hash});
        hapgs.toast(`approved ${p.manoeuvre_id} (proposal ${p.proposal_id})`);
        delete basisDraft[p.proposal_id];
        await refresh(p.manoeuvre_id);
      }).catch(() => {}));
      return el('div', {class: 'proposal', dataset: {proposal: String(p.proposal_id)}},
        el('div', {}, el('b', {}, `#${p.proposal_id} ${p.kind}`), ` by ${p.author} at ${hapgs.time(p.created_at)}: ${p.note || ''}`),
        el('table', {class: 'kv'}, ...changed.map(([k, v]) => el('tr', {},
          el('th', {}, k), el('td', {}, current[k] === undefined ? '' : `${JSON.stringify(current[k])} → `, el('b', {}, JSON.stringify(v)))))),
        el('div', {class: 'dim small-text mono'}, p.content_hash),
        el('div', {class: 'row'}, basis, button));
    }));
    hapgs.applyRoles();
  }

  async function refresh(keep) {
    const [, proposals] = await Promise.all([loadCatalogue(), api('GET', '/catalogue/proposals?status=pending')]);
    pending = proposals;
    renderList();
    const show = keep || selected || (hapgs.state.catalogue[0] && hapgs.state.catalogue[0].id);
    if (show) await showDetail(show);
  }

  hapgs.screens.catalogue = {
    show: () => refresh(),
    init() {
      $('#propose-form').addEventListener('submit', event => {
        event.preventDefault();
        const button = $('#propose-form button');
        act(button, 'proposing…', async () => {
          let spec;
          try { spec = JSON.parse($('#propose-spec').value); } catch (err) { throw new Error('spec is not valid JSON: ' + err.message); }
          const p = await api('POST', '/catalogue/proposals', {spec, note: $('#propose-note').value});
          hapgs.toast(`proposal ${p.proposal_id} for ${p.manoeuvre_id} is pending approval`);
          $('#propose-box').open = false;
          await refresh(p.manoeuvre_id);
        }).catch(() => {});
      });
    },
  };

  /* ---------------------------------------------------------------- test cards */

  let draft = [];

  function renderDraft() {
    $('#card-entries').replaceChildren(...draft.map((id, i) => el('li', {},
      id, ' ',
      el('button', {type: 'button', class: 'small', title: 'move up', onclick: () => { if (i) { [draft[i - 1], draft[i]] = [draft[i], draft[i - 1]]; renderDraft(); } }}, '↑'),
      el('button', {type: 'button', class: 'small', title: 'remove', onclick: () => { draft.splice(i, 1); renderDraft(); }}, '✕'))));
  }

  async function renderCards() {
    const cards = await api('GET', '/cards');
    const run = hapgs.state.run;
    const busy = run && !['completed', 'aborted', 'failed'].includes(run.state);
    $('#cards-list').replaceChildren(...cards.map(card => {
      const next = card.entries.find(e => e.last_run_state !== 'completed');
      const rehearse = el('button', {class: 'small rehearse', dataset: {role: 'engineer'}}, 'Rehearse in the SITL');
      const results = el('div', {class: 'rehearsal'});
      rehearse.addEventListener('click', () => act(rehearse, 'rehearsing…', async () => {
        const r = await api('POST', '/rehearsals', {card_id: card.id, plots: false});
        renderRehearsal(results, r);
      }).catch(() => {}));
      return el('div', {class: 'card', dataset: {card: card.id}},
        el('h3', {}, card.name, ' ', el('span', {class: 'dim'}, `${card.id}${card.builtin ? ' (built in)' : ''}`), ' ', rehearse),
        el('table', {class: 'list'}, ...card.entries.map(e => {
          const plan = el('button', {class: 'small plan-entry', dataset: {role: 'director', index: String(e.index)}}, 'Plan run');
          plan.addEventListener('click', () => act(plan, 'planning…', async () => {
            const created = await api('POST', '/runs', {card_id: card.id, card_index: e.index});
            hapgs.state.run = created;
            hapgs.toast(`run ${created.id} planned: ${created.manoeuvre_id}`);
            location.hash = '#run';
          }).catch(() => {}));
          if (busy) hapgs.setEnabled(plan, false);
          return el('tr', {class: next === e ? 'next' : ''},
            el('td', {}, String(e.index + 1)), el('td', {}, e.manoeuvre_id),
            el('td', {}, e.last_run_state ? el('span', {class: 'state s-' + e.last_run_state}, e.last_run_state) : el('span', {class: 'dim'}, 'not flown')),
            el('td', {}, plan));
        })), results);
    }));
    hapgs.applyRoles();
  }

  /* Rehearsal: every entry flown in the lockstep SITL, peaks against the limits, the verdict
   * of the envelope watch, and V_TAS against the band drawn from the 10 Hz history. */
  function renderRehearsal(box, r) {
    const f = hapgs.fmt;
    box.replaceChildren(
      el('div', {class: 'dim small-text'}, `rehearsal: lockstep SITL, ${r.turbulence ? 'turbulence' : 'calm air'}, seed ${r.seed}`),
      el('table', {class: 'list rehearsal-table'},
        el('tr', {}, ...['manoeuvre', 'V_TAS min / max [m/s]', '|φ| max [°]', 'n_z min / max', 'load / target', 'verdict'].map(h => el('th', {}, h))),
        ...r.results.map(x => {
          const p = x.peaks, l = x.limits;
          return el('tr', {class: x.would_abort ? 'would-abort' : '', dataset: {manoeuvre: x.manoeuvre_id}},
            el('td', {}, x.manoeuvre_id, x.approved ? '' : el('span', {class: 'badge bad'}, ' not approved')),
            el('td', {class: 'num'}, `${f(p.v_tas_min_m_s)} / ${f(p.v_tas_max_m_s)}`, el('span', {class: 'dim'}, ` (${f(l.v_o_min_m_s, 1)}–${f(l.v_o_max_m_s, 1)})`)),
            el('td', {class: 'num'}, f(p.phi_max_deg, 1), el('span', {class: 'dim'}, ` (${f(l.phi_max_deg, 0)})`)),
            el('td', {class: 'num'}, `${f(p.nz_min)} / ${f(p.nz_max)}`),
            el('td', {class: 'num'}, f(p.load_ratio_max), el('span', {class: 'dim'}, ` (${f(l.load_ratio_max, 2)})`)),
            el('td', {class: 'verdict'}, x.would_abort
              ? el('span', {class: 'badge bad'}, `WOULD ABORT at ${f(x.abort_t_s, 1)} s: ${x.abort_reason}`)
              : el('span', {class: 'badge ok'}, 'no abort')));
        })),
      ...r.results.filter(x => x.history && x.history.t_s).map(x => {
        const svg = document.createElementNS('http://www.w3.org/2000/svg', 'svg');
        svg.setAttribute('viewBox', '0 0 640 180');
        svg.setAttribute('class', 'plot');
        svg.dataset.manoeuvre = x.manoeuvre_id;
        hapgs.plot.linePlot(svg, {
          series: [{x: x.history.t_s, y: x.history.v_tas_m_s, cls: 'executed', label: `${x.manoeuvre_id}: V_TAS [m/s]`}],
          hlines: [{y: x.limits.v_o_min_m_s, cls: 'soft', label: 'V_O,min'}, {y: x.limits.v_o_max_m_s, cls: 'soft', label: 'V_O,max'}],
          vlines: x.would_abort && x.abort_t_s != null ? [{x: x.abort_t_s, cls: 'hard', label: 'envelope watch aborts here'}] : [],
          xlabel: 't [s]',
        });
        return svg;
      }));
  }

  hapgs.screens.cards = {
    async show() {
      await loadCatalogue();
      await renderCards();
    },
    init() {
      $('#card-add').addEventListener('click', () => {
        if ($('#card-add-select').value) { draft.push($('#card-add-select').value); renderDraft(); }
      });
      $('#card-form').addEventListener('submit', event => {
        event.preventDefault();
        act($('#card-form button[type=submit]'), 'saving…', async () => {
          if (!draft.length) throw new Error('add at least one manoeuvre to the card');
          const card = await api('POST', '/cards', {id: $('#card-id').value.trim(), name: $('#card-name').value.trim(), entries: draft});
          hapgs.toast(`card ${card.id} saved with ${card.entries.length} entries`);
          draft = [];
          renderDraft();
          $('#card-form').reset();
          await renderCards();
        }).catch(() => {});
      });
    },
  };
})();
