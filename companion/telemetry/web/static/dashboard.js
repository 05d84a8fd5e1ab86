// uwb-monitor --web: polls /api/fleet (4 Hz) and draws every vehicle of the fleet bus.
// Map: SVG in world ENU metres (x east to the right, y north up), anchors, estimate with its axis-aligned 3-sigma
// ellipse, recent track, setpoint, active trajectory segment (dashed). Panels: health, estimate, link rates, failsafe state and timeline, events,
// a uPlot chart of the horizontal 3-sigma and the tracking error. When the server is unreachable the page says
// so and keeps retrying; a vehicle that goes away is greyed, one that comes back is live again.
"use strict";
(function () {
  const POLL_MS = 250;
  const SVG = "http://www.w3.org/2000/svg";
  const map = document.getElementById("map");
  const W = 600, PAD = 40;
  let view = null;           // {x0, y0, scale} world -> SVG
  const panels = {};         // vehicle id -> {el, plot}
  const colours = ["#4af", "#f6a", "#6e6", "#fa4", "#c8f", "#4ee"];

  function el(tag, attrs, parent) {
    const e = document.createElementNS(SVG, tag);
    for (const k in attrs) e.setAttribute(k, attrs[k]);
    if (parent) parent.appendChild(e);
    return e;
  }
  function fmt(x, d) { return x === null || x === undefined ? "–" : Number(x).toFixed(d === undefined ? 2 : d); }

  // world extent: anchors and every position seen, 1 m margin, square
  function fitView(doc) {
    const xs = [], ys = [];
    for (const a of doc.anchors) { xs.push(a.position_m[0]); ys.push(a.position_m[1]); }
    for (const v of Object.values(doc.vehicles)) {
      for (const x of v.history.x_m) xs.push(x);
      for (const y of v.history.y_m) ys.push(y);
    }
    if (!xs.length) { xs.push(-3, 3); ys.push(-3, 3); }
    const xmin = Math.min(...xs) - 1, xmax = Math.max(...xs) + 1, ymin = Math.min(...ys) - 1, ymax = Math.max(...ys) + 1;
    const span = Math.max(xmax - xmin, ymax - ymin, 2);
    const nv = {x0: (xmin + xmax) / 2 - span / 2, y0: (ymin + ymax) / 2 - span / 2, scale: (W - 2 * PAD) / span};
    if (!view || Math.abs(nv.scale - view.scale) / view.scale > 0.2 || nv.x0 < view.x0 - 0.5 || nv.y0 < view.y0 - 0.5
        || nv.x0 + span > view.x0 + (W - 2 * PAD) / view.scale + 0.5 || nv.y0 + span > view.y0 + (W - 2 * PAD) / view.scale + 0.5) {
      view = nv;
      drawGrid();
    }
  }
  function sx(x) { return PAD + (x - view.x0) * view.scale; }
  function sy(y) { return W - PAD - (y - view.y0) * view.scale; }

  function drawGrid() {
    const g = document.getElementById("grid");
    g.replaceChildren();
    const span = (W - 2 * PAD) / view.scale;
    const step = span > 20 ? 5 : span > 8 ? 2 : 1;
    for (let x = Math.ceil(view.x0 / step) * step; x <= view.x0 + span; x += step) {
      el("line", {x1: sx(x), x2: sx(x), y1: PAD, y2: W - PAD, stroke: x === 0 ? "#555" : "#2a2a2a"}, g);
      el("text", {x: sx(x), y: W - PAD + 14, fill: "#777", "font-size": 10, "text-anchor": "middle"}, g).textContent = x + " m";
    }
    for (let y = Math.ceil(view.y0 / step) * step; y <= view.y0 + span; y += step) {
      el("line", {y1: sy(y), y2: sy(y), x1: PAD, x2: W - PAD, stroke: y === 0 ? "#555" : "#2a2a2a"}, g);
      el("text", {x: PAD - 4, y: sy(y) + 3, fill: "#777", "font-size": 10, "text-anchor": "end"}, g).textContent = y;
    }
  }

  function drawAnchors(anchors) {
    const g = document.getElementById("anchors");
    g.replaceChildren();
    for (const a of anchors) {
      const x = sx(a.position_m[0]), y = sy(a.position_m[1]);
      el("rect", {x: x - 5, y: y - 5, width: 10, height: 10, fill: "#f80", class: "anchor", "data-id": a.id}, g);
      el("text", {x: x + 8, y: y - 6, fill: "#f80", "font-size": 11}, g).textContent = "A" + a.id;
    }
  }

  function drawVehicles(doc) {
    const gv = document.getElementById("vehicles"), gt = document.getElementById("tracks");
    gv.replaceChildren(); gt.replaceChildren();
    Object.entries(doc.vehicles).forEach(([id, v], i) => {
      const c = colours[i % colours.length];
      const h = v.history;
      if (h.x_m.length > 1) {
        const pts = h.x_m.map((x, k) => sx(x) + "," + sy(h.y_m[k])).join(" ");
        el("polyline", {points: pts, fill: "none", stroke: c, "stroke-opacity": 0.5, "stroke-width": 1}, gt);
      }
      if (v.trajectory) {
        const pts = v.trajectory.points_m.filter(p => p[0] !== null && p[1] !== null).map(p => sx(p[0]) + "," + sy(p[1]));
        el("polyline", {points: pts.join(" "), fill: "none", stroke: c, "stroke-dasharray": "4 3", "stroke-width": 1.5,
                        class: "trajectory", "data-vehicle": id, "data-kind": v.trajectory.kind}, gt);
      }
      if (v.setpoint_m && v.setpoint_m[0] !== null) {
        const x = sx(v.setpoint_m[0]), y = sy(v.setpoint_m[1]);
        el("path", {d: `M${x - 5},${y - 5}L${x + 5},${y + 5}M${x - 5},${y + 5}L${x + 5},${y - 5}`, stroke: c,
                    class: "setpoint"}, gv);
      }
      const s = v.state;
      if (!s || s.position_m[0] === null) return;
      const x = s.position_m[0], y = s.position_m[1];
      const sd = s.pos_std_m;
      if (sd[0] !== null && sd[1] !== null) {
        el("ellipse", {cx: sx(x), cy: sy(y), rx: Math.max(3 * sd[0] * view.scale, 1), ry: Math.max(3 * sd[1] * view.scale, 1),
                       fill: c, "fill-opacity": 0.15, stroke: c, class: "sigma3", "data-vehicle": id}, gv);
      }
      const m = el("circle", {cx: sx(x), cy: sy(y), r: 6, fill: v.alive === false ? "#666" : c, class: "marker",
                              id: "marker-" + id, "data-vehicle": id, "data-x-m": x, "data-y-m": y, "data-t-us": s.t_us}, gv);
      el("title", {}, m).textContent = `vehicle ${id}: (${fmt(x)}, ${fmt(y)}, ${fmt(s.position_m[2])}) m`;
      el("text", {x: sx(x) + 9, y: sy(y) + 4, fill: c, "font-size": 12}, gv).textContent = id;
    });
  }

  function panel(id) {
    if (panels[id]) return panels[id];
    const t = document.getElementById("panel-template").content.firstElementChild.cloneNode(true);
    t.id = "vehicle-" + id;
    t.dataset.vehicle = id;
    t.querySelector(".vid").textContent = "vehicle " + id;
    document.getElementById("panels").appendChild(t);
    const plotDiv = t.querySelector(".plot");
    const plot = new uPlot({width: 520, height: 180, scales: {x: {time: false}},
                            axes: [{label: "vehicle time (s)"}, {label: "m"}],
                            series: [{label: "t (s)"}, {label: "3σ horizontal", stroke: "#06c"},
                                     {label: "tracking error", stroke: "#c30"}]},
                           [[], [], []], plotDiv);
    panels[id] = {el: t, plot: plot};
    return panels[id];
  }

  function updatePanel(id, v) {
    const p = panel(id), e = p.el;
    e.classList.toggle("gone", v.alive === false);
    e.querySelector(".presence").textContent = v.alive === false ? "(gone)" : v.alive ? "(alive)" : "";
    e.dataset.alive = String(v.alive);
    const h = e.querySelector(".health");
    h.textContent = v.health.status;
    h.dataset.status = v.health.status;
    e.querySelector(".hflags").textContent = v.health.flags.length ? v.health.flags.join(" ") : "";
    const s = v.state;
    e.querySelector(".est").textContent = s ? `(${s.position_m.map(x => fmt(x)).join(", ")}) m  ${s.phase} ${s.mode}, ` +
        `${s.anchors_active} anchors` + (s.flags.length ? "  " + s.flags.join(" ") : "") : "–";
    e.querySelector(".sigma").textContent = s ? s.pos_std_m.map(x => fmt(x === null ? null : 1000 * x, 0)).join(" / ") + " mm" : "–";
    const vh = v.vehicle;
    e.querySelector(".veh").textContent = vh ? `${vh.armed ? "armed" : "disarmed"} ${vh.mode} ${vh.landed} link ${vh.link}` : "–";
    const fs = v.failsafe;
    const fsEl = e.querySelector(".fs");
    fsEl.textContent = fs ? `${fs.mode} (${fs.controller})` + (fs.reason !== "NONE" ? ": " + fs.reason : "") : "–";
    fsEl.dataset.mode = fs ? fs.mode : "";
    e.querySelector(".rates").textContent = Object.entries(v.rates_hz).map(([k, r]) => `${k} ${r} Hz`).join(", ") +
        ["log/event", "traj/active"].filter(k => v.counts[k]).map(k => `, ${k} ×${v.counts[k]}`).join("") +
        (Object.keys(v.lost).length ? "  lost: " + Object.entries(v.lost).map(([k, n]) => `${k} ${n}`).join(", ") : "");
    const tl = e.querySelector(".timeline");
    tl.replaceChildren();
    if (!v.timeline.length) {
      const li = document.createElement("li"); li.className = "empty"; li.textContent = "normal (no transition)"; tl.appendChild(li);
    }
    for (const x of v.timeline) {
      const li = document.createElement("li");
      li.className = "transition";
      li.dataset.mode = x.mode;
      li.textContent = `t ${fmt(x.t_us / 1e6, 2)} s  ${x.from || "–"} → ${x.mode}: ${x.reason} (${x.controller})`;
      tl.appendChild(li);
    }
    const ev = e.querySelector(".events");
    ev.replaceChildren();
    for (const x of v.events.slice().reverse()) {
      const li = document.createElement("li");
      li.textContent = `t ${fmt(x.t_us / 1e6, 1)} s  ${x.severity} ${x.source}: ${x.text}`;
      ev.appendChild(li);
    }
    p.plot.setData([v.history.t_s, v.history.sigma3_m, v.history.track_err_m]);
  }

  function render(doc) {
    document.getElementById("title").textContent = doc.title || "uwb-monitor";
    fitView(doc);
    drawAnchors(doc.anchors);
    drawVehicles(doc);
    const ids = Object.keys(doc.vehicles);
    document.getElementById("count").textContent = ids.length + " vehicle(s)";
    for (const id of ids) updatePanel(id, doc.vehicles[id]);
  }

  async function poll() {
    const conn = document.getElementById("conn");
    try {
      const r = await fetch("/api/fleet", {cache: "no-store"});
      if (!r.ok) throw new Error("HTTP " + r.status);
      render(await r.json());
      conn.textContent = "live"; conn.dataset.state = "ok";
    } catch (err) {
      conn.textContent = "server unreachable, retrying (" + err.message + ")"; conn.dataset.state = "lost";
    }
    setTimeout(poll, POLL_MS);
  }
  poll();
})();
