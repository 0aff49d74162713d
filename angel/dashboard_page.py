"""The dashboard's one page: HTML, CSS and script inline, plotly.js from the dashboard itself
(``/assets/plotly.js``): nothing is fetched from outside the machine."""

from __future__ import annotations

__all__ = ["PAGE"]

PAGE = r"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>ANGEL dashboard</title>
<meta name="viewport" content="width=device-width, initial-scale=1">
<style>
body { font: 14px/1.4 system-ui, sans-serif; margin: 0 auto; max-width: 1400px; padding: 8px 20px 60px; color: #1b1b1b; }
h1 { font-size: 20px; margin: 6px 0; } h2 { font-size: 16px; margin: 18px 0 6px; border-bottom: 1px solid #ddd; }
table { border-collapse: collapse; font-variant-numeric: tabular-nums; margin: 4px 0; }
th, td { border: 1px solid #d5d5d5; padding: 2px 7px; text-align: left; white-space: nowrap; }
th { background: #f3f3f3; } th.sort { cursor: pointer; } td.num { text-align: right; }
tr.sel td { background: #eef5ff; } .bad { color: #c62828; } .ok { color: #1a7f37; } .muted { color: #777; }
button { font: inherit; padding: 0 6px; } .bar { background: #e8e8e8; width: 120px; height: 10px; display: inline-block; }
.bar > span { background: #3b7ddd; height: 10px; display: block; } #notice { min-height: 1.4em; }
textarea { width: 100%; height: 180px; font: 12px monospace; } .grid { display: grid; grid-template-columns: 1fr 1fr; gap: 12px; }
.plot { width: 100%; height: 380px; contain: strict; } .scroll { overflow-x: auto; contain: content; }
</style></head>
<body data-ready="0">
<h1>ANGEL <span class="muted" id="coordinator"></span></h1>
<div id="notice"></div>
<h2>Modules</h2><div class="scroll"><table id="modules"><thead><tr><th>Module</th><th>Host</th><th>PID</th>
<th>Up</th><th>Heartbeat</th><th>Doing</th></tr></thead><tbody></tbody></table></div>
<h2>Runs</h2><div class="scroll"><table id="runs"><thead><tr><th>Run</th><th>Name</th><th>State</th><th>Progress</th>
<th>Nets</th><th>Done</th><th>Running</th><th>Queued</th><th>Failed</th><th>Best</th><th>Best test error</th>
<th>Report</th></tr></thead><tbody></tbody></table></div>
<h2>Nets <span class="muted" id="nets-count"></span></h2>
<div>Filter <input id="filter" size="24" placeholder="id or stage">
<select id="state-filter"><option value="">any state</option><option>running</option><option>queued</option>
<option>finished</option><option>stopped</option><option>diverged</option><option>killed</option><option>pruned</option>
<option>failed</option></select>
<button id="prev">&larr;</button> <span id="page-of"></span> <button id="next">&rarr;</button></div>
<div class="scroll"><table id="nets"><thead><tr>
<th class="sort" data-sort="net_id">Net</th><th class="sort" data-sort="stage">Stage</th><th class="sort" data-sort="state">State</th>
<th class="sort" data-sort="epoch">Epoch</th><th class="sort" data-sort="best_test_error">Best test error</th>
<th class="sort" data-sort="test_error">Test error</th><th class="sort" data-sort="worker">Machine</th>
<th class="sort" data-sort="moves">Moves</th><th class="sort" data-sort="updated">Updated</th><th></th></tr></thead>
<tbody></tbody></table></div>
<div class="grid"><div><h2>Fitness surface <select id="stage"></select></h2><div id="surface" class="plot"></div></div>
<div><h2>Curve <span class="muted" id="curve-net"></span></h2><div id="curve" class="plot"></div></div></div>
<h2>Workers <span class="muted" id="workers-more"></span></h2><div class="scroll"><table id="workers"><thead><tr><th>Worker</th><th>Host</th><th>Speed (M WA/s)</th>
<th>Available</th><th>Why</th><th>Slots</th><th>Threads</th><th>Jobs</th><th>Devices</th></tr></thead><tbody></tbody></table></div>
<h2>Submit a search</h2>
<div>File name <input id="filename" value="search.yaml" size="30"> (relative data paths resolve where the dashboard runs)</div>
<textarea id="descriptor" spellcheck="false" placeholder="name: my-search&#10;data: ...&#10;stages: ..."></textarea>
<div><button id="submit">Submit</button> <span id="submit-result"></span></div>
<ul id="submit-errors" class="bad"></ul>
<script>
(function () {
  var params = new URLSearchParams(location.search);
  if (params.get('token')) {
    sessionStorage.setItem('angel-token', params.get('token'));
    history.replaceState(null, '', location.pathname);
  }
  var token = sessionStorage.getItem('angel-token') || '';
  var st = {run: null, stage: null, net: null, sort: 'updated', desc: true, offset: 0, limit: 100, netsVersion: -1,
            overview: null, surfaceKey: ''};
  function $(id) { return document.getElementById(id); }
  function esc(s) { return String(s == null ? '' : s).replace(/[&<>"']/g, function (c) {
    return {'&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;', "'": '&#39;'}[c]; }); }
  function num(x, d) { return x == null ? '—' : Number(x).toFixed(d == null ? 4 : d); }
  function ago(t) { if (!t) { return '—'; } var s = Date.now() / 1000 - t; return s < 60 ? s.toFixed(0) + ' s' : (s / 60).toFixed(0) + ' min'; }
  function notice(text, bad) { var n = $('notice'); n.textContent = text || ''; n.className = bad ? 'bad' : 'ok'; }
  function getJSON(url) { return fetch(url).then(function (r) { return r.json(); }); }
  function post(action, body) {
    return fetch('/api/' + action, {method: 'POST', headers: {'content-type': 'application/json', 'x-angel-token': token},
      body: JSON.stringify(body)}).then(function (r) { return r.json().then(function (j) { j.status = r.status; return j; }); });
  }
  function rows(tbody, html) {  // redrawn only when it changed: a big table's layout is most of an update
    var text = html.join('');
    if (tbody.__angelHTML !== text) { tbody.innerHTML = text; tbody.__angelHTML = text; }
  }

  function renderOverview(o) {
    st.overview = o;
    var c = o.coordinator || {};
    $('coordinator').textContent = c.pid ? ('coordinator pid ' + c.pid + (c.runs_dir ? ', run store ' + c.runs_dir : '')) : '';
    var d = o.dashboard || {};
    if (d.error) { notice('cannot reach the Monitor: ' + d.error, true); } else if ($('notice').className === 'bad' && $('notice').textContent.indexOf('Monitor') >= 0) { notice(''); }
    rows($('modules').tBodies[0], (o.modules || []).map(function (m) {
      return '<tr><td>' + esc(m.name) + '</td><td>' + esc(m.host) + '</td><td class="num">' + m.pid + '</td><td class="num">' +
        num(m.uptime, 0) + ' s</td><td class="num">' + num(m.heartbeat_age, 1) + ' s</td><td>' + esc(m.doing) + '</td></tr>'; }));
    var runs = o.runs || [];
    if (!st.run && runs.length) { st.run = runs[runs.length - 1].run_id; }
    rows($('runs').tBodies[0], runs.map(function (r) {
      var frac = r.work_planned ? Math.min(1, r.work_done / r.work_planned) : (r.nets ? r.done / r.nets : 0);
      var cls = r.state === 'failed' ? 'bad' : r.state === 'finished' ? 'ok' : '';
      return '<tr data-run="' + esc(r.run_id) + '" class="' + (r.run_id === st.run ? 'sel' : '') + '"><td><a href="#" data-pick="' +
        esc(r.run_id) + '">' + esc(r.run_id) + '</a></td><td>' + esc(r.name) + '</td><td class="' + cls + '" title="' +
        esc(r.message) + '">' + esc(r.state) + (r.message ? ': ' + esc(r.message).slice(0, 80) : '') + '</td><td><span class="bar"><span style="width:' +
        (100 * frac).toFixed(1) + '%"></span></span> ' + (100 * frac).toFixed(0) + '%</td><td class="num">' + r.nets +
        '</td><td class="num">' + r.done + '</td><td class="num">' + r.running + '</td><td class="num">' + r.queued +
        '</td><td class="num">' + r.failed + '</td><td>' + esc(r.best || '—') + '</td><td class="num">' + num(r.best_test_error) +
        '</td><td><code>angel report ' + esc(r.run_id) + ' --runs ' + esc(c.runs_dir || 'RUNS') + '</code></td></tr>'; }));
    var workers = (o.workers || []).slice().sort(function (a, b) { return (b.jobs || []).length - (a.jobs || []).length; });
    var shown = st.allWorkers ? workers : workers.slice(0, 50);
    $('workers-more').innerHTML = workers.length > shown.length ? ' ' + shown.length + ' of ' + workers.length +
      ' (busy first) <a href="#" id="all-workers">show all</a>' : '';
    rows($('workers').tBodies[0], shown.map(function (w) {
      return '<tr><td>' + esc(w.worker_id) + '</td><td>' + esc(w.host) + '</td><td class="num">' + num(w.speed / 1e6, 1) +
        '</td><td class="' + (w.available ? 'ok' : 'bad') + '">' + (w.available ? 'yes' : 'no') + '</td><td>' + esc(w.reason) +
        '</td><td class="num">' + w.slots + '</td><td class="num">' + (w.threads || '—') + '</td><td>' + esc((w.jobs || []).join(', ')) +
        '</td><td>' + esc((w.devices || []).map(function (x) { return x.device + ' ' + (x.speed / 1e6).toFixed(1); }).join(', ')) + '</td></tr>'; }));
    var run = runs.filter(function (r) { return r.run_id === st.run; })[0];
    var stages = run ? Object.keys(run.stages || {}) : [];
    var sel = $('stage');
    if (sel.options.length !== stages.length || stages.some(function (s, i) { return sel.options[i].value !== s; })) {
      sel.innerHTML = stages.map(function (s) { return '<option>' + esc(s) + '</option>'; }).join('');
      st.stage = stages.indexOf(st.stage) >= 0 ? st.stage : stages[0] || null;
      if (st.stage) { sel.value = st.stage; }
    }
  }

  function renderNets(p) {
    $('nets-count').textContent = p.total + (st.run ? ' in ' + st.run : '');
    var pages = Math.max(1, Math.ceil(p.total / p.limit));
    $('page-of').textContent = 'page ' + (Math.floor(p.offset / p.limit) + 1) + ' of ' + pages;
    rows($('nets').tBodies[0], p.rows.map(function (n) {
      var live = n.state === 'running' || n.state === 'queued';
      return '<tr data-net="' + esc(n.net_id) + '" data-state="' + esc(n.state) + '"><td><a href="#" data-curve="' + esc(n.net_id) + '">' + esc(n.net_id) +
        '</a></td><td>' + esc(n.stage) + '</td><td class="state">' + esc(n.state) + '</td><td class="num">' + n.epoch + '</td><td class="num">' +
        num(n.best_test_error) + '</td><td class="num">' + num(n.test_error) + '</td><td>' + esc(n.worker || '—') + '</td><td class="num">' +
        n.moves + '</td><td>' + ago(n.updated) + '</td><td>' + (live ? '<button data-kill="' + esc(n.net_id) + '">kill</button>' :
        '<button data-restart="' + esc(n.net_id) + '">restart</button>') + '</td></tr>'; }));
    document.querySelectorAll('#nets button').forEach(function (b) { b.disabled = !token; if (!token) { b.title = 'needs the dashboard token (its address as printed)'; } });
  }

  function loadNets() {
    var q = '/api/nets?offset=' + st.offset + '&limit=' + st.limit + '&sort=' + st.sort + '&desc=' + (st.desc ? 1 : 0) +
      '&q=' + encodeURIComponent($('filter').value) + '&state=' + encodeURIComponent($('state-filter').value) +
      (st.run ? '&run=' + encodeURIComponent(st.run) : '');
    var t0 = performance.now();
    return getJSON(q).then(function (p) {
      window.__angelTimes.nets_fetch = performance.now() - t0;
      renderNets(p);
    });
  }

  function loadSurface() {
    if (!st.run || !st.stage || !window.Plotly) { return Promise.resolve(); }
    var t0 = performance.now();
    return getJSON('/api/surface?run=' + encodeURIComponent(st.run) + '&stage=' + encodeURIComponent(st.stage)).then(function (s) {
      window.__angelTimes.surface_fetch = performance.now() - t0;
      return Plotly.react('surface', [{type: 'heatmap', x: s.epochs, y: s.hidden.map(String), z: s.z, colorscale: 'Viridis',
        colorbar: {title: {text: 'test error'}}}], {margin: {t: 20, r: 10, b: 40, l: 50}, xaxis: {title: {text: 'epoch'}},
        yaxis: {title: {text: 'hidden units'}, type: 'category'}}, {displaylogo: false, responsive: true}).then(function () {
        $('surface').setAttribute('data-nets', s.nets);
      });
    });
  }

  function loadCurve() {
    if (!st.net || !st.run || !window.Plotly) { return Promise.resolve(); }
    $('curve-net').textContent = st.net;
    return getJSON('/api/curve?run=' + encodeURIComponent(st.run) + '&net=' + encodeURIComponent(st.net)).then(function (c) {
      Plotly.react('curve', [{x: c.epochs, y: c.test_error, mode: 'lines', name: 'test error'}],
        {margin: {t: 20, r: 10, b: 40, l: 60}, xaxis: {title: {text: 'epoch'}}, yaxis: {title: {text: 'test error'}}},
        {displaylogo: false, responsive: true});
    });
  }

  function timed(name, promise) {
    var t = performance.now();
    return promise.then(function (x) { window.__angelTimes[name] = performance.now() - t; return x; });
  }
  window.__angelTimes = {};
  function refresh(force) {
    var t0 = performance.now(), b = document.body;
    return timed('status', getJSON('/api/status')).then(function (o) {
      var t = performance.now();
      renderOverview(o);
      window.__angelTimes.overview = performance.now() - t;
      var work = [];
      if (force || st.netsVersion !== st.seenNets) {
        st.seenNets = st.netsVersion; work.push(timed('nets', loadNets()), timed('surface', loadSurface()), timed('curve', loadCurve()));
      }
      return Promise.all(work).then(function () { return work.length; });
    }).then(function (parts) {
      // how long this update took, fetched and drawn (what the dashboard's benchmark reads)
      if (parts) { b.setAttribute('data-refresh-ms', (performance.now() - t0).toFixed(1)); b.setAttribute('data-refreshes', String(Number(b.dataset.refreshes || 0) + 1)); }
      if (b.dataset.ready !== '1') { b.setAttribute('data-first-ms', performance.now().toFixed(1)); }
      b.setAttribute('data-ready', '1'); b.setAttribute('data-updated', String(Date.now()));
    });
  }

  var es = new EventSource('/api/events');
  es.addEventListener('update', function (e) { var d = JSON.parse(e.data); st.netsVersion = d.nets_version; refresh(false); });

  document.addEventListener('click', function (e) {
    var t = e.target;
    if (t.dataset.pick) { e.preventDefault(); st.run = t.dataset.pick; st.offset = 0; st.stage = null; refresh(true); }
    else if (t.id === 'all-workers') { e.preventDefault(); st.allWorkers = true; refresh(false); }
    else if (t.dataset.curve) { e.preventDefault(); st.net = t.dataset.curve; loadCurve(); }
    else if (t.dataset.sort) { st.desc = st.sort === t.dataset.sort ? !st.desc : true; st.sort = t.dataset.sort; st.offset = 0; loadNets(); }
    else if (t.dataset.kill || t.dataset.restart) {
      var action = t.dataset.kill ? 'kill' : 'restart', net = t.dataset.kill || t.dataset.restart;
      post(action, {net: net, run: st.run}).then(function (r) {
        notice((r.ok ? action + ' ' + net + ': ' : action + ' refused: ') + (r.message || ''), !r.ok); refresh(true); });
    }
  });
  $('prev').onclick = function () { st.offset = Math.max(0, st.offset - st.limit); loadNets(); };
  $('next').onclick = function () { st.offset += st.limit; loadNets(); };
  $('filter').oninput = function () { st.offset = 0; loadNets(); };
  $('state-filter').onchange = function () { st.offset = 0; loadNets(); };
  $('stage').onchange = function () { st.stage = $('stage').value; loadSurface(); };
  $('submit').onclick = function () {
    $('submit-errors').innerHTML = ''; $('submit-result').textContent = 'checking...';
    post('submit', {descriptor: $('descriptor').value, filename: $('filename').value}).then(function (r) {
      if (r.ok) { $('submit-result').textContent = 'submitted: run ' + r.run_id; st.run = r.run_id; st.offset = 0; refresh(true); return; }
      $('submit-result').textContent = r.message || 'not submitted';
      $('submit-errors').innerHTML = (r.errors || []).map(function (p) {
        return '<li>' + (p.line ? 'line ' + p.line + ': ' : '') + (p.field ? '<code>' + esc(p.field) + '</code>: ' : '') + esc(p.message) + '</li>'; }).join('');
    });
  };
  if (!token) { notice('read-only: open the address the dashboard printed (with its token) to kill, restart and submit', false); }
  refresh(true);
  // plotly.js (4.8 MB) after the tables: the page shows its data first, then draws its plots
  var plotly = document.createElement('script');
  plotly.src = '/assets/plotly.js';
  plotly.onload = function () { loadSurface(); loadCurve(); document.body.setAttribute('data-plots', '1'); };
  document.body.appendChild(plotly);
})();
</script>
</body></html>
"""
