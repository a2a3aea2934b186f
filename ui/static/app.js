// smallsize web view: draws the frames the server streams and sends the operator's actions.
// Plain ES module, no build step, nothing fetched from outside the stack.
//
// Field frame: SSL-Vision's (metres, +x right, +y up on screen). The canvas shows the area
// inside the boundary walls, fitted to the canvas and centred.

const $ = (id) => document.getElementById(id);

const COLOR = {
  blue: '#2f7bff', yellow: '#ffd31a', ball: '#ff7a00', carpet: '#26733a', outside: '#161b20',
  wall: '#0b0e11', line: '#f4f4f4', plan: '#ff4fd8', trail: 'rgba(255, 255, 255, 0.38)',
  select: '#ffffff', idBlue: '#ffffff', idYellow: '#111111', outline: '#0b0e11',
};
const WHEEL_COLORS = ['#ff6b6b', '#5fd38d', '#4db8ff', '#ffb84d'];
const BODY_COLORS = ['#ff6b6b', '#5fd38d', '#4db8ff'];
const TRAIL_NS = 1e9;               // trail length, stack time
const PLOT_S = 5;                   // plot window
const STALE_MS = 1000;              // no new state for this long: the link shows it
const SILENT_MS = 1500;             // no frame at all for this long: the stream is gone
const AGES_KEPT = 2000;
const HISTORY_KEPT = 240;
const DRAG_PX = 10;

const S = {
  hello: null, frame: null, ws: null, connected: false, lastRxMs: 0, needDraw: false,
  W: 0, H: 0, dpr: 1, scale: 1, cx: 0, cy: 0, base: null,
  trails: new Map(), plot: [], selected: null, placing: null,
  req: 0, replies: new Map(), sentTypes: new Map(), messages: [],
  drawn: null, history: [], ages: [], drawMs: [], framesReceived: 0, framesDrawn: 0, lastT: null,
  seeking: false, backoffMs: 250, lastPanelMs: 0,
};

// --- the link -------------------------------------------------------------------------

function connect() {
  const token = new URLSearchParams(location.search).get('token');
  const scheme = location.protocol === 'https:' ? 'wss' : 'ws';
  const url = `${scheme}://${location.host}/ws${token ? '?token=' + encodeURIComponent(token) : ''}`;
  const ws = new WebSocket(url);
  S.ws = ws;
  ws.onopen = () => { S.connected = true; S.backoffMs = 250; };
  ws.onmessage = (ev) => {
    S.lastRxMs = performance.now();
    const m = JSON.parse(ev.data);
    if (m.type === 'frame') { S.frameBytes = ev.data.length; onFrame(m); }
    else if (m.type === 'hello') onHello(m);
    else if (m.type === 'reply') onReply(m);
  };
  ws.onclose = () => {
    S.connected = false;
    S.ws = null;
    setTimeout(connect, S.backoffMs);
    S.backoffMs = Math.min(2000, S.backoffMs * 2);
  };
}

function send(action) {
  if (!S.ws || S.ws.readyState !== WebSocket.OPEN) {
    say(`not connected: ${action.type} not sent`, 'rejected');
    return 0;
  }
  const req = ++S.req;
  S.sentTypes.set(req, action);
  S.ws.send(JSON.stringify({ ...action, req }));
  return req;
}

function sendRaw(text) {
  S.ws.send(text);
}

function onReply(m) {
  S.replies.set(m.req, m);
  const action = S.sentTypes.get(m.req);
  S.sentTypes.delete(m.req);
  if (!m.ok) say(`rejected ${m.action}: ${m.reason}`, 'rejected');
  else if (action) say(describe(action), 'done');
}

function describe(a) {
  switch (a.type) {
    case 'goal': return `${S.hello.team} ${a.robot_id} → (${a.x_m.toFixed(2)}, ${a.y_m.toFixed(2)}) m, `
      + `${(a.theta_rad * 180 / Math.PI).toFixed(0)}°`;
    case 'operator': return a.stop ? 'team stopped' : 'team resumed';
    case 'referee': return `referee: ${a.command}`;
    case 'sim': return `sim: ${a.op}${a.op === 'speed' ? ' ×' + a.speed : ''}`;
    case 'replay': return `replay: ${a.op}${a.op === 'seek' ? ' to ' + a.position_s.toFixed(1) + ' s' : ''}`;
    default: return a.type;
  }
}

function say(text, cls) {
  if (cls === 'rejected') {               // where the operator is looking, for a few seconds
    const toast = $('toast');
    toast.textContent = text;
    toast.hidden = false;
    clearTimeout(S.toastTimer);
    S.toastTimer = setTimeout(() => { toast.hidden = true; }, 6000);
  }
  S.messages.unshift({ text, cls, at: new Date().toLocaleTimeString() });
  S.messages.length = Math.min(S.messages.length, 30);
  const ul = $('messages');
  ul.replaceChildren(...S.messages.map((m) => {
    const li = document.createElement('li');
    li.className = m.cls;
    li.textContent = `${m.at} ${m.text}`;
    return li;
  }));
}

// --- incoming ---------------------------------------------------------------------------

function onHello(m) {
  S.hello = m;
  const team = $('team');
  team.textContent = m.team;
  team.className = `team ${m.team}`;
  $('referee').hidden = !m.internal_referee;
  resize();
}

function key(r) { return `${r.team}${r.robot_id}`; }

function onFrame(f) {
  S.frame = f;
  S.framesReceived++;
  S.needDraw = true;
  const w = f.world;
  if (!w || f.t_ns === S.lastT) return;
  if (S.lastT !== null && f.t_ns < S.lastT) { S.trails.clear(); S.plot = []; }
  S.lastT = f.t_ns;
  for (const r of w.robots) {
    let trail = S.trails.get(key(r));
    if (!trail) { trail = []; S.trails.set(key(r), trail); }
    trail.push([f.t_ns, r.x_m, r.y_m]);
    while (trail.length && f.t_ns - trail[0][0] > TRAIL_NS) trail.shift();
  }
  for (const [k, trail] of S.trails) {
    if (!trail.length || f.t_ns - trail[trail.length - 1][0] > TRAIL_NS) S.trails.delete(k);
  }
  samplePlot(f);
}

// --- view transform ---------------------------------------------------------------------

function resize() {
  const canvas = $('field');
  S.dpr = window.devicePixelRatio || 1;
  S.W = Math.max(1, Math.round(canvas.clientWidth * S.dpr));
  S.H = Math.max(1, Math.round(canvas.clientHeight * S.dpr));
  canvas.width = S.W;
  canvas.height = S.H;
  if (S.hello) {
    const [ox, oy] = outer();
    S.scale = Math.min(S.W / (2 * ox), S.H / (2 * oy));
    S.cx = S.W / 2;
    S.cy = S.H / 2;
    S.base = drawBase();
  }
  S.needDraw = true;
  for (const id of ['plot-wheels', 'plot-body']) {
    const c = $(id);
    c.width = Math.round(c.clientWidth * S.dpr);
    c.height = Math.round(c.clientHeight * S.dpr);
  }
}

function outer() {
  const g = S.hello.geometry;
  return [g.length_m / 2 + g.boundary_behind_goal_m, g.width_m / 2 + g.boundary_m];
}

const px = (x) => S.cx + x * S.scale;
const py = (y) => S.cy - y * S.scale;
const fx = (p) => (p - S.cx) / S.scale;
const fy = (p) => (S.cy - p) / S.scale;

// --- drawing ----------------------------------------------------------------------------

function drawBase() {
  const base = document.createElement('canvas');
  base.width = S.W;
  base.height = S.H;
  const c = base.getContext('2d');
  const g = S.hello.geometry;
  const [ox, oy] = outer();
  c.fillStyle = COLOR.outside;
  c.fillRect(0, 0, S.W, S.H);
  c.fillStyle = COLOR.carpet;
  c.fillRect(px(-ox), py(oy), 2 * ox * S.scale, 2 * oy * S.scale);
  c.strokeStyle = COLOR.wall;
  c.lineWidth = Math.max(3, 0.05 * S.scale);
  c.strokeRect(px(-ox), py(oy), 2 * ox * S.scale, 2 * oy * S.scale);
  c.strokeStyle = COLOR.line;
  c.lineWidth = Math.max(1.5, g.line_thickness_m * S.scale);
  c.beginPath();
  for (const [x1, y1, x2, y2] of S.hello.lines) {
    c.moveTo(px(x1), py(y1));
    c.lineTo(px(x2), py(y2));
  }
  c.moveTo(px(g.center_circle_radius_m), py(0));
  c.arc(px(0), py(0), g.center_circle_radius_m * S.scale, 0, 2 * Math.PI);
  c.stroke();
  c.fillStyle = COLOR.line;
  c.beginPath();
  c.arc(px(0), py(0), Math.max(2, 0.025 * S.scale), 0, 2 * Math.PI);
  c.fill();
  return base;
}

function drawGoals(c, f) {
  const g = S.hello.geometry;
  const hl = g.length_m / 2;
  const hw = g.goal_width_m / 2;
  const blueRight = !!(f && f.game && f.game.blue_on_positive_half);
  for (const side of [-1, 1]) {
    const blue = (side > 0) === blueRight;
    c.strokeStyle = blue ? COLOR.blue : COLOR.yellow;
    c.lineWidth = Math.max(3, g.goal_wall_thickness_m * S.scale);
    c.beginPath();
    c.moveTo(px(side * hl), py(hw));
    c.lineTo(px(side * (hl + g.goal_depth_m)), py(hw));
    c.lineTo(px(side * (hl + g.goal_depth_m)), py(-hw));
    c.lineTo(px(side * hl), py(-hw));
    c.stroke();
  }
}

function robotOutline(c, x, y, th) {
  const sh = S.hello.shapes;
  const phi = Math.acos(Math.min(1, sh.robot_front_cut_m / sh.robot_radius_m));
  const n = 24;
  c.beginPath();
  for (let k = 0; k <= n; k++) {
    const a = th + phi + (2 * Math.PI - 2 * phi) * k / n;
    const X = px(x + sh.robot_radius_m * Math.cos(a));
    const Y = py(y + sh.robot_radius_m * Math.sin(a));
    if (k === 0) c.moveTo(X, Y); else c.lineTo(X, Y);
  }
  c.closePath();
}

function drawRobot(c, r) {
  const sh = S.hello.shapes;
  robotOutline(c, r.x_m, r.y_m, r.theta_rad);
  c.fillStyle = COLOR[r.team];
  c.fill();
  c.lineWidth = 1.5;
  c.strokeStyle = COLOR.outline;
  c.stroke();
  // the flat front, thick: the heading at a glance
  const phi = Math.acos(Math.min(1, sh.robot_front_cut_m / sh.robot_radius_m));
  const R = sh.robot_radius_m;
  c.beginPath();
  c.moveTo(px(r.x_m + R * Math.cos(r.theta_rad + phi)), py(r.y_m + R * Math.sin(r.theta_rad + phi)));
  c.lineTo(px(r.x_m + R * Math.cos(r.theta_rad - phi)), py(r.y_m + R * Math.sin(r.theta_rad - phi)));
  c.lineWidth = Math.max(2.5, 0.025 * S.scale);
  c.stroke();
  c.fillStyle = r.team === 'blue' ? COLOR.idBlue : COLOR.idYellow;
  c.font = `700 ${Math.max(10, Math.round(R * S.scale * 1.15))}px system-ui, sans-serif`;
  c.textAlign = 'center';
  c.textBaseline = 'middle';
  c.fillText(String(r.robot_id), px(r.x_m), py(r.y_m) + 0.5);
}

function drawTrails(c) {
  c.strokeStyle = COLOR.trail;
  c.lineWidth = 2;
  c.lineJoin = 'round';
  for (const trail of S.trails.values()) {
    if (trail.length < 2) continue;
    c.beginPath();
    c.moveTo(px(trail[0][1]), py(trail[0][2]));
    for (let k = 1; k < trail.length; k++) c.lineTo(px(trail[k][1]), py(trail[k][2]));
    c.stroke();
  }
}

function drawPlans(c, f) {
  c.strokeStyle = COLOR.plan;
  for (const [id, mm] of Object.entries(f.plans)) {      // flat x, y polyline in mm
    if (mm.length < 4) continue;
    c.lineWidth = isSelected(S.hello.team, Number(id)) ? 3 : 1.75;
    c.beginPath();
    c.moveTo(px(mm[0] / 1000), py(mm[1] / 1000));
    for (let k = 2; k < mm.length; k += 2) c.lineTo(px(mm[k] / 1000), py(mm[k + 1] / 1000));
    c.stroke();
  }
}

function drawGoalMarkers(c, f) {
  const R = S.hello.shapes.robot_radius_m * S.scale;
  c.strokeStyle = COLOR.plan;
  c.fillStyle = COLOR.plan;
  c.lineWidth = 1.5;
  for (const goal of Object.values(f.goals)) {
    const t = goal.target;
    if (t.type === 'pose') marker(c, px(t.x_m), py(t.y_m), t.theta_rad, R);
    else if (t.type === 'line') {
      c.beginPath(); c.moveTo(px(t.x0_m), py(t.y0_m)); c.lineTo(px(t.x1_m), py(t.y1_m)); c.stroke();
    } else if (t.type === 'circle') {
      c.beginPath(); c.arc(px(t.cx_m), py(t.cy_m), t.radius_m * S.scale, 0, 2 * Math.PI); c.stroke();
    } else if (t.type === 'waypoints' && t.points_m.length) {
      c.beginPath();
      t.points_m.forEach(([x, y], k) => (k ? c.lineTo(px(x), py(y)) : c.moveTo(px(x), py(y))));
      c.stroke();
    }
  }
}

function marker(c, X, Y, th, R) {
  c.setLineDash([4, 3]);
  c.beginPath();
  c.arc(X, Y, R, 0, 2 * Math.PI);
  c.stroke();
  c.setLineDash([]);
  c.beginPath();
  c.moveTo(X, Y);
  c.lineTo(X + 1.6 * R * Math.cos(th), Y - 1.6 * R * Math.sin(th));
  c.stroke();
}

function drawBall(c, b) {
  c.beginPath();
  c.arc(px(b.x_m), py(b.y_m), Math.max(4, S.hello.shapes.ball_radius_m * S.scale), 0, 2 * Math.PI);
  c.fillStyle = COLOR.ball;
  c.fill();
  c.lineWidth = 1;
  c.strokeStyle = COLOR.outline;
  c.stroke();
}

function banner(c, f) {
  const parts = [];
  if (f.game && (f.game.command === 0 || f.game.command === 1)) parts.push(f.game.command === 0 ? 'HALT' : 'STOP');
  if (f.operator && f.operator.stop) parts.push('TEAM STOPPED');
  if (f.sim && f.sim.paused) parts.push('SIM PAUSED');
  if (!parts.length) return;
  const text = parts.join(' · ');
  c.font = `800 ${Math.round(Math.max(18, 0.28 * S.scale))}px system-ui, sans-serif`;
  c.textAlign = 'center';
  c.textBaseline = 'top';
  c.lineWidth = 4;
  c.strokeStyle = 'rgba(0, 0, 0, 0.7)';
  c.strokeText(text, S.W / 2, 14 * S.dpr);
  c.fillStyle = '#ff5252';
  c.fillText(text, S.W / 2, 14 * S.dpr);
}

function isSelected(team, id) {
  return S.selected && S.selected.team === team && S.selected.robot_id === id;
}

function selectedRobot() {
  const f = S.frame;
  if (!S.selected || !f || !f.world) return null;
  return f.world.robots.find((r) => isSelected(r.team, r.robot_id)) || null;
}

function draw() {
  const f = S.frame;
  const c = $('field').getContext('2d', { alpha: false });   // opaque: no blending
  if (!S.base) return;
  c.drawImage(S.base, 0, 0);
  drawGoals(c, f);
  if (!f) return;
  drawTrails(c);
  drawPlans(c, f);
  drawGoalMarkers(c, f);
  const robots = f.world ? f.world.robots : [];
  for (const r of robots) drawRobot(c, r);
  const sel = selectedRobot();
  if (sel) {
    c.beginPath();
    c.arc(px(sel.x_m), py(sel.y_m), S.hello.shapes.robot_radius_m * S.scale + 5, 0, 2 * Math.PI);
    c.lineWidth = 2;
    c.strokeStyle = COLOR.select;
    c.stroke();
  }
  if (f.world && f.world.ball) drawBall(c, f.world.ball);
  if (S.placing) {
    const p = S.placing;
    const th = Math.hypot(p.X2 - p.X, p.Y2 - p.Y) > DRAG_PX * S.dpr
      ? Math.atan2(-(p.Y2 - p.Y), p.X2 - p.X) : (sel ? sel.theta_rad : 0);
    c.strokeStyle = COLOR.select;
    c.lineWidth = 2;
    marker(c, p.X, p.Y, th, S.hello.shapes.robot_radius_m * S.scale);
  }
  banner(c, f);
  S.drawn = {
    seq: f.seq, t_ns: f.t_ns, source: f.source, rx_wall_ms: f.rx_wall_ms,
    robots: robots.map((r) => ({ team: r.team, robot_id: r.robot_id, x_m: r.x_m, y_m: r.y_m,
                                 theta_rad: r.theta_rad })),
  };
  S.history.push(S.drawn);
  if (S.history.length > HISTORY_KEPT) S.history.shift();
}

// --- plots (the paper's Fig. 5, live) ----------------------------------------------------

function samplePlot(f) {
  const sel = selectedRobot();
  if (!sel || sel.team !== S.hello.team) {
    if (sel) {
      const i = f.world.robots.indexOf(sel);
      pushPlot(f.t_ns, null, null, null, f.body[i]);
    }
    return;
  }
  const id = sel.robot_id;
  const i = f.world.robots.indexOf(sel);
  const cmd = f.commands[id];
  const st = f.status[id];
  pushPlot(f.t_ns, f.wheels[id] || null, st ? st.wheel_speeds_radps : null,
           cmd ? [cmd.vx_mps, cmd.vy_mps, cmd.omega_radps] : null, f.body[i]);
}

function pushPlot(t_ns, wc, wm, bc, bm) {
  S.plot.push({ t: t_ns / 1e9, wc, wm, bc, bm });
  const t0 = t_ns / 1e9 - PLOT_S;
  while (S.plot.length && S.plot[0].t < t0) S.plot.shift();
}

function drawPlot(id, title, series, colors, labels, unit) {
  const canvas = $(id);
  const c = canvas.getContext('2d');
  const W = canvas.width;
  const H = canvas.height;
  const d = S.dpr;
  c.clearRect(0, 0, W, H);
  c.font = `${11 * d}px system-ui, sans-serif`;
  c.fillStyle = '#95a1ac';
  c.textBaseline = 'top';
  c.textAlign = 'left';
  c.fillText(title, 6 * d, 4 * d);
  const pts = S.plot;
  if (pts.length < 2) return;
  let peak = 0.1;
  for (const p of pts) for (const [field] of series) for (const v of p[field] || []) peak = Math.max(peak, Math.abs(v));
  peak *= 1.1;
  const t1 = pts[pts.length - 1].t;
  const X = (t) => W - (t1 - t) / PLOT_S * (W - 8 * d) - 4 * d;
  const top = 18 * d;
  const Y = (v) => top + (H - top - 4 * d) * (0.5 - v / (2 * peak));
  c.strokeStyle = '#39424b';
  c.lineWidth = 1;
  c.beginPath(); c.moveTo(0, Y(0)); c.lineTo(W, Y(0)); c.stroke();
  c.textAlign = 'right';
  c.fillText(`±${peak.toFixed(peak < 10 ? 1 : 0)} ${unit}`, W - 4 * d, 4 * d);
  for (const [field, dashed] of series) {
    c.setLineDash(dashed ? [5 * d, 4 * d] : []);
    for (let k = 0; k < colors.length; k++) {
      c.strokeStyle = colors[k];
      c.lineWidth = 1.5 * d;
      c.beginPath();
      let open = false;
      for (const p of pts) {
        const v = p[field];
        if (!v || v[k] === undefined) { open = false; continue; }
        if (open) c.lineTo(X(p.t), Y(v[k])); else { c.moveTo(X(p.t), Y(v[k])); open = true; }
      }
      c.stroke();
    }
  }
  c.setLineDash([]);
  c.textAlign = 'left';
  c.textBaseline = 'bottom';
  let x = 6 * d;
  labels.forEach((l, k) => { c.fillStyle = colors[k]; c.fillText(l, x, H - 3 * d); x += c.measureText(l).width + 8 * d; });
  c.fillStyle = '#95a1ac';
  c.textAlign = 'right';
  c.fillText('— measured  ┄ commanded', W - 4 * d, H - 3 * d);
}

// --- side panel ---------------------------------------------------------------------------

const REF_NAMES = { 0: 'HALT', 1: 'STOP', 2: 'NORMAL_START', 3: 'FORCE_START' };

function kv(el, rows) {
  el.replaceChildren(...rows.flatMap(([k, v, cls]) => {
    const a = document.createElement('span');
    a.className = 'k';
    a.textContent = k;
    const b = document.createElement('span');
    b.textContent = v;
    if (cls) b.className = cls;
    return [a, b];
  }));
}

const sec = (t_ns) => (t_ns === null || t_ns === undefined ? '–' : `${(t_ns / 1e9).toFixed(3)} s`);

function linkState(nowMs) {
  const f = S.frame;
  if (!S.connected) return ['off', 'OFFLINE'];
  if (nowMs - S.lastRxMs > SILENT_MS) return ['off', 'NO STREAM'];
  if (!f || f.data_age_ms === null) return ['stale', 'NO DATA'];
  if (f.sim && f.sim.paused) return ['live', 'PAUSED'];
  if (f.data_age_ms > STALE_MS) return ['stale', `NO DATA ${(f.data_age_ms / 1000).toFixed(0)} s`];
  return ['live', 'LIVE'];
}

function panel(nowMs) {
  const f = S.frame;
  const [cls, text] = linkState(nowMs);
  const link = $('link');
  link.className = `link ${cls}`;
  link.textContent = text;
  if (!f || !S.hello) return;
  const game = f.game ? `${REF_NAMES[f.game.command] ?? f.game.command} (#${f.game.command_counter})` : 'none (free play)';
  kv($('clock'), [
    ['state', `${sec(f.t_ns)} (${f.source})`],
    ['sim clock', f.sim ? `${sec(f.sim.t_ns)} ${f.sim.paused ? 'paused' : `×${f.sim.speed || 'max'}`}` : '–'],
    ['referee', game, f.game && f.game.command <= 1 ? 'bad' : ''],
  ]);
  const stopped = !!(f.operator && f.operator.stop);
  $('team-state').textContent = stopped ? 'our robots are STOPPED by the operator' : 'our robots run';
  $('team-state').className = stopped ? 'note bad' : 'note';
  $('sim').hidden = !f.sim;
  if (f.sim) {
    $('sim-pause').textContent = f.sim.paused ? 'Resume' : 'Pause';
    $('sim-state').textContent = f.sim.paused ? 'paused' : 'running';
  }
  for (const b of document.querySelectorAll('#referee button')) {
    b.style.outline = f.game && REF_NAMES[f.game.command] === b.dataset.ref ? '3px solid #fff' : '';
  }
  robotPanel(f);
  const t = f.timings;
  const r = t.rates_hz;
  const ages = ageStats();
  kv($('timings'), [
    ['world / truth', `${r.world ?? '–'} / ${r.truth ?? '–'} Hz`],
    ['commands / plans', `${r.command ?? '–'} / ${r.plan ?? '–'} Hz`],
    ['wheels / status', `${r.wheels ?? '–'} / ${r.status ?? '–'} Hz`],
    ['tracker lag', t.tracker_lag_ms === null ? '–' : `${t.tracker_lag_ms.toFixed(1)} ms`],
    ['command lead', t.command_lead_ms === null ? '–' : `${t.command_lead_ms.toFixed(1)} ms`],
    ['frame build', `${t.build_us.toFixed(0)} µs, ${t.clients} page(s)`],
    ['drawn age p95', ages.n ? `${ages.p95.toFixed(1)} ms (${ages.n} frames)` : '–'],
    ['bad payloads', String(t.rejected), t.rejected ? 'bad' : ''],
  ]);
  loopPanel(f.loop);
  replayPanel(f);
}

const ms = (v, digits = 1) => (v === null || v === undefined ? '–' : `${v.toFixed(digits)} ms`);

// the stack's own loop watch (LoopStats): frame-to-packets latency and what each stage costs
function loopPanel(l) {
  const el = $('loopstats');
  el.hidden = !l;
  if (!l) return;
  const rows = [
    ['robots seen', String(l.robots_seen)],
    ['frames to radio', `${l.frames_hz.toFixed(0)} /s${l.speed === null ? '' : `, ×${l.speed.toFixed(2)} real time`}`],
    ['latency p50 / p99', l.latency_p50_ms === null ? '–' : `${ms(l.latency_p50_ms)} / ${ms(l.latency_p99_ms)}`,
      l.latency_p99_ms > 100 ? 'bad' : ''],
    ['compute p50 / p99', l.compute_p50_ms === null ? '–' : `${ms(l.compute_p50_ms, 2)} / ${ms(l.compute_p99_ms, 2)}`],
  ];
  for (const s of l.stages) rows.push([`  ${s.stage}`, `${ms(s.p50_ms, 2)} p50, ${ms(s.p99_ms, 2)} p99`]);
  kv(el, rows);
}

function robotPanel(f) {
  const sel = selectedRobot();
  const hint = $('hint');
  if (!S.selected) {
    $('robot-name').textContent = 'click one on the field';
    kv($('robot-info'), []);
    hint.textContent = f.world && f.world.robots.length ? `click a ${S.hello.team} robot to select it` : '';
    return;
  }
  const ours = S.selected.team === S.hello.team;
  $('robot-name').textContent = `${S.selected.team} ${S.selected.robot_id}${sel ? '' : ' (not seen)'}`;
  hint.textContent = ours
    ? `${S.selected.team} ${S.selected.robot_id}: click the field to send it there, drag to set its heading · Esc: deselect`
    : `${S.selected.team} ${S.selected.robot_id} is not ours: it takes no goals · Esc: deselect`;
  const rows = [];
  if (sel) {
    rows.push(['pose', `${sel.x_m.toFixed(2)}, ${sel.y_m.toFixed(2)} m, ${(sel.theta_rad * 180 / Math.PI).toFixed(0)}°`]);
    rows.push(['speed', `${Math.hypot(sel.vx_mps, sel.vy_mps).toFixed(2)} m/s, ${sel.omega_radps.toFixed(2)} rad/s`]);
  }
  if (ours) {
    const st = f.status[S.selected.robot_id];
    if (st) {
      rows.push(['battery', `${st.battery_v.toFixed(2)} V`]);
      rows.push(['link loss', `${(st.packet_loss * 100).toFixed(1)} %`, st.packet_loss > 0.2 ? 'bad' : '']);
      rows.push(['watchdog', st.watchdog_tripped ? 'TRIPPED' : 'ok', st.watchdog_tripped ? 'bad' : 'ok']);
      rows.push(['halted', st.halted ? 'yes' : 'no', st.halted ? 'bad' : '']);
    } else rows.push(['radio', 'no status']);
    const goal = f.goals[S.selected.robot_id];
    if (goal && goal.target.type === 'pose') {
      rows.push(['goal', `${goal.target.x_m.toFixed(2)}, ${goal.target.y_m.toFixed(2)} m`]);
    } else if (goal) rows.push(['goal', goal.target.type]);
  }
  kv($('robot-info'), rows);
}

function replayPanel(f) {
  const bar = $('replay');
  bar.hidden = !f.replay;
  if (!f.replay) return;
  const r = f.replay;
  const span = Math.max(1e-3, r.duration_s);
  if (!S.seeking) $('replay-seek').value = String(Math.round(r.position_s / span * 1000));
  $('replay-play').textContent = r.paused || r.finished ? '▶' : '⏸';
  $('replay-time').textContent = `${r.position_s.toFixed(3)} s / ${r.duration_s.toFixed(3)} s`;
}

// --- operator input ---------------------------------------------------------------------

function canvasPoint(ev) {
  const rect = $('field').getBoundingClientRect();
  return [(ev.clientX - rect.left) * S.dpr, (ev.clientY - rect.top) * S.dpr];
}

function robotAt(X, Y) {
  const f = S.frame;
  if (!f || !f.world) return null;
  const x = fx(X);
  const y = fy(Y);
  let best = null;
  let bestD = S.hello.shapes.robot_radius_m * 1.15;
  for (const r of f.world.robots) {
    const d = Math.hypot(r.x_m - x, r.y_m - y);
    if (d <= bestD) { best = r; bestD = d; }
  }
  return best;
}

function onDown(ev) {
  if (!S.hello || ev.button !== 0) return;
  const [X, Y] = canvasPoint(ev);
  const hit = robotAt(X, Y);
  if (hit) {
    S.selected = { team: hit.team, robot_id: hit.robot_id };
    S.plot = [];
    S.needDraw = true;
    return;
  }
  if (!S.selected) return;
  if (S.selected.team !== S.hello.team) {
    say(`${S.selected.team} ${S.selected.robot_id} is not ours: no goal sent`, 'rejected');
    return;
  }
  S.placing = { X, Y, X2: X, Y2: Y };
  $('field').setPointerCapture(ev.pointerId);
}

function onMove(ev) {
  if (!S.placing) return;
  const [X, Y] = canvasPoint(ev);
  S.placing.X2 = X;
  S.placing.Y2 = Y;
  S.needDraw = true;
}

function onUp() {
  const p = S.placing;
  if (!p) return;
  S.placing = null;
  S.needDraw = true;
  const sel = selectedRobot();
  const dragged = Math.hypot(p.X2 - p.X, p.Y2 - p.Y) > DRAG_PX * S.dpr;
  const th = dragged ? Math.atan2(-(p.Y2 - p.Y), p.X2 - p.X) : (sel ? sel.theta_rad : 0);
  send({ type: 'goal', robot_id: S.selected.robot_id, x_m: fx(p.X), y_m: fy(p.Y), theta_rad: th });
}

function bind() {
  const canvas = $('field');
  canvas.addEventListener('pointerdown', onDown);
  canvas.addEventListener('pointermove', onMove);
  canvas.addEventListener('pointerup', onUp);
  canvas.addEventListener('contextmenu', (ev) => { ev.preventDefault(); S.selected = null; S.placing = null; });
  window.addEventListener('keydown', (ev) => {
    if (ev.key === 'Escape') { S.selected = null; S.placing = null; S.needDraw = true; }
  });
  $('team-stop').onclick = () => send({ type: 'operator', stop: true });
  $('team-resume').onclick = () => send({ type: 'operator', stop: false });
  for (const b of document.querySelectorAll('#referee button')) {
    b.onclick = () => send({ type: 'referee', command: b.dataset.ref });
  }
  $('sim-pause').onclick = () => send({ type: 'sim', op: S.frame && S.frame.sim && S.frame.sim.paused ? 'resume' : 'pause' });
  $('sim-step').onclick = () => {
    const dt = (S.frame && S.frame.sim && S.frame.sim.dt_ns) || 1e6;
    send({ type: 'sim', op: 'step', steps: Math.max(1, Math.round(1e7 / dt)) });
  };
  $('sim-reset').onclick = () => send({ type: 'sim', op: 'reset' });
  $('sim-speed').onchange = (ev) => send({ type: 'sim', op: 'speed', speed: Number(ev.target.value) });
  $('replay-play').onclick = () => send({ type: 'replay', op: S.frame && S.frame.replay && S.frame.replay.paused ? 'resume' : 'pause' });
  const seek = $('replay-seek');
  seek.addEventListener('input', () => { S.seeking = true; });
  seek.addEventListener('change', () => {
    S.seeking = false;
    const r = S.frame && S.frame.replay;
    if (!r) return;
    send({ type: 'replay', op: 'seek', position_s: Number(seek.value) / 1000 * r.duration_s });
  });
  new ResizeObserver(resize).observe(canvas);
}

// --- the frame loop ---------------------------------------------------------------------

function quantiles(values) {
  const a = values.slice().sort((x, y) => x - y);
  const q = (p) => a[Math.min(a.length - 1, Math.floor(p * a.length))];
  return a.length ? { n: a.length, p50: q(0.5), p95: q(0.95), max: a[a.length - 1] } : { n: 0 };
}

// ages of the state on screen, ms, one per animation frame; and the time draw() took
function ageStats() {
  return { ...quantiles(S.ages), draw_ms: quantiles(S.drawMs) };
}

function loop() {
  requestAnimationFrame(loop);
  const now = performance.now();
  if (S.needDraw && S.hello) {
    S.needDraw = false;
    const t0 = performance.now();
    draw();
    S.drawMs.push(performance.now() - t0);
    if (S.drawMs.length > AGES_KEPT) S.drawMs.shift();
    S.framesDrawn++;
  }
  // the age of the state on screen in this animation frame: now minus its arrival at the server
  if (S.connected && S.drawn && S.drawn.rx_wall_ms !== null) {
    S.ages.push(performance.timeOrigin + performance.now() - S.drawn.rx_wall_ms);
    if (S.ages.length > AGES_KEPT) S.ages.shift();
  }
  if (now - S.lastPanelMs > 100) {
    S.lastPanelMs = now;
    panel(now);
    drawPlot('plot-wheels', 'wheel speeds', [['wm', false], ['wc', true]], WHEEL_COLORS,
             ['ω1', 'ω2', 'ω3', 'ω4'], 'rad/s');
    drawPlot('plot-body', 'body velocity', [['bm', false], ['bc', true]], BODY_COLORS,
             ['vx m/s', 'vy m/s', 'ω rad/s'], '');
  }
}

// What tests and curious operators may read: the state last drawn and how old it was.
window.smallsize = {
  get drawn() { return S.drawn; },
  get history() { return S.history; },
  get hello() { return S.hello; },
  get frame() { return S.frame; },
  get messages() { return S.messages; },
  get connected() { return S.connected; },
  get frameBytes() { return S.frameBytes; },
  counts: () => ({ received: S.framesReceived, drawn: S.framesDrawn }),
  ageStats,
  resetAges: () => { S.ages = []; S.drawMs = []; },
  send,
  sendRaw,
  reply: (req) => S.replies.get(req) || null,
  linkState: () => linkState(performance.now()),
  snapshot: () => ({ png: $('field').toDataURL('image/png'), drawn: S.drawn,
                     width: S.W, height: S.H }),
};

bind();
connect();
requestAnimationFrame(loop);
