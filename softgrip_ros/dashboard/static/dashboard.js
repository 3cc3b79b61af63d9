// softgrip dashboard: live plots from the server's frame stream, and the rig's controls.
// Our own small code on purpose: a canvas line plotter is a page of code, and the page must
// work on a rig computer with no internet (nothing here is fetched from anywhere else).
'use strict';

(() => {
  const SHOWN = 20;            // s of history drawn
  const STALE_DIAGNOSTIC = 3;  // s without a status: shown as STALE
  // ms between redraws: 10 a second reads as live, and a machine without a GPU (a rig
  // computer, often) draws six plots at the full 25 frames a second for half a core.
  const DRAW_INTERVAL = 100;
  const ROWS = ['fx', 'fy', 'fz', 'mx', 'my', 'mz'];
  const COLUMNS = ['dx', 'dy', 'dz', 'θx', 'θy', 'θz'];

  // What tests and curious users can read: window.softgrip.frames grows as frames arrive.
  const dash = window.softgrip = { frames: 0, lastSeq: 0, serverTime: 0, state: null, steps: [] };
  let keys = [];
  let times = [];
  let columns = [];
  let plots = [];
  let keep = 30;
  let dirty = false;
  let lastArrival = 0;
  let lastDraw = -Infinity;

  const $ = (id) => document.getElementById(id);

  function element(tag, attributes, text) {
    const node = document.createElement(tag);
    Object.entries(attributes || {}).forEach(([k, v]) => node.setAttribute(k, v));
    if (text !== undefined) node.textContent = text;
    return node;
  }

  function format(value) {
    if (value === null || value === undefined) return '–';
    const size = Math.abs(value);
    if (size !== 0 && (size >= 1e4 || size < 1e-3)) return value.toExponential(2);
    return value.toFixed(size >= 100 ? 1 : size >= 10 ? 2 : 3);
  }

  // Tick step of about `count` ticks over `span`: 1, 2 or 5 times a power of ten.
  function niceStep(span, count) {
    const raw = span / count;
    const power = Math.pow(10, Math.floor(Math.log10(raw)));
    const unit = raw / power;
    return (unit < 1.5 ? 1 : unit < 3.5 ? 2 : unit < 7.5 ? 5 : 10) * power;
  }

  class Plot {
    constructor(chart) {
      this.chart = chart;
      this.indices = chart.series.map((s) => keys.indexOf(s.key));
      this.card = element('div', { class: 'card chart', 'data-chart': chart.id, 'data-points': '0' });
      this.card.appendChild(element('h2', {}, `${chart.title} (${chart.unit})`));
      this.canvas = element('canvas');
      this.card.appendChild(this.canvas);
      const legend = element('div', { class: 'legend' });
      this.values = chart.series.map((s) => {
        const entry = element('span');
        const swatch = element('i', { class: s.dashed ? 'dashed' : '' });
        swatch.style.background = s.color;
        swatch.style.borderColor = s.color;
        entry.append(swatch, `${s.label} `);
        const value = element('b', {}, '–');
        entry.appendChild(value);
        legend.appendChild(entry);
        return value;
      });
      this.card.appendChild(legend);
      this.points = 0;
      $('charts').appendChild(this.card);
    }

    counted(frame) {
      this.indices.forEach((k) => { if (frame[2 + k] !== null) this.points += 1; });
    }

    draw(now) {
      const canvas = this.canvas;
      const ratio = window.devicePixelRatio || 1;
      const width = canvas.clientWidth;
      const height = canvas.clientHeight;
      if (canvas.width !== Math.round(width * ratio)) canvas.width = Math.round(width * ratio);
      if (canvas.height !== Math.round(height * ratio)) canvas.height = Math.round(height * ratio);
      const g = canvas.getContext('2d');
      g.setTransform(ratio, 0, 0, ratio, 0, 0);
      g.clearRect(0, 0, width, height);
      const left = 52;
      const right = 8;
      const top = 6;
      const bottom = 20;
      const start = now - SHOWN;
      let first = times.findIndex((t) => t >= start);
      if (first < 0) first = times.length;
      let low = Infinity;
      let high = -Infinity;
      this.indices.forEach((k) => {
        for (let i = first; i < times.length; i += 1) {
          const v = columns[k][i];
          if (v !== null) { low = Math.min(low, v); high = Math.max(high, v); }
        }
      });
      if (!Number.isFinite(low)) { low = -1; high = 1; }
      if (high - low < 1e-9) { low -= 0.5; high += 0.5; }
      const pad = 0.08 * (high - low);
      low -= pad;
      high += pad;
      const x = (t) => left + ((t - start) / SHOWN) * (width - left - right);
      const y = (v) => top + ((high - v) / (high - low)) * (height - top - bottom);
      g.font = '11px system-ui, sans-serif';
      g.fillStyle = '#6b7380';
      g.strokeStyle = '#e6e9ed';
      g.lineWidth = 1;
      const step = niceStep(high - low, 4);
      g.textAlign = 'right';
      const firstTick = Math.ceil(low / step);
      for (let n = 0; n < 20 && (firstTick + n) * step <= high; n += 1) {
        const v = (firstTick + n) * step;   // by index: v += step can stall on large values
        g.beginPath();
        g.moveTo(left, y(v));
        g.lineTo(width - right, y(v));
        g.stroke();
        g.fillText(format(Math.abs(v) < step / 1e6 ? 0 : v), left - 4, y(v) + 4);
      }
      for (let ago = SHOWN; ago >= 0; ago -= 5) {
        g.textAlign = ago ? 'center' : 'right';   // 'now' ends at the plot's right edge
        g.fillText(ago ? `−${ago} s` : 'now', ago ? x(now - ago) : width - right, height - 5);
      }
      this.chart.series.forEach((series, n) => {
        const k = this.indices[n];
        g.strokeStyle = series.color;
        g.lineWidth = 1.6;
        g.setLineDash(series.dashed ? [5, 4] : []);
        g.beginPath();
        let drawing = false;
        for (let i = first; i < times.length; i += 1) {
          const v = columns[k][i];
          if (v === null) { drawing = false; continue; }
          if (drawing) g.lineTo(x(times[i]), y(v)); else g.moveTo(x(times[i]), y(v));
          drawing = true;
        }
        g.stroke();
        this.values[n].textContent = format(times.length ? columns[k][times.length - 1] : null);
      });
      g.setLineDash([]);
      this.card.setAttribute('data-points', String(this.points));
    }
  }

  function start(init) {
    keys = init.layout.keys;
    dash.lastSeq = 0;   // a restarted dashboard counts from 1 again
    keep = init.layout.window;
    times = [];
    columns = keys.map(() => []);
    $('charts').replaceChildren();
    plots = init.layout.charts.map((chart) => new Plot(chart));
    controllers(init.layout.controllers);
    addFrames(init.frames);
    showState(init.state);
  }

  function addFrames(frames) {
    frames.forEach((frame) => {
      if (frame[0] <= dash.lastSeq) return;   // a reconnect resends what is kept
      dash.lastSeq = frame[0];
      dash.frames += 1;
      times.push(frame[1]);
      keys.forEach((_, k) => columns[k].push(frame[2 + k]));
      plots.forEach((p) => p.counted(frame));
    });
    const latest = times.length ? times[times.length - 1] : 0;
    dash.serverTime = latest;
    let old = 0;
    while (old < times.length && times[old] < latest - keep) old += 1;
    if (old) { times.splice(0, old); columns.forEach((c) => c.splice(0, old)); }
    lastArrival = Date.now();
    dirty = true;
  }

  function redraw(time) {
    if (dirty && time - lastDraw >= DRAW_INTERVAL) {
      dirty = false;
      lastDraw = time;
      plots.forEach((p) => p.draw(dash.serverTime));
    }
    const live = Date.now() - lastArrival < 2000;
    const pill = $('connection');
    if (pill.dataset.live !== String(live) && lastArrival) {
      pill.dataset.live = String(live);
      pill.textContent = live ? 'live' : 'no data';
      pill.className = `pill ${live ? 'live' : 'down'}`;
    }
    window.requestAnimationFrame(redraw);
  }

  // Controls ----------------------------------------------------------------------------------

  async function control(path, body) {
    const message = $('control-message');
    message.className = '';
    message.textContent = '…';
    try {
      const response = await fetch(path, {
        method: 'POST', credentials: 'same-origin', body: JSON.stringify(body),
        headers: { 'Content-Type': 'application/json', 'X-Softgrip-Request': '1' },
      });
      const text = await response.text();
      let result;
      try { result = JSON.parse(text); } catch (e) { result = { ok: false, message: text }; }
      message.textContent = result.message;
      message.className = result.ok ? '' : 'refused';
      return result;
    } catch (error) {
      message.textContent = `no answer from the dashboard: ${error}`;
      message.className = 'refused';
      return { ok: false };
    }
  }

  function controllers(names) {
    const box = $('controllers');
    box.replaceChildren();
    (names || []).forEach((name) => {
      const button = element('button', { 'data-controller': name, class: 'enable' }, name);
      button.addEventListener('click', () => {
        const on = button.dataset.state !== 'running';
        control('/api/enable', { controller: name, enable: on });
      });
      box.appendChild(button);
    });
  }

  $('estop').addEventListener('click', () => control('/api/estop', { engaged: true }));
  $('release').addEventListener('click', () => control('/api/estop', { engaged: false }));
  document.addEventListener('keydown', (event) => {
    if (event.key === 'Escape') control('/api/estop', { engaged: true });
  });

  // State ---------------------------------------------------------------------------------------

  function showState(state) {
    dash.state = state;
    $('trial').textContent = state.trial ? `trial: ${state.trial}` : 'no trial running';
    if (state.trial && dash.steps[dash.steps.length - 1] !== state.trial) {
      dash.steps.push(state.trial);   // every step the page showed, however briefly
      if (dash.steps.length > 500) dash.steps.shift();
    }
    $('protocol').textContent = state.protocol ? `protocol ${state.protocol}` : '';
    // Engaged if this dashboard sent it or any controller reports it (sent by another page,
    // another node, or this dashboard before a restart).
    const reported = Object.values(state.controllers).some((c) => c.estop === true);
    const engaged = state.estop === true || reported;
    const estop = $('estop-state');
    estop.textContent = engaged ? 'E-STOP ENGAGED'
      : state.estop === false ? 'e-stop released' : '';
    estop.className = engaged ? 'engaged' : '';
    document.querySelectorAll('button.enable').forEach((button) => {
      const entry = state.controllers[button.dataset.controller] || {};
      const what = entry.state || 'unknown';
      button.dataset.state = what;
      button.className = `enable ${what === 'running' ? 'on' : ''}`;
      button.textContent = `${button.dataset.controller}: ${what}`
        + (entry.fault ? ` (${entry.fault})` : '')
        + (what === 'running' ? ' · disable' : ' · enable');
    });
    showStiffness(state.stiffness);
    showDiagnostics(state.diagnostics, state.now);
  }

  function showStiffness(matrix) {
    if (!matrix) return;
    const table = $('stiffness');
    const head = element('tr');
    head.appendChild(element('th'));
    COLUMNS.forEach((c) => head.appendChild(element('th', {}, c)));
    const rows = [head];
    const largest = Math.max(...matrix.flat().map(Math.abs), 1e-12);
    matrix.forEach((row, i) => {
      const tr = element('tr');
      tr.appendChild(element('th', {}, ROWS[i]));
      row.forEach((v) => {
        const td = element('td', {}, format(v));
        // Shade by order of magnitude: K_G spans ten decades between its blocks.
        const depth = Math.max(0, 1 + Math.log10(Math.abs(v) / largest + 1e-300) / 10);
        td.style.background = `rgba(31, 119, 180, ${(0.45 * depth).toFixed(3)})`;
        tr.appendChild(td);
      });
      rows.push(tr);
    });
    table.replaceChildren(...rows);
  }

  function showDiagnostics(diagnostics, now) {
    const names = Object.keys(diagnostics || {}).sort();
    if (!names.length) return;
    const head = element('tr');
    ['status', 'level', 'message', 'age'].forEach((c) => head.appendChild(element('th', {}, c)));
    const rows = [head];
    names.forEach((name) => {
      const entry = diagnostics[name];
      const age = Math.max(0, (dash.serverTime || now) - entry.received);
      const level = age > STALE_DIAGNOSTIC ? 'STALE' : entry.level;
      const tr = element('tr', { 'data-name': name, 'data-level': level });
      tr.appendChild(element('td', {}, name));
      const cell = element('td');
      cell.appendChild(element('span', { class: `level level-${level}` }, level));
      tr.appendChild(cell);
      tr.appendChild(element('td', {}, entry.message));
      tr.appendChild(element('td', {}, `${age.toFixed(1)} s`));
      rows.push(tr);
    });
    $('diagnostics').replaceChildren(...rows);
  }

  // The stream --------------------------------------------------------------------------------

  function connect() {
    const source = new EventSource('/api/stream');
    source.addEventListener('init', (event) => start(JSON.parse(event.data)));
    source.addEventListener('frames', (event) => addFrames(JSON.parse(event.data)));
    source.addEventListener('state', (event) => showState(JSON.parse(event.data)));
    source.addEventListener('error', () => {
      const pill = $('connection');
      pill.textContent = 'disconnected: retrying';
      pill.className = 'pill down';
      pill.dataset.live = 'false';
      // The browser retries a dropped stream itself, but gives up for good on a refusal
      // (a dashboard restarted with a new token, too many pages): start again, slowly.
      if (source.readyState === EventSource.CLOSED) window.setTimeout(connect, 3000);
    });
  }
  connect();
  // Diagnostics age between state updates; redraw their table once a second.
  window.setInterval(() => { if (dash.state) showDiagnostics(dash.state.diagnostics, 0); }, 1000);
  window.requestAnimationFrame(redraw);
})();
