/* explorer.js: the build report's model explorer (classic script, loaded after femtools_viewer.js
 * and the scenes; written by femtools/pipeline/explorer.py, which documents the arithmetic).
 *
 * For every viewer whose scene carries the arrays explorer_dims [K, L, M], explorer_half
 * ((1+K)(1+L) flags), explorer_fields32 / explorer_fields16 (the vertex fields F[p, q], 3n each,
 * in row order p * (1 + L) + q, split by the flags) and explorer_albedo ((1+M) x 3n: the mean,
 * then each component times its standard deviation), it adds sliders for a_k (identity), b_l
 * (expression) and c_m (albedo), in prior standard deviations, plus "Random face" and "Reset", and
 * shows
 *     face   = sum_pq wa_p wb_q F[p, q],   wa = (1, a), wb = (1, b)   (BilinearModel.synthesize)
 *     albedo = clip(mean + sum_m c_m G_m, 0, 1)                      (AlbedoModel.synthesize)
 * on the mesh "face" through the viewer's API (setPositions, setColors, render); the landmarks
 * and contour lines (explorer_landmarks, explorer_contours: vertex indices) follow the surface.
 * Slider input is coalesced: one synthesis and one redraw per animation frame.
 *
 * Contract for checks: once the sliders are live (the viewer has drawn the scene's mesh, the prior
 * mean: every slider at 0) the container gets data-femtools-explorer="ready", and
 * window.femtoolsExplorers[NAME] offers
 *   set({identity: [...], expression: [...], albedo: [...]})   slider values (missing ones: 0), drawn now
 *   values()        the current slider values, same keys
 *   synthesize(a, b) / albedo(c)   Float32Array (3n) without drawing
 *   random() / reset()             as the buttons
 *   redraw(skipSynthesis)          one frame now (the benchmark's baseline skips the synthesis)
 * Sliders carry data-explorer="identity-0", "expression-2", "albedo-1", ...; the buttons
 * data-action="random-face" and "reset".
 */
(function () {
  "use strict";
  window.femtoolsExplorers = window.femtoolsExplorers || {};
  var MESH = "face";

  function Explorer(viewer) {
    var A = viewer.arrays, dims = A.explorer_dims.data;
    this.viewer = viewer;
    this.K = dims[0]; this.L = dims[1]; this.M = dims[2];
    this.range = A.explorer_range.data[0];
    this.lift = A.explorer_range.data[1];
    this.n3 = A.explorer_fields32.shape[1];
    // one view (subarray) per field, in p * (1 + L) + q order, whichever block it ships in
    var half = A.explorer_half.data, i32 = 0, i16 = 0, n3 = this.n3, f = [];
    for (var j = 0; j < half.length; j++) {
      var src = half[j] ? A.explorer_fields16.data : A.explorer_fields32.data, k = half[j] ? i16++ : i32++;
      f.push(src.subarray(k * n3, (k + 1) * n3));
    }
    this.fields = f;
    this.albedoFields = this.M ? A.explorer_albedo.data : null;
    this.landmarks = A.explorer_landmarks ? A.explorer_landmarks.data : null;
    this.contours = A.explorer_contours ? A.explorer_contours.data : null;
    this._acc = new Float64Array(n3);
    this._pos = new Float32Array(n3);
    this._col = new Float32Array(n3);
    this.sliders = {identity: [], expression: [], albedo: []};
    this._pending = false;
    // the scene's mesh, landmarks and contours start at the prior mean with the mean albedo (what
    // all sliders at 0 give), already drawn by the viewer: nothing to redo until a slider moves
    this._shapeDirty = false;
    this._colorDirty = false;
    this._buildPanel();
  }

  Explorer.prototype._buildPanel = function () {
    var self = this, v = this.viewer, panel = document.createElement("div");
    panel.className = "femtools-explorer";
    panel.setAttribute("style", "display:flex;flex-wrap:wrap;gap:4px 18px;font-size:.85em;padding:6px");
    var groups = [["identity", this.K, "identity"], ["expression", this.L, "expression"], ["albedo", this.M, "albedo"]];
    groups.forEach(function (g) {
      if (!g[1]) return;
      var box = document.createElement("fieldset");
      box.setAttribute("style", "border:1px solid #e3e6ea;padding:2px 8px");
      var leg = document.createElement("legend");
      leg.textContent = g[2] + " (sigma)";
      box.appendChild(leg);
      for (var k = 0; k < g[1]; k++) box.appendChild(self._slider(g[0], k));
      panel.appendChild(box);
    });
    var buttons = document.createElement("div");
    [["random-face", "Random face", function () { self.random(); }], ["reset", "Reset", function () { self.reset(); }]]
      .forEach(function (b) {
        var e = document.createElement("button");
        e.type = "button"; e.textContent = b[1]; e.setAttribute("data-action", b[0]);
        e.addEventListener("click", b[2]);
        buttons.appendChild(e);
      });
    panel.appendChild(buttons);
    v.container.appendChild(panel);
  };

  Explorer.prototype._slider = function (kind, k) {
    var self = this, lab = document.createElement("label"), s = document.createElement("input"), out = document.createElement("output");
    lab.setAttribute("style", "display:flex;align-items:center;gap:4px");
    lab.appendChild(document.createTextNode(String(k + 1)));
    s.type = "range"; s.min = -this.range; s.max = this.range; s.step = "0.01"; s.value = "0";
    s.setAttribute("data-explorer", kind + "-" + k);
    out.textContent = "0.00";
    s.addEventListener("input", function () {
      out.textContent = parseFloat(s.value).toFixed(2);
      if (kind === "albedo") self._colorDirty = true; else self._shapeDirty = true;
      self._schedule();
    });
    lab.appendChild(s); lab.appendChild(out);
    this.sliders[kind].push({input: s, output: out});
    return lab;
  };

  Explorer.prototype.values = function () {
    var out = {};
    Object.keys(this.sliders).forEach(function (kind) {
      out[kind] = this.sliders[kind].map(function (s) { return parseFloat(s.input.value); });
    }, this);
    return out;
  };

  Explorer.prototype.set = function (values) {
    var self = this;
    Object.keys(this.sliders).forEach(function (kind) {
      var want = (values || {})[kind] || [];
      self.sliders[kind].forEach(function (s, k) {
        var x = Math.max(-self.range, Math.min(self.range, +(want[k] || 0)));
        s.input.value = String(x);
        s.output.textContent = x.toFixed(2);
      });
    });
    this._shapeDirty = this._colorDirty = true;
    this.redraw(false);
  };

  // standard normals (Box-Muller): the sliders are in prior standard deviations around the prior mean
  function normal() {
    var u = 1 - Math.random(), w = Math.random();
    return Math.sqrt(-2 * Math.log(u)) * Math.cos(2 * Math.PI * w);
  }

  Explorer.prototype.random = function () {
    var draw = function (n) { var a = []; for (var i = 0; i < n; i++) a.push(normal()); return a; };
    this.set({identity: draw(this.K), expression: draw(this.L), albedo: draw(this.M)});
  };

  Explorer.prototype.reset = function () { this.set({}); };

  // sum_pq wa_p wb_q F[p, q], accumulated in float64 (the fields themselves are float32 / float16)
  Explorer.prototype.synthesize = function (a, b) {
    var L1 = this.L + 1, acc = this._acc, n3 = this.n3, f = this.fields;
    acc.fill(0);
    for (var p = 0; p <= this.K; p++) {
      var wa = p ? a[p - 1] : 1;
      if (!wa) continue;
      for (var q = 0; q < L1; q++) {
        var w = wa * (q ? b[q - 1] : 1), F = f[p * L1 + q];
        if (!w) continue;
        for (var i = 0; i < n3; i++) acc[i] += w * F[i];
      }
    }
    this._pos.set(acc);
    return this._pos;
  };

  Explorer.prototype.albedo = function (c) {
    var G = this.albedoFields, n3 = this.n3, out = this._col;
    for (var i = 0; i < n3; i++) out[i] = G[i];
    for (var m = 0; m < this.M; m++) {
      var w = c[m];
      if (!w) continue;
      for (var j = 0, o = (m + 1) * n3; j < n3; j++) out[j] += w * G[o + j];
    }
    for (var k = 0; k < n3; k++) out[k] = out[k] < 0 ? 0 : out[k] > 1 ? 1 : out[k];
    return out;
  };

  // the landmarks' and contours' points: their vertices, lifted along the normals off the surface
  Explorer.prototype._follow = function () {
    var objs = this.viewer.three.objects, g = objs[MESH].geometry, P = g.attributes.position.array,
      N = g.attributes.normal.array, lift = this.lift;
    [["landmarks", this.landmarks], ["contours", this.contours]].forEach(function (it) {
      if (!it[1] || !objs[it[0]]) return;
      var attr = objs[it[0]].geometry.attributes.position, dst = attr.array, idx = it[1];
      for (var i = 0; i < idx.length; i++) {
        for (var c = 0, s = 3 * idx[i]; c < 3; c++) dst[3 * i + c] = P[s + c] + lift * N[s + c];
      }
      attr.needsUpdate = true;
      objs[it[0]].geometry.computeBoundingSphere();
    });
  };

  Explorer.prototype._schedule = function () {
    var self = this;
    if (this._pending) return;
    this._pending = true;
    requestAnimationFrame(function () { self._pending = false; self.redraw(false); });
  };

  Explorer.prototype.redraw = function (skipSynthesis) {
    var v = this.viewer, val = this.values();
    if (!skipSynthesis && this._shapeDirty) {
      v.setPositions(MESH, this.synthesize(val.identity, val.expression));
      this._follow();
      this._shapeDirty = false;
    }
    if (!skipSynthesis && this._colorDirty && this.M) {
      var layer = v.container.querySelector('select[data-mesh="' + MESH + '"]');
      v.setColors(MESH, this.albedo(val.albedo));
      if (layer && layer.value) v.setLayer(MESH, layer.value);  // a layer shown stays shown
      this._colorDirty = false;
    }
    v.render();
  };

  function attach(viewer) {
    if (!viewer || !viewer.arrays.explorer_dims || window.femtoolsExplorers[viewer.name]) return;
    try {
      var e = new Explorer(viewer);
      window.femtoolsExplorers[viewer.name] = e;
      viewer.container.setAttribute("data-femtools-explorer", "ready");
    } catch (err) {
      viewer.container.setAttribute("data-femtools-explorer", "error");
      console.error(err);
    }
  }

  function init() {
    document.querySelectorAll("[data-femtools-scene]").forEach(function (c) {
      var name = c.getAttribute("data-femtools-scene");
      if (c.getAttribute("data-femtools-viewer") === "ready") attach(window.femtoolsViewers[name]);
      else c.addEventListener("femtools-viewer-ready", function (ev) { attach(ev.detail); });
    });
  }
  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", init); else init();
})();
