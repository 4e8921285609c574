"""The report's player of a squat: a block of the report's HTML, a canvas drawn by inline
JavaScript (:data:`PLAYER_JS`) from a :class:`~exo.report.animation.Scene` embedded as JSON
(no external file: the page works offline), with play/pause, a range slider, ``#t=SECONDS``
in the page's address, and a time cursor over the report's time plots
(:func:`cursor_overlay`); :func:`report_scenes` gives the scenes of an evaluation's unseen
case and recorded squats."""

from __future__ import annotations

import html
import json
from pathlib import Path

import h5py
import numpy as np

from exo.config.names import CONTROLLER_LABELS
from exo.model.chain import JOINTS
from exo.report.animation import (
    CUFF_FRACTION,
    FORCE_COLOUR,
    HUMAN_COLOUR,
    ROBOT_COLOUR,
    TORQUE_COLOURS,
    TORQUE_LABELS,
    Scene,
    chain_lengths,
    scene,
)
from exo.sim.h5io import read_group

DECIMALS = 4
"""Positions (m), forces (N) and torques (N·m) in the report's JSON: rounded to 0.1 mm."""


def scene_data(s: Scene) -> dict:
    """The scene as the player's JSON: numbers rounded to :data:`DECIMALS`."""
    def r(a):
        return np.round(np.asarray(a, float), DECIMALS).tolist()

    out = {"t": r(s.t), "fps": s.fps, "H": s.height, "limits": r(s.limits),
           "human": r(s.human[:, 1:]), "torques": {k: r(v) for k, v in s.torques.items()},
           "torque_limit": round(s.torque_limit, 2), "torque_ticks": s.torque_ticks,
           "joints": list(JOINTS),
           "cuff": CUFF_FRACTION, "title": s.title,
           "colours": {"human": HUMAN_COLOUR, "robot": ROBOT_COLOUR, "force": FORCE_COLOUR,
                       "torques": [TORQUE_COLOURS[TORQUE_LABELS.index(k)] for k in s.torques]}}
    if s.robot is not None:
        out.update(robot=r(s.robot[:, 1:]), force=r(s.force),
                   stretch=np.round(np.degrees(s.stretch), 3).tolist(),
                   arrow_scale=s.arrow_scale, arrow_reference=s.arrow_reference)
    return out


def player_html(s: Scene, group: str) -> str:
    """The report's player of one scene: a canvas, play/pause, a slider, the time; the
    scene embedded as JSON, drawn by :data:`PLAYER_JS` (inline, no external file).  Time
    cursors of the same ``group`` (:func:`cursor_overlay`) follow it; ``#t=SECONDS`` in the
    page's address sets every player's time."""
    gid = html.escape(group, quote=True)
    data = json.dumps({**scene_data(s), "group": group},
                      separators=(",", ":")).replace("</", "<\\/")
    return (f"<div class='exo-player' data-group='{gid}' style='max-width:900px'>"
            f"<canvas class='exo-squat' width='900' height='420' "
            f"style='width:100%;border:1px solid #ccc;background:#fff'></canvas>"
            "<div style='display:flex;gap:8px;align-items:center'>"
            "<button type='button' class='exo-play' style='width:5em'>play</button>"
            f"<input type='range' class='exo-slider' min='0' max='{s.frames - 1}' value='0' "
            "step='1' style='flex:1' aria-label='time'>"
            "<span class='exo-time' style='font-family:monospace;width:7em'></span></div>"
            f"<script type='application/json' class='exo-data'>{data}</script>"
            f"<script>{PLAYER_JS}</script></div>")


def cursor_overlay(axes: list[tuple[float, float, float, float, float, float]]) -> str:
    """``data-axes`` of a time plot's cursor canvas: per panel its box in figure fractions
    (x0, y0, x1, y1, from the bottom left) and its time axis' limits (s)."""
    return json.dumps([[round(float(v), 5) for v in a] for a in axes])


PLAYER_JS = r"""
(function(){
var me = document.currentScript.parentNode;
if (!window.exoSquat) {
  window.exoSquat = {players: [], init: null};
  window.exoSquat.cursors = function(group, t) {
    var cs = document.querySelectorAll("canvas.exo-cursor[data-group='" + group + "']");
    for (var c = 0; c < cs.length; c++) {
      var cv = cs[c], img = cv.previousElementSibling;
      var w = img.clientWidth, h = img.clientHeight;
      if (cv.width !== w || cv.height !== h) { cv.width = w; cv.height = h; }
      var g = cv.getContext("2d"); g.clearRect(0, 0, w, h);
      var axes = JSON.parse(cv.getAttribute("data-axes"));
      g.strokeStyle = "rgba(192,57,43,0.85)"; g.lineWidth = 2;
      for (var a = 0; a < axes.length; a++) {
        var b = axes[a], f = (t - b[4]) / (b[5] - b[4]);
        if (f < 0 || f > 1) continue;
        var x = (b[0] + f * (b[2] - b[0])) * w;
        g.beginPath(); g.moveTo(x, (1 - b[3]) * h); g.lineTo(x, (1 - b[1]) * h); g.stroke();
      }
    }
  };
  window.exoSquat.hashTime = function() {
    var m = /(?:^|[#&])t=([0-9.]+)/.exec(window.location.hash);
    return m ? parseFloat(m[1]) : null;
  };
  window.addEventListener("hashchange", function() {
    var t = window.exoSquat.hashTime();
    if (t !== null) window.exoSquat.players.forEach(function(p) { p.seek(t); });
  });
  document.addEventListener("click", function(ev) {
    var cv = ev.target && ev.target.parentNode &&
             ev.target.parentNode.querySelector && ev.target.parentNode.querySelector("canvas.exo-cursor");
    if (!cv || ev.target.tagName !== "IMG") return;
    var r = ev.target.getBoundingClientRect(), fx = (ev.clientX - r.left) / r.width,
        fy = 1 - (ev.clientY - r.top) / r.height, axes = JSON.parse(cv.getAttribute("data-axes"));
    for (var a = 0; a < axes.length; a++) {
      var b = axes[a];
      if (fx >= b[0] && fx <= b[2] && fy >= b[1] && fy <= b[3]) {
        var t = b[4] + (fx - b[0]) / (b[2] - b[0]) * (b[5] - b[4]);
        window.exoSquat.players.forEach(function(p) {
          if (p.group === cv.getAttribute("data-group")) p.seek(t);
        });
      }
    }
  });
}
var d = JSON.parse(me.querySelector("script.exo-data").textContent);
var cv = me.querySelector("canvas.exo-squat"), g = cv.getContext("2d");
var slider = me.querySelector("input.exo-slider"), btn = me.querySelector("button.exo-play");
var label = me.querySelector("span.exo-time"), group = me.getAttribute("data-group");
var F = d.t.length, k = 0, playing = false, start = 0;
var W = cv.width, HC = cv.height, H = d.H, L = d.limits;
var panel = {x: 10, y: 40, w: 0.55 * W - 10, h: HC - 90};
var s = Math.min(panel.w / (L[1] - L[0]), panel.h / (L[3] - L[2]));
var ox = panel.x + (panel.w - (L[1] - L[0]) * s) / 2;  // the chain centred in its panel
function X(x) { return ox + (x - L[0]) * s; }
function Y(y) { return panel.y + panel.h - (y - L[2]) * s; }
function chain(pts, colour, width, dot) {
  g.strokeStyle = colour; g.fillStyle = colour; g.lineWidth = width; g.lineCap = "round";
  g.lineJoin = "round"; g.beginPath(); g.moveTo(X(0), Y(0));
  for (var i = 0; i < 3; i++) g.lineTo(X(pts[i][0]), Y(pts[i][1]));
  g.stroke();
  var all = [[0, 0]].concat(pts);
  for (var j = 0; j < 4; j++) {
    g.beginPath();
    if (dot === "square") g.rect(X(all[j][0]) - 3, Y(all[j][1]) - 3, 6, 6);
    else g.arc(X(all[j][0]), Y(all[j][1]), width * 0.6, 0, 2 * Math.PI);
    g.fill();
  }
}
function arrow(x, y, u, v, colour) {
  var x1 = X(x + u), y1 = Y(y + v), x0 = X(x), y0 = Y(y), a = Math.atan2(y1 - y0, x1 - x0);
  var n = Math.hypot(x1 - x0, y1 - y0), hl = Math.min(10, 0.5 * n);
  g.strokeStyle = colour; g.fillStyle = colour; g.lineWidth = 3;
  g.beginPath(); g.moveTo(x0, y0); g.lineTo(x1 - hl * Math.cos(a), y1 - hl * Math.sin(a)); g.stroke();
  if (n < 1) return;
  g.beginPath(); g.moveTo(x1, y1);
  g.lineTo(x1 - hl * Math.cos(a - 0.45), y1 - hl * Math.sin(a - 0.45));
  g.lineTo(x1 - hl * Math.cos(a + 0.45), y1 - hl * Math.sin(a + 0.45)); g.closePath(); g.fill();
}
function draw() {
  g.setTransform(1, 0, 0, 1, 0, 0); g.clearRect(0, 0, W, HC);
  g.font = "bold 16px sans-serif"; g.fillStyle = "#000";
  g.fillText("t = " + d.t[k].toFixed(2) + " s", 10, 22);
  g.font = "11px sans-serif"; g.textAlign = "right"; g.fillText(d.title, W - 8, 16);
  g.textAlign = "left";
  g.fillStyle = "#e6e6e6"; g.fillRect(panel.x, Y(0), panel.w, Y(L[2]) - Y(0));
  g.strokeStyle = "#555"; g.lineWidth = 1.5; g.beginPath(); g.moveTo(panel.x, Y(0));
  g.lineTo(panel.x + panel.w, Y(0)); g.stroke();
  g.lineWidth = 5; g.lineCap = "round"; g.beginPath(); g.moveTo(X(-0.04 * H), Y(0.005 * H));
  g.lineTo(X(0.14 * H), Y(0.005 * H)); g.stroke();
  var p = d.human[k];
  g.globalAlpha = 0.85; chain(p, d.colours.human, 11, "dot");
  var ux = p[2][0] - p[1][0], uy = p[2][1] - p[1][1], un = Math.hypot(ux, uy);
  g.beginPath(); g.arc(X(p[2][0] + 0.1 * H * ux / un), Y(p[2][1] + 0.1 * H * uy / un),
                       0.055 * H * s, 0, 2 * Math.PI); g.fill(); g.globalAlpha = 1;
  var legend = [["human", d.colours.human]];
  if (d.robot) {
    var r = d.robot[k], pts = [[0, 0]].concat(p);
    chain(r, d.colours.robot, 3, "square");
    legend.push(["exoskeleton", d.colours.robot]);
    for (var j = 0; j < 3; j++) {
      var ax = pts[j][0], ay = pts[j][1], bx = pts[j + 1][0], by = pts[j + 1][1];
      var lx = bx - ax, ly = by - ay, ln = Math.hypot(lx, ly), f = d.force[k][j] * d.arrow_scale;
      arrow(ax + d.cuff * lx, ay + d.cuff * ly, -ly / ln * f, lx / ln * f, d.colours.force);
    }
    var rx = (panel.x + panel.w - ox) / s + L[0] - 0.03 * H - d.arrow_reference * d.arrow_scale,
        ry = L[2] + 0.035 * H;
    arrow(rx, ry, d.arrow_reference * d.arrow_scale, 0, d.colours.force);
    g.fillStyle = "#000"; g.font = "11px sans-serif"; g.textAlign = "right";
    g.fillText("strap force " + d.arrow_reference + " N", X(rx) - 6, Y(ry) + 4);
    g.textAlign = "left"; g.font = "11px monospace";
    g.fillText("\u03b8h \u2212 \u03b8R  " + d.joints.map(function(n, j) {
      var v = d.stretch[k][j]; return n + " " + (v >= 0 ? "+" : "") + v.toFixed(2) + "\u00b0";
    }).join("  "), 10, HC - 10);
  }
  g.font = "12px sans-serif";
  for (var l = 0; l < legend.length; l++) {
    g.fillStyle = legend[l][1]; g.fillRect(12, 34 + 16 * l, 22, 6);
    g.fillStyle = "#000"; g.fillText(legend[l][0], 40, 41 + 16 * l);
  }
  // the torque bars
  var bx0 = 0.64 * W, bw = 0.34 * W, by0 = 70, bh = HC - 120, lim = d.torque_limit;
  var names = Object.keys(d.torques), n = names.length, wd = 0.8 / n;
  function TY(v) { return by0 + bh / 2 - v / lim * bh / 2; }
  g.strokeStyle = "#000"; g.lineWidth = 1; g.beginPath(); g.moveTo(bx0, TY(0));
  g.lineTo(bx0 + bw, TY(0)); g.moveTo(bx0, by0); g.lineTo(bx0, by0 + bh); g.stroke();
  g.fillStyle = "#000"; g.font = "11px sans-serif"; g.textAlign = "right";
  d.torque_ticks.forEach(function(v) {
    g.fillText(String(v), bx0 - 6, TY(v) + 4);
    g.beginPath(); g.moveTo(bx0 - 3, TY(v)); g.lineTo(bx0, TY(v)); g.stroke();
  });
  g.save(); g.translate(bx0 - 40, by0 + bh / 2); g.rotate(-Math.PI / 2); g.textAlign = "center";
  g.fillText("joint torque (N\u00b7m)", 0, 0); g.restore();
  g.textAlign = "center"; g.font = "bold 13px sans-serif";
  g.fillText("joint torques", bx0 + bw / 2, by0 - 22); g.font = "12px sans-serif";
  for (var jj = 0; jj < 3; jj++) {
    var cx = bx0 + (jj + 0.5) / 3 * bw;
    g.fillStyle = "#000"; g.fillText(d.joints[jj], cx, by0 + bh + 18);
    for (var i = 0; i < n; i++) {
      var v = d.torques[names[i]][k][jj], x = cx + ((i - (n - 1) / 2) * wd - wd * 0.47) * bw / 3;
      g.fillStyle = d.colours.torques[i];
      g.fillRect(x, Math.min(TY(v), TY(0)), wd * 0.94 * bw / 3, Math.abs(TY(v) - TY(0)));
      g.strokeStyle = "#333"; g.lineWidth = 0.5;
      g.strokeRect(x, Math.min(TY(v), TY(0)), wd * 0.94 * bw / 3, Math.abs(TY(v) - TY(0)));
    }
  }
  g.textAlign = "left"; g.font = "11px sans-serif";
  for (var q = 0; q < n; q++) {
    g.fillStyle = d.colours.torques[q]; g.fillRect(bx0 + bw - 110, by0 - 6 + 14 * q, 12, 10);
    g.fillStyle = "#000"; g.fillText(names[q], bx0 + bw - 94, by0 + 3 + 14 * q);
  }
  slider.value = k; label.textContent = d.t[k].toFixed(2) + " s";
  window.exoSquat.cursors(group, d.t[k]);
}
function seek(t) {
  k = Math.max(0, Math.min(F - 1, Math.round((t - d.t[0]) * d.fps)));
  if (playing) start = performance.now() - (d.t[k] - d.t[0]) * 1000;
  draw();
}
function tick() {  // a timer, not requestAnimationFrame: it runs in a headless browser too
  if (!playing) return;
  var now = performance.now(), i = Math.floor((now - start) / 1000 * d.fps);
  if (i >= F) { start = now; i = 0; }
  if (i !== k) { k = i; draw(); }
  window.setTimeout(tick, 500 / d.fps);
}
btn.addEventListener("click", function() {
  playing = !playing; btn.textContent = playing ? "pause" : "play";
  if (playing) { if (k >= F - 1) k = 0; start = performance.now() - (d.t[k] - d.t[0]) * 1000;
                 tick(); }
});
slider.addEventListener("input", function() { k = parseInt(slider.value, 10); draw(); });
window.addEventListener("resize", function() { window.exoSquat.cursors(group, d.t[k]); });
window.exoSquat.players.push({group: group, seek: seek});
var t0 = window.exoSquat.hashTime();
function first() { if (t0 !== null) seek(t0); else draw(); }
if (document.readyState === "complete") first(); else window.addEventListener("load", first);
})();
"""


REPORT_FPS = 25.0
"""The report's players: frames per second of the embedded series."""


def report_scenes(results: Path, metrics: dict, controller: str = "hybrid",
                  fps: float = REPORT_FPS) -> list[tuple[str, str, Scene]]:
    """The report's animations: (group, caption, scene) of the unseen case (group
    ``"unseen"``) and of each recorded squat (``"recorded-<i>"``) under ``controller``,
    from ``exo evaluate``'s ``results.h5`` (its ``config`` attribute gives the robot's
    links) and ``metrics.json``."""
    with h5py.File(results, "r") as f:
        robot_lengths = json.loads(f.attrs["config"])["robot"].get("lengths")
        groups = {name for name in ("unseen", "recorded") if name in f}
    label = CONTROLLER_LABELS.get(controller, controller)
    cases = []
    if "unseen" in groups and "case" in metrics:
        c = metrics["case"]
        cases.append(("unseen", "unseen", c["height"],
                      f"{label}, unseen case: {c['mass']:g} kg / {c['height']:g} m"))
    if "recorded" in groups:
        for i, r in enumerate(metrics.get("recorded", [])):
            cases.append((f"recorded-{i}", f"recorded/{i}", r["height"],
                          f"{label}, recorded squat {Path(r['file']).name}"
                          + (f" cycle {r['cycle']}" if r.get("cycle") is not None else "")
                          + f": {r['mass']:g} kg / {r['height']:g} m"))
    out = []
    for group, where, height, caption in cases:
        run = read_group(results, f"{where}/{controller}")
        alone = read_group(results, f"{where}/none")
        human, robot = chain_lengths(height, robot_lengths)
        out.append((group, caption, scene(run, alone, human, robot, height, fps=fps,
                                          title=caption)))
    return out
