// The fleet's map: what /events says (see uav_ctrl/fleet/web.py and mapfeed.py), drawn with plotly.js.
// Frames: x north, y east in the area; the map puts east across and north up, as the run folder's plots do.
// The page's state is written to #state's data attributes for tests and scripts to read.
"use strict";
(() => {
  const COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
                  "#bcbd22", "#17becf"];  // matplotlib's tab10: the run folder's plots use the same colours
  const LOST = new Set(["guest", "silent", "idle"]);  // control states in which a vehicle flies without its agent
  const RENDER_EVERY_MS = 150;
  const S = {
    connected: false, world: null, frames: [], mobile: new Set(), agents: [], agentLinks: [], end: null,
    live: true,      // the run was not finished when the page connected
    index: -1,       // the frame shown (-1: none yet)
    follow: true,    // show the newest frame as it comes
    playing: false, speed: 10, carry: 0, lastTick: 0,
    dirty: true, renders: 0, lastRender: 0, hellos: 0,
  };
  const $ = (id) => document.getElementById(id);
  const num = (v) => v !== null && v !== undefined && Number.isFinite(Number(v));
  const fmt = (v, digits = 0) => (num(v) ? Number(v).toFixed(digits) : "-");
  const mbit = (v) => (num(v) ? v / 1e6 : null);
  const colour = (sysid) => COLORS[(((sysid || 1) - 1) % COLORS.length + COLORS.length) % COLORS.length];
  const rgba = (hex, a) => {
    const n = parseInt(hex.slice(1), 16);
    return `rgba(${n >> 16},${(n >> 8) & 255},${n & 255},${a})`;
  };
  const last = () => S.frames.length - 1;

  // -- the event stream ------------------------------------------------------------------------------------
  const source = new EventSource("/events");
  const on = (name, fn) => source.addEventListener(name, (e) => { fn(JSON.parse(e.data)); S.dirty = true; });
  source.onopen = () => { S.connected = true; S.dirty = true; };
  source.onerror = () => { S.connected = false; S.dirty = true; };
  on("hello", (d) => {
    S.connected = true;
    S.frames.length = Math.min(S.frames.length, d.frames_held);
    if (S.hellos++ === 0 && !d.live) {  // a finished run: replay it from the release
      S.live = false; S.follow = false; S.playing = true; S.index = 0;
    }
  });
  on("world", (d) => { S.world = d; });
  on("frames", (list) => {
    for (const f of list) S.frames.push(f);
    if (S.follow || S.index < 0) S.index = last();
  });
  on("users", (d) => { S.mobile = new Set(d.mobile); });
  on("agents", (d) => { S.agents = d.agents; S.agentLinks = d.links; });
  on("end", (d) => {
    S.end = d;
    if (S.follow) S.index = last();
    source.close();  // nothing more will come: no reconnecting to a launcher that has stopped
    S.connected = false;
  });

  // -- controls -----------------------------------------------------------------------------------------------
  const slider = $("slider");
  slider.addEventListener("input", () => {
    S.index = Number(slider.value); S.follow = false; S.playing = false; S.dirty = true;
  });
  $("play").addEventListener("click", () => {
    if (S.playing || (S.follow && !S.end)) {
      S.playing = false; S.follow = false;
    } else if (S.index >= last()) {
      if (S.end) { S.index = 0; S.playing = true; } else { S.follow = true; }
    } else {
      S.playing = true;
    }
    S.carry = 0; S.dirty = true;
  });
  $("live").addEventListener("click", () => { S.follow = true; S.playing = false; S.index = last(); S.dirty = true; });
  $("speed").addEventListener("change", (e) => { S.speed = Number(e.target.value); });

  function tick() {
    const now = performance.now();
    if (S.playing && S.frames.length) {
      S.carry += S.speed * (now - (S.lastTick || now)) / 1000;
      const n = Math.floor(S.carry);
      if (n > 0) {
        S.carry -= n;
        S.index = Math.min(last(), S.index + n);
        S.dirty = true;
        if (S.index >= last()) { S.playing = false; S.follow = !S.end; }
      }
    }
    S.lastTick = now;
    if (S.dirty && now - S.lastRender >= RENDER_EVERY_MS) render(now);
  }
  setInterval(tick, 50);
  // Plotly follows the window's size by itself, not its box's (the table beside the series grows with the fleet).
  const resized = new ResizeObserver((entries) => {
    for (const e of entries) if (e.target.classList.contains("js-plotly-plot")) Plotly.Plots.resize(e.target);
  });
  resized.observe($("map"));
  resized.observe($("series"));

  // -- what is shown ------------------------------------------------------------------------------------------
  function shownVehicles(frame) {
    const agents = new Map(S.agents.filter((a) => a.sysid !== null).map((a) => [a.sysid, a]));
    if (frame) return frame.vehicles.map((v) => ({ ...v, agent: agents.get(v.sysid) || null }));
    // Before the release (and without a record): the vehicles as their agents see them.
    return S.agents.filter((a) => num(a.x) && num(a.y) && num(a.h)).map((a) => ({
      sysid: a.sysid ?? a.agent, x: a.x, y: a.y, h: a.h, mode: a.mode || "?", served: null, r: a.r,
      power_w: a.power_w, battery_pct: a.battery_pct, agent: a,
    }));
  }

  function render(now) {
    S.lastRender = now; S.dirty = false; S.renders += 1;
    const frame = S.index >= 0 && S.index < S.frames.length ? S.frames[S.index] : null;
    const vehicles = shownVehicles(frame).filter((v) => num(v.x) && num(v.y));
    const links = frame ? frame.links : S.agentLinks;
    if (S.world) {
      drawMap(frame, vehicles, links);
      drawSeries(frame);
    }
    drawTable(vehicles, links);
    drawHeader(frame, vehicles);
    drawControls();
    writeState(frame, vehicles, links);
  }

  function userSplit(frame) {
    const stat = { x: [], y: [] }, mob = { x: [], y: [] };
    if (!frame) return [stat, mob];
    const xs = frame.users.x, ys = frame.users.y;
    for (let i = 0; i < xs.length; i++) {
      const to = S.mobile.has(i) ? mob : stat;
      to.x.push(ys[i]); to.y.push(xs[i]);
    }
    return [stat, mob];
  }

  function drawMap(frame, vehicles, links) {
    const w = S.world, sx = w.area.size_x_m, sy = w.area.size_y_m;
    const [stat, mob] = userSplit(frame);
    const byId = new Map(vehicles.map((v) => [v.sysid, v]));
    const lx = [], ly = [];
    for (const [a, b] of links) {
      const va = byId.get(a), vb = byId.get(b);
      if (va && vb) { lx.push(va.y, vb.y, null); ly.push(va.x, vb.x, null); }
    }
    if (!lx.length) { lx.push(null); ly.push(null); }  // keeps its legend entry
    const cone = w.antenna.footprint_ratio;
    const traces = [
      { type: "scatter", mode: "markers", name: `static users (${stat.x.length})`, x: stat.x, y: stat.y,
        marker: { size: 4, color: "#2b2f36" }, hoverinfo: "skip" },
      { type: "scatter", mode: "markers", name: `walking users (${mob.x.length})`, x: mob.x, y: mob.y,
        marker: { size: 5, color: "#9aa5b1", symbol: "circle-open", line: { width: 1.2 } }, hoverinfo: "skip" },
      { type: "scatter", mode: "lines", name: `neighbour link (\u2264 ${fmt(w.broadcast_range_m)} m, 3-D)`,
        x: lx, y: ly, line: { color: "#34495e", width: 1.6, dash: "dot" }, hoverinfo: "skip" },
      { type: "scatter", mode: "markers", x: [null], y: [null], hoverinfo: "skip", visible: cone ? true : "legendonly",
        name: cone ? `cell: cone footprint, r = h\u00b7tan ${fmt(w.antenna.cone_half_angle_deg, 1)}\u00b0`
          : "omni antenna: no cone, no cell",
        marker: { size: 15, symbol: "circle", color: "rgba(31,119,180,0.12)", line: { color: "#1f77b4", width: 1.5 } } },
    ];
    const shapes = [{ type: "rect", xref: "x", yref: "y", x0: 0, x1: sy, y0: 0, y1: sx, layer: "below",
                      line: { color: "#8a96a3", width: 1 }, fillcolor: "rgba(0,0,0,0)" }];
    const annotations = [];
    for (const v of vehicles) {
      const c = colour(v.sysid);
      if (num(v.r) && v.r > 0) {
        shapes.push({ type: "circle", xref: "x", yref: "y", layer: "below", x0: v.y - v.r, x1: v.y + v.r,
                      y0: v.x - v.r, y1: v.x + v.r, line: { color: c, width: 1.6 }, fillcolor: rgba(c, 0.13) });
      }
      const lost = v.mode !== "GUIDED" || (v.agent && LOST.has(v.agent.control) && !S.end);
      traces.push({
        type: "scatter", mode: "markers", name: `UAV ${v.sysid}`, showlegend: false, x: [v.y], y: [v.x],
        marker: { size: 15, symbol: "diamond", color: c, line: { color: "#1d2530", width: 1.5 } },
        hovertemplate: `UAV ${v.sysid}<br>x ${fmt(v.x)} m, y ${fmt(v.y)} m, h ${fmt(v.h)} m<br>${v.mode}` +
          `<br>served ${fmt(v.served)}<br>cell r ${fmt(v.r)} m<extra></extra>`,
      });
      annotations.push({
        x: v.y, y: v.x, xref: "x", yref: "y", yshift: 24, showarrow: false, align: "center",
        text: `<b>UAV ${v.sysid}</b> ${fmt(v.h)} m<br>${v.mode}` +
          (num(v.served) ? ` \u00b7 ${v.served} served` : v.agent && v.agent.control ? ` \u00b7 ${v.agent.control}` : ""),
        font: { size: 11, color: lost ? "#c0392b" : "#1d2530" }, bgcolor: "rgba(255,255,255,0.85)",
        bordercolor: c, borderwidth: 1, borderpad: 2,
      });
    }
    const layout = {
      margin: { l: 58, r: 12, t: 12, b: 64 }, paper_bgcolor: "#fff", plot_bgcolor: "#fbfcfd", uirevision: "map",
      xaxis: { title: { text: "east y (m)", standoff: 6 }, range: [0, sy], zeroline: false, constrain: "domain",
               gridcolor: "#e9edf1" },
      yaxis: { title: { text: "north x (m)", standoff: 6 }, range: [0, sx], zeroline: false, scaleanchor: "x",
               scaleratio: 1, constrain: "domain", gridcolor: "#e9edf1" },
      legend: { orientation: "h", x: 0, y: -0.075, yanchor: "top", font: { size: 12 } },
      shapes, annotations, hovermode: "closest",
    };
    Plotly.react("map", traces, layout, { responsive: true, displaylogo: false,
                                          modeBarButtonsToRemove: ["select2d", "lasso2d"] });
  }

  function drawSeries(frame) {
    const ep = S.frames.filter((f) => f.in_episode);
    const step = ep.map((f) => f.step);
    const pct = (v) => (num(v) ? 100 * v : null);
    const traces = [
      { x: step, y: ep.map((f) => mbit(f.ee_bpj)), name: "EE of the step", mode: "lines",
        line: { color: "#9ec3e6", width: 1 } },
      { x: step, y: ep.map((f) => mbit(f.ee_so_far)), name: "EE so far (bits / J)", mode: "lines",
        line: { color: "#1f77b4", width: 2.4 } },
      { x: step, y: ep.map((f) => pct(f.outage)), name: "outage of the step", mode: "lines", yaxis: "y2",
        line: { color: "#f1a9a0", width: 1 } },
      { x: step, y: ep.map((f) => pct(f.outage_so_far)), name: "outage, mean so far", mode: "lines", yaxis: "y2",
        line: { color: "#c0392b", width: 2.4 } },
    ];
    const target = S.world.target_steps;
    const shapes = frame ? [{ type: "line", xref: "x", yref: "paper", x0: frame.step, x1: frame.step, y0: 0, y1: 1,
                              line: { color: "#5c6773", width: 1, dash: "dash" } }] : [];
    const layout = {
      margin: { l: 48, r: 12, t: 22, b: 36 }, paper_bgcolor: "#fff", plot_bgcolor: "#fbfcfd", uirevision: "series",
      xaxis: { anchor: "y2", title: { text: "world step", standoff: 4 }, range: num(target) ? [0, target] : undefined,
               autorange: !num(target), gridcolor: "#e9edf1", zeroline: false },
      yaxis: { domain: [0.56, 1], title: { text: "EE Mbit/J" }, rangemode: "tozero", gridcolor: "#e9edf1" },
      yaxis2: { domain: [0, 0.42], title: { text: "outage %" }, range: [0, 100], gridcolor: "#e9edf1" },
      legend: { orientation: "h", x: 0, y: 1.0, yanchor: "bottom", font: { size: 11 } },
      shapes, hovermode: "x unified",
    };
    Plotly.react("series", traces, layout, { responsive: true, displaylogo: false, displayModeBar: false });
  }

  function drawTable(vehicles, links) {
    const degree = new Map();
    for (const [a, b] of links) { degree.set(a, (degree.get(a) || 0) + 1); degree.set(b, (degree.get(b) || 0) + 1); }
    const rows = vehicles.map((v) => {
      const a = v.agent;
      const control = a && !S.end ? a.control || "-" : "-";
      const battery = num(v.battery_pct) ? v.battery_pct : a && !S.end ? a.battery_pct : null;
      const modeLost = v.mode !== "GUIDED" ? " class=\"lost\"" : "";
      const controlLost = LOST.has(control) ? " class=\"lost\"" : "";
      return `<tr><td><span class="swatch" style="background:${colour(v.sysid)}"></span>${v.sysid}</td>` +
        `<td${modeLost}>${v.mode}</td><td${controlLost}>${control}</td><td>${fmt(v.h)}</td><td>${fmt(v.r)}</td>` +
        `<td>${fmt(v.served)}</td><td>${num(battery) ? `${fmt(battery)}%` : "-"}</td><td>${fmt(v.power_w, 1)}</td>` +
        `<td>${degree.get(v.sysid) || 0}</td></tr>`;
    });
    $("vehicles").tBodies[0].innerHTML = rows.join("");
  }

  function drawHeader(frame, vehicles) {
    const badge = $("badge");
    const kind = !S.live ? "replay" : S.end ? "finished" : S.connected ? "live" : "disconnected";
    badge.textContent = kind === "finished" ? "ended" : kind;
    badge.className = `badge ${kind}`;
    const w = S.world;
    $("run").textContent = w ? w.run : "";
    let text = "waiting for the run folder";
    if (w && frame) {
      const target = num(w.target_steps) ? `/${w.target_steps}` : "";
      const lost = vehicles.filter((v) => v.mode !== "GUIDED").map((v) => v.sysid);
      const episode = num(w.target_steps) ? ` of ${fmt(w.target_steps * w.dt_s)} s` : "";
      text = `step ${frame.step}${target} (${fmt(frame.step * w.dt_s)} s${episode})  \u00b7  EE so far ${fmt(mbit(frame.ee_so_far), 3)}` +
        ` Mbit/J  \u00b7  outage ${num(frame.outage_so_far) ? fmt(100 * frame.outage_so_far, 1) : "-"} %` +
        (frame.in_episode || frame.step === 0 ? "" : "  \u00b7  after the episode") +
        (lost.length ? `  \u00b7  not in GUIDED: UAV ${lost.join(", ")}` : "");
    } else if (w) {
      const n = num(w.uavs) ? w.uavs : S.agents.length;
      const ready = S.agents.filter((a) => a.control === "holding" || a.control === "commanding").length;
      text = `deploying: ${ready} of ${n} vehicles at their start, holding (step 0 is the release)`;
    }
    $("headline").textContent = text;
    const notes = [];
    if (w && w.note) notes.push(w.note);
    if (S.end) {
      const e = S.end;
      notes.push(`run ${e.outcome || "?"}` + (num(e.wall_s) ? ` after ${fmt(e.wall_s)} s` : "") +
        (num(e.steps) ? `: ${e.steps} steps` : "") +
        (num(e.ee_bpj) ? `, EE ${fmt(e.ee_bpj / 1e6, 3)} Mbit/J` : "") +
        (num(e.outage) ? `, outage ${fmt(100 * e.outage, 1)} %` : "") + " (summary.json)" +
        (e.failure ? ` \u2014 ${e.failure.split("\n")[0]}` : "") +
        e.not_commanded.map((c) => `; UAV ${c.sysid} not commanded for ${c.steps} steps`).join(""));
    }
    if (!S.frames.length && S.end) notes.push("no simulator record in this run folder: no users, EE or outage");
    else if (w && !S.frames.length) notes.push("the vehicles as their agents see them; the users, EE and outage " +
                                               "come with the release (step 0)");
    $("note").textContent = notes.join("  \u00b7  ");
  }
  function drawControls() {
    slider.max = String(Math.max(0, last()));
    slider.value = String(Math.max(0, S.index));
    slider.disabled = S.frames.length === 0;
    const frame = S.frames[S.index];
    $("stepLabel").textContent = frame ? `step ${frame.step} of ${S.frames[last()].step}` : "step -";
    const running = S.playing || (S.follow && !S.end && S.live);
    $("play").innerHTML = running ? "&#10074;&#10074;" : "&#9654;";
    const live = $("live");
    live.hidden = !S.live || !!S.end;
    live.classList.toggle("on", S.follow);
  }

  function writeState(frame, vehicles, links) {
    const d = $("state").dataset;
    d.phase = !S.world ? "waiting" : S.end ? "finished" : frame ? "flying" : "deploying";
    d.live = String(S.live);
    d.connected = String(S.connected);
    d.frames = String(S.frames.length);
    d.step = frame ? String(frame.step) : "";
    d.latest = S.frames.length ? String(S.frames[last()].step) : "";
    d.source = frame ? "record" : "agents";
    d.vehicles = String(vehicles.length);
    d.positions = JSON.stringify(vehicles.map((v) => [v.sysid, v.x, v.y, v.h]));
    d.modes = JSON.stringify(vehicles.map((v) => v.mode));
    d.controls = JSON.stringify(vehicles.map((v) => (v.agent ? v.agent.control : null)));
    d.cells = JSON.stringify(vehicles.map((v) => v.r));
    d.links = String(links.length);
    const users = frame ? frame.users.x.length : 0;
    d.mobileUsers = String(frame ? S.mobile.size : 0);
    d.staticUsers = String(users - (frame ? S.mobile.size : 0));
    d.ee = frame && num(frame.ee_so_far) ? String(frame.ee_so_far) : "";
    d.outcome = S.end ? S.end.outcome || "" : "";
    d.playing = String(S.playing);
    d.follow = String(S.follow);
    d.renders = String(S.renders);
  }
})();
