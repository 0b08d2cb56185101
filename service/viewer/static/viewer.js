// Cadence skill viewer: draws the page's inline JSON (service/viewer/data.py) as plain SVG; no library, no network.
(function () {
  "use strict";
  var NS = "http://www.w3.org/2000/svg";
  var COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
                "#bcbd22", "#17becf"];
  var data = JSON.parse(document.getElementById("cadence-data").textContent);

  function el(name, attrs, parent) {
    var node = document.createElementNS(NS, name);
    for (var k in attrs) { if (attrs[k] !== undefined && attrs[k] !== null) node.setAttribute(k, attrs[k]); }
    if (parent) parent.appendChild(node);
    return node;
  }

  function finite(v) { return typeof v === "number" && isFinite(v); }

  function extent(arrays, pad) {
    var lo = Infinity, hi = -Infinity;
    arrays.forEach(function (a) { a.forEach(function (v) { if (finite(v)) { if (v < lo) lo = v; if (v > hi) hi = v; } }); });
    if (!isFinite(lo)) { lo = 0; hi = 1; }
    if (hi - lo < 1e-12) { lo -= 0.5; hi += 0.5; }
    var p = (hi - lo) * (pad === undefined ? 0.04 : pad);
    return [lo - p, hi + p];
  }

  function ticks(lo, hi, n) {
    var step = Math.pow(10, Math.floor(Math.log10((hi - lo) / n)));
    [1, 2, 5, 10].some(function (m) { if ((hi - lo) / (step * m) <= n) { step *= m; return true; } return false; });
    var out = [];
    for (var v = Math.ceil(lo / step) * step; v <= hi + 1e-12; v += step) out.push(Math.abs(v) < step * 1e-9 ? 0 : v);
    return out;
  }

  function fmt(v) { return Math.abs(v) >= 1000 || (Math.abs(v) < 0.01 && v !== 0) ? v.toExponential(1) : +v.toPrecision(4) + ""; }

  // A chart: series [{x, y, color, dash, width, label}], bands [{x, lo, hi, color}], vlines [{x, color, dash}],
  // markers [{x, y, color}], shapes(svg, sx, sy); returns the <svg class="plot">.
  function chart(parent, opt) {
    var W = opt.width || 1060, H = opt.height || 260, m = {l: 52, r: 12, t: 14, b: 34};
    var xs = [], ys = [];
    (opt.series || []).forEach(function (s) { xs.push(s.x); ys.push(s.y); });
    (opt.bands || []).forEach(function (b) { xs.push(b.x); ys.push(b.lo); ys.push(b.hi); });
    (opt.extraX || []).forEach(function (a) { xs.push(a); });
    (opt.extraY || []).forEach(function (a) { ys.push(a); });
    var xr = opt.xrange || extent(xs, 0), yr = opt.yrange || extent(ys);
    if (opt.equal) {  // same scale on both axes (a path in the plane)
      var ux = (xr[1] - xr[0]) / (W - m.l - m.r), uy = (yr[1] - yr[0]) / (H - m.t - m.b), u = Math.max(ux, uy);
      var cx = (xr[0] + xr[1]) / 2, cy = (yr[0] + yr[1]) / 2;
      xr = [cx - u * (W - m.l - m.r) / 2, cx + u * (W - m.l - m.r) / 2];
      yr = [cy - u * (H - m.t - m.b) / 2, cy + u * (H - m.t - m.b) / 2];
    }
    var sx = function (v) { return m.l + (v - xr[0]) / (xr[1] - xr[0]) * (W - m.l - m.r); };
    var sy = function (v) { return H - m.b - (v - yr[0]) / (yr[1] - yr[0]) * (H - m.t - m.b); };
    var svg = el("svg", {width: W, height: H, viewBox: "0 0 " + W + " " + H, "class": "plot"}, parent);
    var axis = el("g", {"class": "axis"}, svg);
    ticks(xr[0], xr[1], 8).forEach(function (v) {
      el("line", {x1: sx(v), x2: sx(v), y1: H - m.b, y2: H - m.b + 4}, axis);
      el("text", {x: sx(v), y: H - m.b + 15, "text-anchor": "middle"}, axis).textContent = fmt(v);
    });
    (opt.noYTicks ? [] : ticks(yr[0], yr[1], 5)).forEach(function (v) {
      el("line", {x1: m.l - 4, x2: m.l, y1: sy(v), y2: sy(v)}, axis);
      el("line", {x1: m.l, x2: W - m.r, y1: sy(v), y2: sy(v), stroke: "#f0f0f0"}, axis);
      el("text", {x: m.l - 6, y: sy(v) + 4, "text-anchor": "end"}, axis).textContent = fmt(v);
    });
    el("rect", {x: m.l, y: m.t, width: W - m.l - m.r, height: H - m.t - m.b, fill: "none", stroke: "#bbb"}, svg);
    if (opt.xlabel) el("text", {x: (W + m.l) / 2, y: H - 3, "text-anchor": "middle"}, svg).textContent = opt.xlabel;
    if (opt.ylabel) el("text", {x: 12, y: (H - m.b + m.t) / 2, "text-anchor": "middle",
                                 transform: "rotate(-90 12 " + (H - m.b + m.t) / 2 + ")"}, svg).textContent = opt.ylabel;
    (opt.bands || []).forEach(function (b) {
      var d = "";
      for (var i = 0; i < b.x.length; i++) d += (i ? "L" : "M") + sx(b.x[i]).toFixed(1) + " " + sy(b.hi[i]).toFixed(1);
      for (var j = b.x.length - 1; j >= 0; j--) d += "L" + sx(b.x[j]).toFixed(1) + " " + sy(b.lo[j]).toFixed(1);
      el("path", {d: d + "Z", fill: b.color, "fill-opacity": 0.25, stroke: "none", "class": "band"}, svg);
    });
    (opt.vlines || []).forEach(function (v) {
      el("line", {x1: sx(v.x), x2: sx(v.x), y1: m.t, y2: H - m.b, stroke: v.color || "#888",
                  "stroke-dasharray": v.dash || "4 3", "class": "vline"}, svg);
    });
    if (opt.shapes) opt.shapes(svg, sx, sy);
    (opt.series || []).forEach(function (s) {
      var d = "", pen = false;
      for (var i = 0; i < s.x.length; i++) {
        if (!finite(s.x[i]) || !finite(s.y[i])) { pen = false; continue; }
        d += (pen ? "L" : "M") + sx(s.x[i]).toFixed(1) + " " + sy(s.y[i]).toFixed(1);
        pen = true;
      }
      if (d) el("path", {d: d, fill: "none", stroke: s.color, "stroke-width": s.width || 1.2,
                         "stroke-dasharray": s.dash, "stroke-opacity": s.opacity || 1, "class": "series"}, svg);
    });
    (opt.markers || []).forEach(function (p) {
      el("circle", {cx: sx(p.x), cy: sy(p.y), r: p.r || 3, fill: p.color || "#000", "class": "marker"}, svg);
    });
    var legend = (opt.series || []).filter(function (s) { return s.label; });
    if (legend.length) {
      var g = el("g", {"class": "legend"}, svg);
      legend.forEach(function (s, i) {
        el("line", {x1: W - m.r - 150, x2: W - m.r - 130, y1: m.t + 12 + 14 * i, y2: m.t + 12 + 14 * i,
                    stroke: s.color, "stroke-width": 2, "stroke-dasharray": s.dash}, g);
        el("text", {x: W - m.r - 125, y: m.t + 16 + 14 * i}, g).textContent = s.label;
      });
    }
    svg.setAttribute("data-series", (opt.series || []).length + (opt.bands || []).length);
    return svg;
  }

  function empty(id, text) {
    var box = document.getElementById(id);
    var p = document.createElement("p");
    p.className = "empty";
    p.textContent = text;
    box.appendChild(p);
  }

  function column(rows, k) { return rows.map(function (r) { return r[k]; }); }

  function clear(id) { var n = document.getElementById(id); while (n.firstChild) n.removeChild(n.firstChild); return n; }

  function drawDemos(axis) {
    var physical = clear("demos-physical"), semantic = clear("demos-semantic");
    var series = [], seriesSem = [], marks = [];
    data.demos.forEach(function (d, i) {
      var y = column(d.position, axis), color = COLORS[i % COLORS.length];
      series.push({x: d.t, y: y, color: color, opacity: 0.8});
      seriesSem.push({x: d.semantic, y: y, color: color, opacity: 0.8});
      d.boundaries_s.forEach(function (b) {
        var j = 0;
        while (j < d.t.length - 1 && d.t[j] < b) j++;
        marks.push({x: d.t[j], y: y[j], color: color});
      });
    });
    var name = data.axes[axis];
    chart(physical, {series: series, markers: marks, xlabel: "time (s)", ylabel: name});
    var vl = [];
    for (var k = 1; k < data.skill.n_phases; k++) vl.push({x: k});
    chart(semantic, {series: seriesSem, vlines: vl, xlabel: "semantic time (phase + fraction)", ylabel: name,
                     xrange: [0, data.skill.n_phases]});
  }

  function drawTimeline() {
    var box = document.getElementById("timeline"), durs = data.durations;
    var total = durs.reduce(function (a, d) { return a + (finite(d.mean_s) ? d.mean_s : 0); }, 0);
    var maxStd = durs.reduce(function (a, d) { return Math.max(a, finite(d.std_s) ? d.std_s : 0); }, 0);
    chart(box, {height: 120, noYTicks: true, xrange: [0, total + maxStd * 1.2 + 1e-9], yrange: [0, 1], xlabel: "time (s)",
      shapes: function (svg, sx, sy) {
        var start = 0;
        durs.forEach(function (d, k) {
          var w = finite(d.mean_s) ? d.mean_s : 0, c = COLORS[k % COLORS.length];
          el("rect", {x: sx(start), y: sy(0.8), width: Math.max(1, sx(start + w) - sx(start)), height: sy(0.2) - sy(0.8),
                      fill: c, "fill-opacity": 0.55, stroke: c, "class": "phase-bar"}, svg);
          el("text", {x: (sx(start) + sx(start + w)) / 2, y: sy(0.5) + 4, "text-anchor": "middle"}, svg).textContent =
            "phase " + (k + 1) + ": " + fmt(w) + " s";
          var s = finite(d.std_s) ? d.std_s : 0, end = start + w;
          el("line", {x1: sx(end - s), x2: sx(end + s), y1: sy(0.1), y2: sy(0.1), stroke: c, "stroke-width": 3}, svg);
          start = end;
        });
      }});
    var pm = clear("durations"), series = [];
    durs.forEach(function (d, k) {
      if (d.x_s.length) series.push({x: d.x_s, y: d.pmf, color: COLORS[k % COLORS.length], width: 1.8,
                                     label: "phase " + (k + 1) + " (" + d.family + ")"});
    });
    if (series.length) chart(pm, {series: series, xlabel: "duration (s)", ylabel: "probability", height: 220});
    else empty("durations", "no duration distribution stored with this skill");
  }

  function drawSelection() {
    var s = data.selection;
    if (!s || !s.n_values || !s.n_values.length) { empty("selection", "N was fixed for this skill (no J(N) sweep)"); return; }
    var series = [
      {x: s.n_values, y: s.ae_norm || [], color: COLORS[0], label: "AE~ (normalised)"},
      {x: s.n_values, y: s.bic_norm || [], color: COLORS[1], label: "BIC~ (normalised)"},
      {x: s.n_values, y: s.j || [], color: COLORS[3], width: 2.2, label: "J(N)"}
    ];
    var marks = [];
    var i = s.n_values.indexOf(s.best);
    if (i >= 0 && s.j && finite(s.j[i])) marks.push({x: s.best, y: s.j[i], color: COLORS[3], r: 5});
    chart(document.getElementById("selection"), {series: series, markers: marks, xlabel: "N", height: 220,
                                                  extraX: [[s.n_values[0] - 0.2, s.n_values[s.n_values.length - 1] + 0.2]]});
  }

  function drawEnvelope() {
    var e = data.envelope, box = clear("envelope"), traj = data.trajectory;
    document.getElementById("envelope-note").textContent = Math.round(e.confidence * 100) +
      " % band of the learned distribution on the mean phase durations" + (traj ? "; dashed: the planned trajectory" : "");
    var width = data.axes.length > 1 ? 526 : 1060;
    data.axes.forEach(function (name, a) {
      var series = [{x: e.t, y: column(e.mean, a), color: COLORS[a % COLORS.length], width: 1.6}];
      if (traj) series.push({x: traj.t, y: column(traj.position, a), color: "#d62728", dash: "5 3"});
      chart(box, {width: width, height: 200, series: series, xlabel: "time (s)", ylabel: name,
                  bands: [{x: e.t, lo: column(e.lower, a), hi: column(e.upper, a), color: COLORS[a % COLORS.length]}],
                  vlines: e.phase_starts_s.slice(1).map(function (x) { return {x: x}; })});
    });
  }

  function drawTrajectory() {
    var traj = data.trajectory, note = document.getElementById("trajectory-note");
    if (!traj) { empty("trajectory", "no trajectory planned for this skill yet (POST /v1/skills/{id}/trajectories)"); return; }
    var e = data.envelope, a = 0, b = data.axes.length > 1 ? 1 : 0;
    note.textContent = (traj.feasible ? "feasible" : "INFEASIBLE") + " trajectory " + traj.id + ", " +
      traj.obstacles.length + " obstacle(s), in the " + data.axes[a] + "-" + data.axes[b] +
      " plane (grey: the envelope's mean path)";
    var ex = [], ey = [];
    traj.obstacles.forEach(function (o) {
      var ha = o.type === "box" ? o.half_extents[a] : o.radius, hb = o.type === "box" ? o.half_extents[b] : o.radius;
      ex.push([o.center[a] - ha, o.center[a] + ha]);
      ey.push([o.center[b] - hb, o.center[b] + hb]);
    });
    chart(document.getElementById("trajectory"), {height: 380, equal: true,
      series: [{x: column(e.mean, a), y: column(e.mean, b), color: "#999", width: 1.5},
               {x: column(traj.position, a), y: column(traj.position, b), color: "#d62728", width: 2}],
      extraX: ex, extraY: ey, xlabel: data.axes[a], ylabel: data.axes[b],
      markers: [{x: traj.position[0][a], y: traj.position[0][b], color: "#2ca02c", r: 4},
                {x: traj.position[traj.position.length - 1][a], y: traj.position[traj.position.length - 1][b],
                 color: "#d62728", r: 4}],
      shapes: function (svg, sx, sy) {
        traj.obstacles.forEach(function (o) {
          if (o.type === "box") {
            var h = o.half_extents;
            el("rect", {x: sx(o.center[a] - h[a]), y: sy(o.center[b] + h[b]), width: sx(o.center[a] + h[a]) - sx(o.center[a] - h[a]),
                        height: sy(o.center[b] - h[b]) - sy(o.center[b] + h[b]), fill: "#444", "fill-opacity": 0.3,
                        "class": "obstacle"}, svg);
          } else {
            el("circle", {cx: sx(o.center[a]), cy: sy(o.center[b]), r: Math.abs(sx(o.center[a] + o.radius) - sx(o.center[a])),
                          fill: "#444", "fill-opacity": 0.3, "class": "obstacle"}, svg);
          }
        });
      }});
  }

  function drawSimulation() {
    var sim = data.simulation, note = document.getElementById("simulation-note");
    if (!sim || !sim.t.length) { empty("simulation", "no simulation run for this skill yet (POST /v1/skills/{id}/simulations)"); return; }
    note.textContent = (sim.success ? "success" : "FAILURE") + " on " + sim.robot + ": tracking RMSE " +
      (finite(sim.tracking_rmse) ? fmt(sim.tracking_rmse) : "–") + ", max deviation " +
      (finite(sim.max_deviation) ? fmt(sim.max_deviation) : "–") + ", collisions " + sim.collisions +
      ", goal reached " + sim.goal_reached;
    chart(document.getElementById("simulation"), {height: 220, series: [{x: sim.t, y: sim.tracking_error, color: COLORS[0],
      width: 1.5}], xlabel: "time (s)", ylabel: "|position − reference|", extraY: [[0]]});
  }

  function facts() {
    var s = data.skill;
    document.getElementById("skill-name").textContent = s.name;
    document.title = "Cadence skill " + s.name;
    var w = s.weights ? Object.keys(s.weights).map(function (k) { return k + " " + fmt(s.weights[k]); }).join(", ") : "–";
    document.getElementById("skill-facts").textContent = s.n_phases + " phases, " + s.n_dims + " dimensions, " +
      s.n_demonstrations + " demonstrations at dt = " + fmt(s.dt) + " s, primitive " + s.primitive + "; saliency weights " + w;
    var select = document.getElementById("axis");
    data.axes.forEach(function (name, i) {
      var o = document.createElement("option");
      o.value = i; o.textContent = name; select.appendChild(o);
    });
    select.addEventListener("change", function () { drawDemos(+select.value); });
  }

  var started = performance.now();
  facts();
  drawDemos(0);
  drawTimeline();
  drawSelection();
  drawEnvelope();
  drawTrajectory();
  drawSimulation();
  document.body.setAttribute("data-render-ms", (performance.now() - started).toFixed(1));
  document.body.setAttribute("data-rendered", "true");
})();
