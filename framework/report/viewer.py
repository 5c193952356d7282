"""The 3-D viewer of a control study: one self-contained ``viewer.html`` (no network, no library: the frames as
inline JSON and a small hand-written canvas renderer). Each run in its own panel, side by side and in step; drag a
panel to turn the view, play/pause and a time slider drive every panel. Boxes: each body's uniform box of its mass
and principal moments (:mod:`framework.studies.viewer`); dark line: the joint chain; red: the hand's path; dashed:
the desired path."""

from __future__ import annotations

import html
import json

import numpy as np

_PAGE = """<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>__TITLE__</title>
<style>
body { font: 13px sans-serif; margin: 8px; background: #fff; }
#panels { display: flex; flex-wrap: wrap; gap: 8px; }
.panel { border: 1px solid #bbb; } .panel p { margin: 2px 6px; }
canvas { display: block; cursor: grab; }
#bar { margin: 6px 0; } #time { width: 480px; vertical-align: middle; }
</style></head><body>
<h3>__TITLE__</h3>
<div id="bar"><button id="play">pause</button> <input id="time" type="range" min="0" value="0">
<span id="clock"></span> <span style="color:#666">drag a view to turn it; boxes: each body's inertia-equivalent
box; red: hand path; dashed: desired path; grid: 1 m in the x-y plane of &Sigma;_I</span></div>
<div id="panels"></div>
<script>
const DATA = __DATA__;
const W = 460, H = 400;
let frame = 0, playing = true, yaw = -0.9, pitch = 0.45, last = null;
const names = Object.keys(DATA.runs), first = DATA.runs[names[0]], count = first.t.length;
const slider = document.getElementById("time"); slider.max = count - 1;
const all = [];
for (const n of names) { const r = DATA.runs[n]; for (const f of r.chain) for (const p of f) all.push(p); }
const centre = [0, 1, 2].map(i => all.reduce((s, p) => s + p[i], 0) / all.length);
const span = Math.max(...all.map(p => Math.hypot(p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]))) * 1.3 + 0.5;
function project(p) {
  const x = p[0] - centre[0], y = p[1] - centre[1], z = p[2] - centre[2];
  const cy = Math.cos(yaw), sy = Math.sin(yaw), cp = Math.cos(pitch), sp = Math.sin(pitch);
  const u = cy * x - sy * y, v = sy * x + cy * y, h = cp * z - sp * v;
  const s = 0.5 * Math.min(W, H) / span;
  return [W / 2 + s * u, H / 2 - s * h, sp * z + cp * v];
}
const EDGES = [[0,1],[0,2],[0,4],[1,3],[1,5],[2,3],[2,6],[3,7],[4,5],[4,6],[5,7],[6,7]];
function line(g, pts, colour, width, dash) {
  g.strokeStyle = colour; g.lineWidth = width; g.setLineDash(dash || []); g.beginPath();
  pts.forEach((p, k) => { const q = project(p); k ? g.lineTo(q[0], q[1]) : g.moveTo(q[0], q[1]); });
  g.stroke(); g.setLineDash([]);
}
function draw(g, r, f) {
  g.fillStyle = "#fff"; g.fillRect(0, 0, W, H);
  const c = [Math.round(centre[0]), Math.round(centre[1])];
  for (let k = -4; k <= 4; k++) {
    line(g, [[c[0] + k, c[1] - 4, 0], [c[0] + k, c[1] + 4, 0]], "#e4e4e4", 1);
    line(g, [[c[0] - 4, c[1] + k, 0], [c[0] + 4, c[1] + k, 0]], "#e4e4e4", 1);
  }
  line(g, r.desired, "#444", 1.2, [5, 4]);
  const upto = Math.round(f / (count - 1 || 1) * (r.hand.length - 1));
  line(g, r.hand.slice(0, upto + 1), "#d62728", 1.6);
  r.bodies[f].forEach((box, b) => {
    const fill = b === 0 ? "rgba(120,120,120,0.25)" : "rgba(31,119,180,0.35)";
    const edge = b === 0 ? "#555" : "#1f77b4";
    for (const [i, j] of EDGES) line(g, [box[i], box[j]], edge, 1.3);
    const q = box.map(project); g.fillStyle = fill;
    for (const face of [[0,1,3,2],[4,5,7,6],[0,1,5,4],[2,3,7,6],[0,2,6,4],[1,3,7,5]]) {
      g.beginPath(); face.forEach((k, m) => m ? g.lineTo(q[k][0], q[k][1]) : g.moveTo(q[k][0], q[k][1]));
      g.closePath(); g.fill();
    }
  });
  line(g, r.chain[f], "#111", 2.4);
  for (const p of r.chain[f]) { const q = project(p); g.fillStyle = "#111"; g.fillRect(q[0] - 2, q[1] - 2, 4, 4); }
}
const panels = names.map(n => {
  const div = document.createElement("div"); div.className = "panel";
  const label = document.createElement("p"); div.appendChild(label);
  const canvas = document.createElement("canvas"); canvas.width = W; canvas.height = H; div.appendChild(canvas);
  document.getElementById("panels").appendChild(div);
  canvas.addEventListener("mousedown", e => { last = [e.clientX, e.clientY]; });
  return {n, g: canvas.getContext("2d"), label};
});
window.addEventListener("mouseup", () => { last = null; });
window.addEventListener("mousemove", e => {
  if (!last) return; yaw += 0.01 * (e.clientX - last[0]); pitch += 0.01 * (e.clientY - last[1]);
  pitch = Math.max(-1.5, Math.min(1.5, pitch)); last = [e.clientX, e.clientY]; render();
});
function render() {
  for (const p of panels) {
    const r = DATA.runs[p.n], f = Math.min(frame, r.t.length - 1);
    draw(p.g, r, f);
    p.label.textContent = p.n + " (model " + DATA.labels[p.n] + "): hand error " + (1000 * r.error[f]).toPrecision(3) + " mm";
  }
  slider.value = frame; document.getElementById("clock").textContent = "t = " + first.t[frame].toFixed(2) + " s";
}
document.getElementById("play").onclick = () => {
  playing = !playing; document.getElementById("play").textContent = playing ? "pause" : "play";
};
slider.oninput = () => { frame = +slider.value; render(); };
setInterval(() => { if (playing) { frame = (frame + 1) % count; render(); } }, 1000 / DATA.fps);
render();
</script></body></html>
"""


def page(viewer: dict) -> str:
    """The HTML of the viewer's frames (:func:`framework.studies.viewer.frames`), positions rounded to 0.1 mm."""
    runs = {name: {key: np.round(np.asarray(v, float), 4).tolist() for key, v in run.items()}
            for name, run in viewer["runs"].items()}
    data = json.dumps({"runs": runs, "labels": viewer["labels"], "fps": viewer["fps"]}, separators=(",", ":"))
    title = html.escape(viewer["title"] or "The runs in 3-D")
    return _PAGE.replace("__TITLE__", title).replace("__DATA__", data.replace("</", "<\\/"))


def write(viewer: dict | None, out) -> None:
    """``viewer.html`` when the study computed the viewer's frames (``[output] viewer = true``)."""
    if viewer:
        out.path("viewer.html").write_text(page(viewer))
