/* femtools_viewer.js: the generic 3-D view of femtools reports (classic script, no build step).
 *
 * Loaded after vendor three.min.js and OrbitControls.js (three r147, window.THREE) and before the
 * scene files viewer/scene_<name>.js, each setting window.FEMTOOLS_SCENES[name] (written by
 * femtools.reporting.viewer3d.Scene). Classic scripts because Chromium blocks ES modules and fetch()
 * from file:// pages, and every report must open from disk without a network.
 *
 * On DOMContentLoaded every element with data-femtools-scene="NAME" gets a viewer. Once its first
 * frame is drawn (textures decoded), the element gets data-femtools-viewer="ready" and
 * data-triangles="N" (all meshes' faces), and fires a "femtools-viewer-ready" event (detail: the viewer).
 * A scene that fails sets data-femtools-viewer="error" and logs the error to the console.
 * Report scripts (Report.add_viewer(..., scripts=[...])) load after the scenes and run before the
 * viewers exist: they listen for "femtools-viewer-ready" on the container (or call
 * FemtoolsViewer.create(container, name) themselves on a container without data-femtools-scene).
 *
 * window.femtoolsViewers[NAME] (for report scripts and tests):
 *   positions(mesh)          current vertex positions of a mesh, mm, flat Array (x0,y0,z0,x1,...), in
 *                            the mesh's own coordinates (after the animation's basis, before its pose)
 *   worldPositions(mesh)     the same with the mesh's current pose applied (scene coordinates)
 *   setPositions(mesh, a)    replace the vertex positions (flat, mm); normals are recomputed
 *   setColors(mesh, a)       replace the per-vertex colours (flat RGB, uint8 0..255 or floats 0..1)
 *   setLayer(mesh, layer)    show a named colour layer (null: the mesh's own colours / texture)
 *   setVisible(obj, bool)    show or hide a mesh, point cloud or line set
 *   setTime(s) / time()      animation time in seconds (frames are held: the last frame at or before s)
 *   play() / pause()         the animation
 *   viewFromCamera(bool)     look through the scene's pinhole camera, its photo behind the mesh
 *   render()                 draw now (the view draws on demand, not in a loop)
 *   arrays[key]              extra arrays of the scene ({data: TypedArray, shape: [...]})
 *   toolbar, container, three: {scene, renderer, camera, controls, objects}
 */
(function () {
  "use strict";
  var THREE = window.THREE;
  window.FEMTOOLS_SCENES = window.FEMTOOLS_SCENES || {};
  window.femtoolsViewers = window.femtoolsViewers || {};

  function halfToFloat(u16) {
    var out = new Float32Array(u16.length);
    for (var i = 0; i < u16.length; i++) {
      var h = u16[i], s = h & 0x8000 ? -1 : 1, e = (h >> 10) & 0x1f, m = h & 0x3ff;
      out[i] = e === 0 ? s * m * Math.pow(2, -24) : e === 31 ? (m ? NaN : s * Infinity)
        : s * (1 + m / 1024) * Math.pow(2, e - 15);
    }
    return out;
  }

  // {dtype: "f4"|"f2"|"u1"|"u4", shape, b64} -> {data: TypedArray (f2 as Float32Array), shape}
  function decode(desc) {
    var bin = atob(desc.b64), bytes = new Uint8Array(bin.length);
    for (var i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
    var b = bytes.buffer, data;
    if (desc.dtype === "f4") data = new Float32Array(b);
    else if (desc.dtype === "f2") data = halfToFloat(new Uint16Array(b));
    else if (desc.dtype === "u1") data = bytes;
    else if (desc.dtype === "u4") data = new Uint32Array(b);
    else throw new Error("femtools viewer: unknown dtype " + desc.dtype);
    return {data: data, shape: desc.shape};
  }

  function colorAttribute(arr) {
    var d = arr.data, f = new Float32Array(d.length);
    var scale = d instanceof Uint8Array ? 1 / 255 : 1;
    for (var i = 0; i < d.length; i++) f[i] = d[i] * scale;
    return new THREE.BufferAttribute(f, 3);
  }

  function loadTexture(uri, pending) {
    var img = new Image();
    var tex = new THREE.Texture(img);
    pending.push(new Promise(function (ok, fail) {
      img.onload = function () { tex.needsUpdate = true; ok(); };
      img.onerror = function () { fail(new Error("femtools viewer: an image did not decode")); };
    }));
    img.src = uri;
    return tex;
  }

  function poseMatrix(R, t) {  // row-major R (9), t (3): x -> R x + t
    var m = new THREE.Matrix4();
    m.set(R[0], R[1], R[2], t[0], R[3], R[4], R[5], t[1], R[6], R[7], R[8], t[2], 0, 0, 0, 1);
    return m;
  }

  function buildMesh(spec, pending) {
    var g = new THREE.BufferGeometry();
    g.setAttribute("position", new THREE.BufferAttribute(decode(spec.vertices).data, 3));
    g.setIndex(new THREE.BufferAttribute(decode(spec.faces).data, 1));
    var mat = new THREE[spec.lit ? "MeshLambertMaterial" : "MeshBasicMaterial"]({side: THREE.DoubleSide});
    var own = null;
    if (spec.colors) { own = colorAttribute(decode(spec.colors)); g.setAttribute("color", own); mat.vertexColors = true; }
    else if (!spec.texture) mat.color.set(spec.color || "#c8b4a0");
    if (spec.uv) g.setAttribute("uv", new THREE.BufferAttribute(decode(spec.uv).data, 2));
    if (spec.texture) { mat.map = loadTexture(spec.texture, pending); mat.map.flipY = true; }
    g.computeVertexNormals();
    var mesh = new THREE.Mesh(g, mat);
    mesh.userData = {kind: "mesh", own: own, map: mat.map || null, layers: {}, nFaces: spec.faces.shape[0]};
    Object.keys(spec.layers || {}).forEach(function (k) { mesh.userData.layers[k] = colorAttribute(decode(spec.layers[k])); });
    return mesh;
  }

  function buildPoints(spec) {
    var g = new THREE.BufferGeometry();
    g.setAttribute("position", new THREE.BufferAttribute(decode(spec.points).data, 3));
    var mat = new THREE.PointsMaterial({size: spec.size_px, sizeAttenuation: false});
    if (spec.colors) { g.setAttribute("color", colorAttribute(decode(spec.colors))); mat.vertexColors = true; }
    else mat.color.set(spec.color);
    var p = new THREE.Points(g, mat);
    p.userData = {kind: "points"};
    return p;
  }

  function buildLines(points, segments, color) {
    var g = new THREE.BufferGeometry();
    g.setAttribute("position", new THREE.BufferAttribute(points, 3));
    g.setIndex(new THREE.BufferAttribute(segments, 1));
    var l = new THREE.LineSegments(g, new THREE.LineBasicMaterial({color: color}));
    l.userData = {kind: "lines"};
    return l;
  }

  // The pinhole camera as a three camera: OpenCV axes (x right, y down, z forward) flipped to three's
  // (y up, looking down -z); the projection maps pixel edges (-0.5 .. w-0.5) to NDC -1 .. 1.
  function pinholeCamera(c, near, far) {
    var K = c.K, w = c.width, h = c.height, cam = new THREE.PerspectiveCamera();
    cam.projectionMatrix.set(
      2 * K[0] / w, 0, 1 - 2 * (K[2] + 0.5) / w, 0,
      0, 2 * K[4] / h, 2 * (K[5] + 0.5) / h - 1, 0,
      0, 0, -(far + near) / (far - near), -2 * far * near / (far - near),
      0, 0, -1, 0);
    cam.projectionMatrixInverse.copy(cam.projectionMatrix).invert();
    var flip = new THREE.Matrix4().makeScale(1, -1, -1);
    cam.matrixAutoUpdate = false;
    cam.matrix.copy(poseMatrix(c.R, c.t)).invert().multiply(flip);  // camera (three axes) -> scene
    cam.matrixWorldNeedsUpdate = true;
    return cam;
  }

  function frustumLines(c) {
    var K = c.K, d = c.frustum_mm, Rm = poseMatrix(c.R, c.t).invert(), pts = [0, 0, 0];
    [[-0.5, -0.5], [c.width - 0.5, -0.5], [c.width - 0.5, c.height - 0.5], [-0.5, c.height - 0.5]].forEach(function (uv) {
      pts.push((uv[0] - K[2]) / K[0] * d, (uv[1] - K[5]) / K[4] * d, d);
    });
    var v = new THREE.Vector3(), world = new Float32Array(15);
    for (var i = 0; i < 5; i++) { v.fromArray(pts, 3 * i).applyMatrix4(Rm); v.toArray(world, 3 * i); }
    return buildLines(world, new Uint32Array([0, 1, 0, 2, 0, 3, 0, 4, 1, 2, 2, 3, 3, 4, 4, 1]), "#e67e22");
  }

  // A light riding on the camera, shining along its view: lit meshes read well from every side.
  function headlight(cam) {
    var light = new THREE.DirectionalLight(0xffffff, 0.65);
    light.target.position.set(0, 0, -1);
    cam.add(light);
    cam.add(light.target);
    return light;
  }

  // Multisampling multiplies a software rasteriser's work (SwiftShader, the CPU WebGL of machines
  // without a GPU, the test machines among them) several times over for little gain at this size.
  var _software = null;
  function softwareGL() {
    if (_software === null) {
      var gl = document.createElement("canvas").getContext("webgl2") || document.createElement("canvas").getContext("webgl");
      var info = gl && gl.getExtension("WEBGL_debug_renderer_info");
      _software = !!info && /swiftshader|llvmpipe|software/i.test(gl.getParameter(info.UNMASKED_RENDERER_WEBGL));
      var lose = gl && gl.getExtension("WEBGL_lose_context");
      if (lose) lose.loseContext();
    }
    return _software;
  }

  function el(tag, attrs, parent) {
    var e = document.createElement(tag);
    Object.keys(attrs || {}).forEach(function (k) { if (k === "text") e.textContent = attrs[k]; else e.setAttribute(k, attrs[k]); });
    if (parent) parent.appendChild(e);
    return e;
  }

  function Viewer(container, spec) {
    var self = this, pending = [];
    this.name = spec.name;
    this.container = container;
    this.spec = spec;
    this.arrays = {};
    Object.keys(spec.arrays || {}).forEach(function (k) { self.arrays[k] = decode(spec.arrays[k]); });
    var scene = new THREE.Scene(), objects = {};
    scene.background = new THREE.Color(spec.background);
    scene.add(new THREE.AmbientLight(0xffffff, 0.45));
    (spec.meshes || []).forEach(function (m) { objects[m.name] = buildMesh(m, pending); });
    (spec.points || []).forEach(function (p) { objects[p.name] = buildPoints(p); });
    (spec.lines || []).forEach(function (l) {
      objects[l.name] = buildLines(decode(l.points).data, decode(l.segments).data, l.color);
    });
    if (spec.camera) {
      objects.camera = frustumLines(spec.camera);
      this.photo = spec.camera.image ? loadTexture(spec.camera.image, pending) : null;
    }
    Object.keys(objects).forEach(function (k) { objects[k].name = k; scene.add(objects[k]); });
    this.triangles = (spec.meshes || []).reduce(function (n, m) { return n + m.faces.shape[0]; }, 0);

    // framed on the meshes and points (the frustum and line sets may reach far from the subject)
    var box = new THREE.Box3();
    Object.keys(objects).forEach(function (k) { if (objects[k].userData.kind !== "lines") box.expandByObject(objects[k]); });
    if (box.isEmpty()) box.setFromObject(scene);
    var size = box.getSize(new THREE.Vector3()).length() || 1, centre = box.getCenter(new THREE.Vector3());
    this.toolbar = el("div", {"class": "femtools-viewer-toolbar"}, container);
    var canvasBox = el("div", {"class": "femtools-viewer-canvas"}, container);
    var renderer = new THREE.WebGLRenderer({antialias: !softwareGL(), preserveDrawingBuffer: true});
    renderer.setPixelRatio(window.devicePixelRatio || 1);
    canvasBox.appendChild(renderer.domElement);
    var camera = new THREE.PerspectiveCamera(30, 4 / 3, size / 100, size * 20);
    camera.up.fromArray(spec.up);
    camera.position.copy(centre).addScaledVector(new THREE.Vector3().fromArray(spec.front).normalize(),
      0.55 * size / Math.sin(15 * Math.PI / 180));  // the bounding sphere fills the 30 degree view
    this._lights = [headlight(camera)];
    scene.add(camera);
    var controls = new THREE.OrbitControls(camera, renderer.domElement);
    controls.target.copy(centre);
    controls.update();
    controls.addEventListener("change", function () { self.render(); });
    this.three = {scene: scene, renderer: renderer, camera: camera, controls: controls, objects: objects};
    this._pin = spec.camera ? pinholeCamera(spec.camera, size / 100, size * 20) : null;
    if (this._pin) { this._lights.push(headlight(this._pin)); scene.add(this._pin); }
    this._fromCamera = false;
    this._time = 0;
    this._playing = false;
    this._buildToolbar();
    window.addEventListener("resize", function () { self._resize(); self.render(); });
    this._resize();
    Promise.all(pending).then(function () {
      if (spec.animation) self.setTime(spec.animation.times[0]);
      self.render();
      container.setAttribute("data-triangles", String(self.triangles));
      container.setAttribute("data-femtools-viewer", "ready");
      container.dispatchEvent(new CustomEvent("femtools-viewer-ready", {detail: self}));
    }, function (err) { self._fail(err); });
  }

  Viewer.prototype._fail = function (err) {
    this.container.setAttribute("data-femtools-viewer", "error");
    console.error(err);
  };

  Viewer.prototype._resize = function () {
    var w = Math.max(this.container.clientWidth, 200), c = this.spec.camera;
    var h = this._fromCamera ? Math.round(w * c.height / c.width) : this.spec.height_px;
    this.three.renderer.setSize(w, h);
    this.three.camera.aspect = w / h;
    this.three.camera.updateProjectionMatrix();
  };

  Viewer.prototype._buildToolbar = function () {
    var self = this, bar = this.toolbar, spec = this.spec;
    Object.keys(this.three.objects).forEach(function (k) {
      var lab = el("label", {}, bar), box = el("input", {type: "checkbox"}, lab);
      box.checked = true;
      el("span", {text: " " + k + " "}, lab);
      box.addEventListener("change", function () { self.setVisible(k, box.checked); });
    });
    (spec.meshes || []).forEach(function (m) {
      var names = Object.keys(m.layers || {});
      if (!names.length) return;
      var sel = el("select", {"data-mesh": m.name, title: "colours of " + m.name}, bar);
      el("option", {value: "", text: m.name + ": own colours"}, sel);
      names.forEach(function (n) { el("option", {value: n, text: m.name + ": " + n}, sel); });
      sel.addEventListener("change", function () { self.setLayer(m.name, sel.value || null); });
    });
    if (spec.camera) {
      var b = el("button", {type: "button", "data-action": "view-from-camera", text: "View from camera"}, bar);
      b.addEventListener("click", function () {
        self.viewFromCamera(!self._fromCamera);
        b.textContent = self._fromCamera ? "Orbit view" : "View from camera";
      });
    }
    if (spec.animation) {
      var a = spec.animation, t0 = a.times[0], t1 = a.times[a.times.length - 1];
      var play = el("button", {type: "button", "data-action": "play", text: "Play"}, bar);
      var slider = el("input", {type: "range", min: t0, max: t1, step: "any", value: t0, "data-action": "time"}, bar);
      this._slider = slider;
      play.addEventListener("click", function () { if (self._playing) self.pause(); else self.play(); play.textContent = self._playing ? "Pause" : "Play"; });
      slider.addEventListener("input", function () { self.setTime(parseFloat(slider.value)); });
    }
  };

  Viewer.prototype._mesh = function (name) {
    var m = this.three.objects[name];
    if (!m || m.userData.kind !== "mesh") throw new Error("femtools viewer: no mesh named " + name);
    return m;
  };

  Viewer.prototype.render = function () {
    var cam = this._fromCamera ? this._pin : this.three.camera;
    this._lights.forEach(function (l, i) { l.visible = (i === 1) === this._fromCamera; }, this);
    this.three.scene.background = this._fromCamera && this.photo ? this.photo : new THREE.Color(this.spec.background);
    this.three.renderer.render(this.three.scene, cam);
  };

  Viewer.prototype.positions = function (name) { return Array.from(this._mesh(name).geometry.attributes.position.array); };

  Viewer.prototype.worldPositions = function (name) {
    var m = this._mesh(name), p = m.geometry.attributes.position, v = new THREE.Vector3(), out = [];
    m.updateMatrixWorld(true);
    for (var i = 0; i < p.count; i++) { v.fromBufferAttribute(p, i).applyMatrix4(m.matrixWorld); out.push(v.x, v.y, v.z); }
    return out;
  };

  Viewer.prototype.setPositions = function (name, a) {
    var g = this._mesh(name).geometry, p = g.attributes.position;
    if (a.length !== p.array.length) throw new Error("femtools viewer: " + name + " needs " + p.array.length + " coordinates");
    p.array.set(a);
    p.needsUpdate = true;
    g.computeVertexNormals();
    g.computeBoundingSphere();
  };

  Viewer.prototype.setColors = function (name, a) {
    var m = this._mesh(name), attr = colorAttribute({data: a});
    m.userData.own = attr;
    m.geometry.setAttribute("color", attr);
    m.material.vertexColors = true;
    m.material.map = null;
    m.material.color.set("#ffffff");
    m.material.needsUpdate = true;
  };

  Viewer.prototype.setLayer = function (name, layer) {
    var m = this._mesh(name), u = m.userData, attr = layer ? u.layers[layer] : u.own;
    if (layer && !attr) throw new Error("femtools viewer: " + name + " has no layer " + layer);
    if (attr) m.geometry.setAttribute("color", attr); else m.geometry.deleteAttribute("color");
    m.material.vertexColors = !!attr;
    m.material.map = layer ? null : u.map;
    m.material.color.set(attr || u.map ? "#ffffff" : "#c8b4a0");
    m.material.needsUpdate = true;
    this.render();
  };

  Viewer.prototype.setVisible = function (name, on) { this.three.objects[name].visible = !!on; this.render(); };

  Viewer.prototype.viewFromCamera = function (on) {
    if (!this._pin) throw new Error("femtools viewer: the scene has no camera");
    this._fromCamera = !!on;
    this.three.controls.enabled = !on;
    this._resize();
    this.render();
  };

  Viewer.prototype.time = function () { return this._time; };

  // Frame f's positions: mean + sum_j weights[f, j] * targets[j]; its pose x -> R x + t on the object.
  Viewer.prototype.setTime = function (s) {
    var a = this.spec.animation, f = 0;
    if (!a) throw new Error("femtools viewer: the scene has no animation");
    while (f + 1 < a.times.length && a.times[f + 1] <= s) f++;
    this._time = s;
    if (this._slider) this._slider.value = s;
    if (f !== this._frame) {
      this._frame = f;
      var A = this._anim || (this._anim = {mean: decode(a.mean).data, targets: decode(a.targets), weights: decode(a.weights).data});
      var k = A.targets.shape[0], n = A.mean.length, T = A.targets.data, W = A.weights, out = new Float32Array(A.mean);
      for (var j = 0; j < k; j++) {
        var w = W[f * k + j];
        if (w === 0) continue;
        for (var i = 0, o = j * n; i < n; i++) out[i] += w * T[o + i];
      }
      this.setPositions(a.mesh, out);
      if (a.R) {
        var m = this._mesh(a.mesh), R = a.R.slice(9 * f, 9 * f + 9), t = a.t.slice(3 * f, 3 * f + 3);
        m.matrixAutoUpdate = false;
        m.matrix.copy(poseMatrix(R, t));
        m.matrixWorldNeedsUpdate = true;
      }
    }
    this.render();
  };

  Viewer.prototype.play = function () {
    var self = this, a = this.spec.animation, t0 = a.times[0], span = a.times[a.times.length - 1] - t0;
    if (this._playing) return;
    this._playing = true;
    var start = performance.now() / 1000 - (this._time - t0);
    (function step() {
      if (!self._playing) return;
      var s = performance.now() / 1000 - start;
      self.setTime(t0 + (span > 0 ? s % span : 0));
      requestAnimationFrame(step);
    })();
  };

  Viewer.prototype.pause = function () { this._playing = false; };

  function createViewer(container, name) {
    var spec = window.FEMTOOLS_SCENES[name];
    try {
      if (!spec) throw new Error("femtools viewer: no scene " + name + " (viewer/scene_" + name + ".js not loaded)");
      if (!THREE || !THREE.OrbitControls) throw new Error("femtools viewer: three.js did not load");
      var v = new Viewer(container, spec);
      window.femtoolsViewers[name] = v;
      return v;
    } catch (err) {
      container.setAttribute("data-femtools-viewer", "error");
      console.error(err);
      return null;
    }
  }

  window.FemtoolsViewer = {create: createViewer, decode: decode, Viewer: Viewer};
  function init() {
    document.querySelectorAll("[data-femtools-scene]").forEach(function (c) {
      if (!c.hasAttribute("data-femtools-viewer")) createViewer(c, c.getAttribute("data-femtools-scene"));
    });
  }
  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", init); else init();
})();
