/* sigmaslam offline 3D map viewer: plane polygons and trajectories on a 2D canvas.
 *
 * No dependencies, no network. Reads the scene from the JSON element with id "scene-data":
 *   {"planes": [{"id": str, "polygon": [[x,y,z],...], "normal": [nx,ny,nz]}],
 *    "trajectories": [{"name": str, "color": "#rrggbb", "points": [[x,y,z],...], "dashed": bool,
 *                      "dash": [on, off, ...] (optional: its own pattern, overrides dashed)}],
 *    "up": "z"}
 * Drag to rotate, wheel to zoom, shift-drag or right-drag to pan, double-click to reset.
 * Polygons are depth-sorted (painter's algorithm) under a perspective camera; paths are drawn on top.
 */
(function () {
  "use strict";

  function init(canvas, scene, controls) {
    var ctx = canvas.getContext("2d");
    var planes = scene.planes || [];
    var trajs = scene.trajectories || [];
    var show = { planes: true };
    trajs.forEach(function (t) { show[t.name] = true; });

    // Bounding box of everything, for the initial view.
    var lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    function grow(p) {
      for (var i = 0; i < 3; i++) { if (p[i] < lo[i]) lo[i] = p[i]; if (p[i] > hi[i]) hi[i] = p[i]; }
    }
    planes.forEach(function (pl) { pl.polygon.forEach(grow); });
    trajs.forEach(function (t) { t.points.forEach(grow); });
    if (!isFinite(lo[0])) { lo = [-1, -1, -1]; hi = [1, 1, 1]; }
    var centre0 = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2];
    var radius = Math.max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2], 1e-3) * 0.75;

    var view;
    function reset() {
      view = { yaw: -0.6, pitch: 0.75, dist: 1.9 * radius, centre: centre0.slice() };
    }
    reset();

    function planeColour(pl) {
      var n = pl.normal || [0, 0, 1];
      var up = Math.abs(n[2]);
      // floors/ceilings greyish blue, walls tinted by their horizontal direction
      if (up > 0.8) return [150, 160, 190];
      var h = Math.atan2(n[1], n[0]);
      return [Math.round(140 + 80 * Math.cos(h)), Math.round(150 + 60 * Math.sin(h)), 120];
    }
    planes.forEach(function (pl) { pl._rgb = planeColour(pl); });

    function camera() {
      var cy = Math.cos(view.yaw), sy = Math.sin(view.yaw);
      var cp = Math.cos(view.pitch), sp = Math.sin(view.pitch);
      // camera looks at centre from a point on a sphere; z is up in the world
      var eye = [view.centre[0] + view.dist * cp * cy, view.centre[1] + view.dist * cp * sy,
                 view.centre[2] + view.dist * sp];
      var f = norm(sub(view.centre, eye));
      var r = norm(cross(f, [0, 0, 1]));
      if (!isFinite(r[0])) r = [1, 0, 0];
      var u = cross(r, f);
      return { eye: eye, f: f, r: r, u: u };
    }
    function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
    function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
    function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
    function norm(a) { var l = Math.sqrt(dot(a, a)); return [a[0] / l, a[1] / l, a[2] / l]; }

    function project(cam, p, w, h) {
      var d = sub(p, cam.eye);
      var z = dot(d, cam.f);
      if (z < 1e-3) return null;
      var s = 0.9 * Math.min(w, h) / z;
      return [w / 2 + s * dot(d, cam.r), h / 2 - s * dot(d, cam.u), z];
    }

    function draw() {
      var dpr = window.devicePixelRatio || 1;
      var w = canvas.clientWidth, h = canvas.clientHeight;
      if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
        canvas.width = Math.round(w * dpr); canvas.height = Math.round(h * dpr);
      }
      ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
      ctx.fillStyle = "#fbfbfd";
      ctx.fillRect(0, 0, w, h);
      var cam = camera();
      var items = [];
      if (show.planes) {
        planes.forEach(function (pl) {
          var pts = [], depth = 0, ok = true;
          for (var i = 0; i < pl.polygon.length; i++) {
            var q = project(cam, pl.polygon[i], w, h);
            if (!q) { ok = false; break; }
            pts.push(q); depth += q[2];
          }
          if (ok && pts.length >= 3) items.push({ kind: 0, pts: pts, depth: depth / pts.length, pl: pl });
        });
      }
      items.sort(function (p, q) { return q.depth - p.depth; });
      // paths are drawn over the planes (a path inside a building stays visible)
      trajs.forEach(function (t) {
        if (!show[t.name]) return;
        for (var i = 0; i + 1 < t.points.length; i++) {
          var a = project(cam, t.points[i], w, h), b = project(cam, t.points[i + 1], w, h);
          if (a && b) items.push({ kind: 1, pts: [a, b], t: t });
        }
      });
      items.forEach(function (it) {
        ctx.beginPath();
        ctx.moveTo(it.pts[0][0], it.pts[0][1]);
        for (var i = 1; i < it.pts.length; i++) ctx.lineTo(it.pts[i][0], it.pts[i][1]);
        if (it.kind === 0) {
          ctx.closePath();
          var c = it.pl._rgb;
          ctx.fillStyle = "rgba(" + c[0] + "," + c[1] + "," + c[2] + ",0.55)";
          ctx.fill();
          ctx.strokeStyle = "rgba(60,60,80,0.7)";
          ctx.lineWidth = 0.7;
          ctx.setLineDash([]);
          ctx.stroke();
        } else {
          ctx.strokeStyle = it.t.color || "#d62728";
          ctx.lineWidth = 2.2;
          ctx.setLineDash(it.t.dash || (it.t.dashed ? [5, 4] : []));
          ctx.stroke();
        }
      });
      ctx.setLineDash([]);
      drawAxes(cam, w, h);
    }

    function drawAxes(cam, w, h) {
      var o = [48, h - 48], names = ["x", "y", "z"], cols = ["#c33", "#3a3", "#33c"];
      for (var i = 0; i < 3; i++) {
        var e = [0, 0, 0]; e[i] = 1;
        var x = dot(e, cam.r), y = dot(e, cam.u);
        ctx.beginPath(); ctx.moveTo(o[0], o[1]); ctx.lineTo(o[0] + 30 * x, o[1] - 30 * y);
        ctx.strokeStyle = cols[i]; ctx.lineWidth = 2; ctx.stroke();
        ctx.fillStyle = cols[i]; ctx.font = "12px sans-serif";
        ctx.fillText(names[i], o[0] + 36 * x - 3, o[1] - 36 * y + 4);
      }
    }

    // --- interaction
    var drag = null;
    canvas.addEventListener("contextmenu", function (ev) { ev.preventDefault(); });
    canvas.addEventListener("mousedown", function (ev) {
      drag = { x: ev.clientX, y: ev.clientY, pan: ev.shiftKey || ev.button === 2 };
      ev.preventDefault();
    });
    window.addEventListener("mouseup", function () { drag = null; });
    window.addEventListener("mousemove", function (ev) {
      if (!drag) return;
      var dx = ev.clientX - drag.x, dy = ev.clientY - drag.y;
      drag.x = ev.clientX; drag.y = ev.clientY;
      if (drag.pan) {
        var cam = camera(), s = view.dist / (0.9 * Math.min(canvas.clientWidth, canvas.clientHeight));
        for (var i = 0; i < 3; i++) view.centre[i] += s * (-dx * cam.r[i] + dy * cam.u[i]);
      } else {
        view.yaw -= dx * 0.008;
        view.pitch = Math.max(-1.55, Math.min(1.55, view.pitch + dy * 0.008));
      }
      draw();
    });
    canvas.addEventListener("wheel", function (ev) {
      ev.preventDefault();
      view.dist *= Math.exp(0.0015 * ev.deltaY);
      view.dist = Math.max(radius * 0.05, Math.min(radius * 50, view.dist));
      draw();
    }, { passive: false });
    canvas.addEventListener("dblclick", function () { reset(); draw(); });
    window.addEventListener("resize", draw);

    // --- layer toggles (built with DOM calls: names are never parsed as HTML)
    if (controls) {
      var layers = [{ key: "planes", label: "planes (" + planes.length + ")", color: "#8890b0" }];
      trajs.forEach(function (t) { layers.push({ key: t.name, label: t.name, color: t.color }); });
      layers.forEach(function (l) {
        var lab = document.createElement("label");
        var box = document.createElement("input");
        box.type = "checkbox"; box.checked = true;
        box.addEventListener("change", function () { show[l.key] = box.checked; draw(); });
        var sw = document.createElement("span");
        sw.className = "swatch"; sw.style.background = l.color;
        lab.appendChild(box); lab.appendChild(sw); lab.appendChild(document.createTextNode(l.label));
        controls.appendChild(lab);
      });
    }
    draw();
    return { draw: draw, reset: reset };
  }

  function start() {
    var el = document.getElementById("scene-data");
    var canvas = document.getElementById("map3d");
    if (!el || !canvas) return;
    var scene;
    try { scene = JSON.parse(el.textContent); } catch (e) { return; }
    window.sigmaslamViewer = init(canvas, scene, document.getElementById("map3d-layers"));
  }
  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", start);
  else start();
})();
