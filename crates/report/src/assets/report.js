// dualbracket report: map viewer, per-pixel focus surface, WebGL depth mesh. No network.
(function () {
  'use strict';
  var errors = [];
  window.addEventListener('error', function (e) { errors.push(String(e.message)); });
  var D = JSON.parse(document.getElementById('data').textContent);
  var $ = function (id) { return document.getElementById(id); };
  var N = D.n_focus, M = D.n_apertures, S = D.samples;

  function bytes(b64) {
    var s = atob(b64), u = new Uint8Array(s.length);
    for (var i = 0; i < s.length; i++) u[i] = s.charCodeAt(i);
    return u;
  }
  // Turbo colour map (Mikhailov 2019), the same polynomial as the PNG maps.
  function turbo(t) {
    t = Math.min(1, Math.max(0, t));
    function p(c) { return c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5])))); }
    var r = p([0.13572138, 4.6153926, -42.66032258, 132.13108234, -152.94239396, 59.28637943]);
    var g = p([0.09140261, 2.19418839, 4.84296658, -14.18503333, 4.27729857, 2.82956604]);
    var b = p([0.1066733, 12.64194608, -60.58204836, 110.36276771, -89.90310912, 27.34824973]);
    var q = function (v) { return Math.round(Math.min(1, Math.max(0, v)) * 255); };
    return [q(r), q(g), q(b)];
  }
  function css(c) { return 'rgb(' + c[0] + ',' + c[1] + ',' + c[2] + ')'; }
  function fmt(v, d) { return v === null || v === undefined || !isFinite(v) ? '–' : Number(v).toFixed(d); }
  function metres(z) { return !isFinite(z) || z === null ? '–' : z < 1 ? (z * 1000).toFixed(0) + ' mm' : z.toFixed(3) + ' m'; }
  function fnum(a) { return D.f_numbers && D.f_numbers[a] ? 'f/' + D.f_numbers[a].toFixed(1) : 'aperture ' + a; }

  // ---- maps -------------------------------------------------------------------------
  var tabs = $('tabs'), map = $('map');
  D.layers.forEach(function (L, i) {
    var b = document.createElement('button');
    b.textContent = L.label;
    b.onclick = function () { show(i); };
    tabs.appendChild(b);
  });
  function show(i) {
    var L = D.layers[i];
    map.src = L.src;
    map.alt = L.label;
    Array.prototype.forEach.call(tabs.children, function (b, j) { b.className = j === i ? 'on' : ''; });
    var bar = $('bar'), ticks = $('ticks'), unit = $('unit');
    ticks.innerHTML = '';
    unit.textContent = '';
    bar.style.display = 'none';
    var lg = L.legend;
    if (!lg) return;
    if (lg.gradient) {
      bar.style.display = 'block';
      bar.style.background = lg.gradient;
      lg.ticks.forEach(function (t) {
        var s = document.createElement('span');
        s.style.left = (100 * t[0]) + '%';
        if (t[0] <= 0.02) s.style.transform = 'none';
        if (t[0] >= 0.98) s.style.transform = 'translateX(-100%)';
        s.textContent = t[1];
        ticks.appendChild(s);
      });
      unit.textContent = lg.unit;
    } else if (lg.classes) {
      lg.classes.forEach(function (c) {
        var sw = document.createElement('span');
        sw.className = 'cls';
        sw.style.background = c[0];
        unit.appendChild(sw);
        unit.appendChild(document.createTextNode(c[1]));
      });
    }
  }

  // ---- the pixel panel ----------------------------------------------------------------
  var Q = bytes(S.q);
  function value(s, k, a) { return Q[(s * N + k) * M + a] / 255; }
  function sampleAt(x, y) {
    var c = Math.min(S.cols - 1, Math.floor(x / S.stride)), r = Math.min(S.rows - 1, Math.floor(y / S.stride));
    return r * S.cols + c;
  }
  function samplePixel(s) {
    return [(s % S.cols) * S.stride + (S.stride >> 1), Math.floor(s / S.cols) * S.stride + (S.stride >> 1)];
  }
  map.addEventListener('click', function (e) {
    var r = map.getBoundingClientRect();
    var x = Math.floor((e.clientX - r.left) / r.width * D.width);
    var y = Math.floor((e.clientY - r.top) / r.height * D.height);
    select(Math.max(0, Math.min(D.width - 1, x)), Math.max(0, Math.min(D.height - 1, y)));
  });
  var selected = -1;
  function select(x, y) {
    if (!S.cols || !S.rows) return;
    var s = sampleAt(x, y), p = samplePixel(s);
    selected = s;
    var mk = $('marker');
    mk.hidden = false;
    mk.style.left = (100 * (p[0] + 0.5) / D.width) + '%';
    mk.style.top = (100 * (p[1] + 0.5) / D.height) + '%';
    $('pxlabel').textContent = '(' + p[0] + ', ' + p[1] + ')';
    drawSurface(s);
    drawCurves(s);
    info(s, p);
  }
  function drawSurface(s) {
    var cv = $('surface'), g = cv.getContext('2d'), W = cv.width, H = cv.height;
    var L = 70, T = 10, R = 10, B = 34, cw = (W - L - R) / N, ch = (H - T - B) / M;
    g.fillStyle = '#101014';
    g.fillRect(0, 0, W, H);
    for (var a = 0; a < M; a++) {
      for (var k = 0; k < N; k++) {
        g.fillStyle = css(turbo(value(s, k, a)));
        g.fillRect(L + k * cw, T + a * ch, Math.ceil(cw), Math.ceil(ch));
      }
    }
    g.fillStyle = '#ddd';
    g.font = '11px sans-serif';
    g.textAlign = 'right';
    g.textBaseline = 'middle';
    var every = Math.ceil(M / 12);
    for (a = 0; a < M; a += every) g.fillText(fnum(a), L - 6, T + (a + 0.5) * ch);
    g.textAlign = 'center';
    g.textBaseline = 'top';
    var kev = Math.ceil(N / 10);
    for (k = 0; k < N; k += kev) g.fillText(String(k), L + (k + 0.5) * cw, H - B + 4);
    g.fillText('focus step (near → far)', L + (W - L - R) / 2, H - B + 18);
    var fits = S.fits[s];
    for (a = 0; a < M; a++) {
      var mu = fits[a][0];
      if (mu === null) continue;
      g.fillStyle = '#fff';
      g.strokeStyle = '#000';
      g.beginPath();
      g.arc(L + (mu + 0.5) * cw, T + (a + 0.5) * ch, Math.max(2.5, Math.min(5, ch / 3)), 0, 7);
      g.fill();
      g.stroke();
    }
    var d = S.at[s][2];
    if (d !== null) {
      g.strokeStyle = '#fff';
      g.lineWidth = 2;
      g.beginPath();
      g.moveTo(L + (d + 0.5) * cw, T);
      g.lineTo(L + (d + 0.5) * cw, H - B);
      g.stroke();
      g.lineWidth = 1;
    }
  }
  function drawCurves(s) {
    var cv = $('curves'), g = cv.getContext('2d'), W = cv.width, H = cv.height;
    var L = 40, T = 12, R = 10, B = 34;
    var X = function (k) { return L + (k / Math.max(1, N - 1)) * (W - L - R); };
    var Y = function (v) { return H - B - v * (H - T - B); };
    g.fillStyle = '#101014';
    g.fillRect(0, 0, W, H);
    g.strokeStyle = '#444';
    g.strokeRect(L, T, W - L - R, H - T - B);
    g.fillStyle = '#ddd';
    g.font = '11px sans-serif';
    g.textAlign = 'center';
    g.textBaseline = 'top';
    var kev = Math.ceil(N / 10);
    for (var k = 0; k < N; k += kev) g.fillText(String(k), X(k), H - B + 4);
    g.fillText('focus step', L + (W - L - R) / 2, H - B + 18);
    g.textAlign = 'right';
    g.textBaseline = 'middle';
    g.fillText('1', L - 4, Y(1));
    g.fillText('0', L - 4, Y(0));
    var fits = S.fits[s];
    function gauss(f, scale, colour, width) {
      if (f[0] === null || f[1] === null || f[2] === null) return;
      g.strokeStyle = colour;
      g.lineWidth = width;
      g.setLineDash([5, 4]);
      g.beginPath();
      for (var i = 0; i <= 200; i++) {
        var t = (N - 1) * i / 200, v = scale * f[2] * Math.exp(-(t - f[0]) * (t - f[0]) / (2 * f[1] * f[1]));
        if (i) g.lineTo(X(t), Y(Math.min(1.05, v))); else g.moveTo(X(t), Y(Math.min(1.05, v)));
      }
      g.stroke();
      g.setLineDash([]);
    }
    for (var a = 0; a < M; a++) {
      var c = css(turbo(M > 1 ? a / (M - 1) : 0.2));
      g.strokeStyle = c;
      g.lineWidth = 1.5;
      g.beginPath();
      for (k = 0; k < N; k++) { if (k) g.lineTo(X(k), Y(value(s, k, a))); else g.moveTo(X(k), Y(value(s, k, a))); }
      g.stroke();
      gauss(fits[a], 1, c, 1);
    }
    if (fits.length > M) {
      // The dual method's combined curve, on its own scale.
      var comb = [], mx = 0;
      for (k = 0; k < N; k++) {
        var v = 0;
        for (a = 0; a < M; a++) v += D.weights[a] * value(s, k, a);
        comb.push(v);
        mx = Math.max(mx, v);
      }
      g.strokeStyle = '#fff';
      g.lineWidth = 3;
      g.beginPath();
      for (k = 0; k < N; k++) { var y = Y(mx > 0 ? comb[k] / mx : 0); if (k) g.lineTo(X(k), y); else g.moveTo(X(k), y); }
      g.stroke();
      gauss(fits[M], 1, '#fff', 2);
    }
    var at = S.at[s];
    [[at[0], '#999'], [at[2], '#fff']].forEach(function (v) {
      if (v[0] === null) return;
      g.strokeStyle = v[1];
      g.lineWidth = 1.5;
      g.beginPath();
      g.moveTo(X(v[0]), T);
      g.lineTo(X(v[0]), H - B);
      g.stroke();
    });
    g.lineWidth = 1;
  }
  function info(s, p) {
    var at = S.at[s];
    var frame = at[6], k = Math.floor(frame / M), a = frame % M;
    var name = D.frame_names[frame] || ('focus ' + k + ', ' + fnum(a));
    var range = ['in range', 'nearer than the nearest focus', 'beyond the far limit'][at[5]] || '';
    var rows = [
      ['pixel', '(' + p[0] + ', ' + p[1] + ')'],
      ['final depth', fmt(at[2], 2) + ' focus steps' + (at[7] !== null ? ' = ' + metres(at[7]) : '')],
      ['initial / inpainted', fmt(at[0], 2) + ' / ' + fmt(at[1], 2) + ' steps'],
      ['credibility', fmt(at[3], 3) + ' steps (threshold ' + D.credibility_threshold + ')' + (at[4] ? ': unreliable, inpainted' : '')],
      ['range', range],
      ['all-in-focus colour from', name + ' (focus step ' + k + ', ' + fnum(a) + ')']
    ];
    var t = $('pxinfo');
    t.innerHTML = '';
    rows.forEach(function (r) {
      var tr = document.createElement('tr');
      r.forEach(function (c) { var td = document.createElement('td'); td.textContent = c; tr.appendChild(td); });
      t.appendChild(tr);
    });
  }

  // ---- 3D view --------------------------------------------------------------------------
  var glc = $('gl'), gl = null, draw3d = function () {}, triangles = 0;
  try { gl = glc.getContext('webgl', { preserveDrawingBuffer: true, antialias: true }); } catch (e) { gl = null; }
  if (!gl) {
    $('glnote').textContent = 'This browser has no WebGL; the 3D view is off.';
  } else {
    var Me = D.mesh, gw = Me.gw, gh = Me.gh, dep = bytes(Me.depth), ind = bytes(Me.index), col = bytes(Me.rgb);
    // Two geometries: a relief in focus steps (linear in dioptres, like disparity: the
    // thesis's fig. 42) and, when calibrated, the metric pinhole back-projection.
    var K = Me.intrinsics, z = new Float32Array(gw * gh), ok = new Uint8Array(gw * gh);
    function geometry(metric) {
      var pos = new Float32Array(gw * gh * 3);
      for (var gy = 0; gy < gh; gy++) {
        for (var gx = 0; gx < gw; gx++) {
          var i = gy * gw + gx, raw = dep[2 * i] | (dep[2 * i + 1] << 8), ri = ind[2 * i] | (ind[2 * i + 1] << 8);
          if (!raw || !ri) continue;
          var u = Math.min(gx * Me.step, D.width - 1) + 0.5, v = Math.min(gy * Me.step, D.height - 1) + 0.5;
          ok[i] = 1;
          z[i] = (ri - 1) / 1000;
          if (metric) {
            var Z = raw / 1000;
            pos[3 * i] = (u - K[2]) * Z / K[0];
            pos[3 * i + 1] = -(v - K[3]) * Z / K[1];
            pos[3 * i + 2] = -Z;
          } else {
            pos[3 * i] = (u - D.width / 2) / D.width;
            pos[3 * i + 1] = -(v - D.height / 2) / D.width;
            pos[3 * i + 2] = -0.6 * z[i] / Math.max(1, N - 1);
          }
        }
      }
      var lo = [1e30, 1e30, 1e30], hi = [-1e30, -1e30, -1e30], c;
      for (i = 0; i < gw * gh; i++) if (ok[i]) for (c = 0; c < 3; c++) { lo[c] = Math.min(lo[c], pos[3 * i + c]); hi[c] = Math.max(hi[c], pos[3 * i + c]); }
      var centre = [0, 1, 2].map(function (c2) { return (lo[c2] + hi[c2]) / 2; });
      var radius = Math.max(1e-9, Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]) / 2);
      for (i = 0; i < gw * gh; i++) for (c = 0; c < 3; c++) pos[3 * i + c] = (pos[3 * i + c] - centre[c]) / radius;
      return pos;
    }
    var metricMode = false, pos = geometry(false);
    var cols = new Float32Array(gw * gh * 3);
    for (var i = 0; i < gw * gh * 3; i++) cols[i] = col[i] / 255;
    // Two triangles a cell unless a corner has no depth or the cell spans a depth edge
    // (its focus index jumps by more than 1.5 steps).
    var idx = [];
    function edge(a, b, c2, d2) {
      return Math.max(z[a], z[b], z[c2], z[d2]) - Math.min(z[a], z[b], z[c2], z[d2]) > 1.5;
    }
    for (var gy = 0; gy + 1 < gh; gy++) {
      for (var gx = 0; gx + 1 < gw; gx++) {
        var a0 = gy * gw + gx, b0 = a0 + 1, c0 = a0 + gw, d0 = c0 + 1;
        if (!(ok[a0] && ok[b0] && ok[c0] && ok[d0]) || edge(a0, b0, c0, d0)) continue;
        idx.push(a0, c0, b0, b0, c0, d0);
      }
    }
    triangles = idx.length / 3;
    function shader(type, src) {
      var sh = gl.createShader(type);
      gl.shaderSource(sh, src);
      gl.compileShader(sh);
      if (!gl.getShaderParameter(sh, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(sh));
      return sh;
    }
    var prog = gl.createProgram();
    gl.attachShader(prog, shader(gl.VERTEX_SHADER,
      'attribute vec3 p;attribute vec3 c;uniform mat4 m;varying vec3 v;void main(){gl_Position=m*vec4(p,1.0);gl_PointSize=2.0;v=c;}'));
    gl.attachShader(prog, shader(gl.FRAGMENT_SHADER,
      'precision mediump float;varying vec3 v;void main(){gl_FragColor=vec4(v,1.0);}'));
    gl.linkProgram(prog);
    gl.useProgram(prog);
    function buffer(data, attr) {
      var b = gl.createBuffer(), loc = gl.getAttribLocation(prog, attr);
      gl.bindBuffer(gl.ARRAY_BUFFER, b);
      gl.bufferData(gl.ARRAY_BUFFER, data, gl.STATIC_DRAW);
      gl.enableVertexAttribArray(loc);
      gl.vertexAttribPointer(loc, 3, gl.FLOAT, false, 0, 0);
      return b;
    }
    var posBuffer = buffer(pos, 'p');
    buffer(cols, 'c');
    var ib = gl.createBuffer();
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, ib);
    gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, new Uint16Array(idx), gl.STATIC_DRAW);
    var pts = [];
    for (i = 0; i < gw * gh; i++) if (ok[i]) pts.push(i);
    var pb = gl.createBuffer();
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, pb);
    gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, new Uint16Array(pts), gl.STATIC_DRAW);
    var uM = gl.getUniformLocation(prog, 'm');
    var view = { yaw: 0.35, pitch: 0.25, dist: 2.6 };
    function mul(a, b) {
      var o = new Float32Array(16);
      for (var r = 0; r < 4; r++) for (var cc = 0; cc < 4; cc++) {
        var s2 = 0;
        for (var k2 = 0; k2 < 4; k2++) s2 += a[k2 * 4 + r] * b[cc * 4 + k2];
        o[cc * 4 + r] = s2;
      }
      return o;
    }
    draw3d = function () {
      var asp = glc.width / glc.height, f = 1 / Math.tan(0.45), n = 0.05, fa = 20;
      var P = new Float32Array([f / asp, 0, 0, 0, 0, f, 0, 0, 0, 0, (fa + n) / (n - fa), -1, 0, 0, 2 * fa * n / (n - fa), 0]);
      var cy = Math.cos(view.yaw), sy = Math.sin(view.yaw), cp = Math.cos(view.pitch), sp = Math.sin(view.pitch);
      var Ry = new Float32Array([cy, 0, -sy, 0, 0, 1, 0, 0, sy, 0, cy, 0, 0, 0, 0, 1]);
      var Rx = new Float32Array([1, 0, 0, 0, 0, cp, sp, 0, 0, -sp, cp, 0, 0, 0, 0, 1]);
      var Tz = new Float32Array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, -view.dist, 1]);
      gl.uniformMatrix4fv(uM, false, mul(P, mul(Tz, mul(Rx, Ry))));
      gl.viewport(0, 0, glc.width, glc.height);
      gl.clearColor(0.063, 0.063, 0.078, 1);
      gl.enable(gl.DEPTH_TEST);
      gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
      gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, ib);
      if (idx.length) gl.drawElements(gl.TRIANGLES, idx.length, gl.UNSIGNED_SHORT, 0);
      gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, pb);
      if (!idx.length && pts.length) gl.drawElements(gl.POINTS, pts.length, gl.UNSIGNED_SHORT, 0);
    };
    var drag = null;
    glc.addEventListener('mousedown', function (e) { drag = [e.clientX, e.clientY]; });
    window.addEventListener('mouseup', function () { drag = null; });
    window.addEventListener('mousemove', function (e) {
      if (!drag) return;
      view.yaw += (e.clientX - drag[0]) * 0.01;
      view.pitch = Math.max(-1.5, Math.min(1.5, view.pitch + (e.clientY - drag[1]) * 0.01));
      drag = [e.clientX, e.clientY];
      draw3d();
    });
    glc.addEventListener('wheel', function (e) {
      e.preventDefault();
      view.dist = Math.max(0.3, Math.min(12, view.dist * Math.exp(e.deltaY * 0.001)));
      draw3d();
    }, { passive: false });
    glc.addEventListener('dblclick', function () { view = { yaw: 0.35, pitch: 0.25, dist: 2.6 }; draw3d(); });
    function note() {
      $('glnote').textContent = triangles + ' triangles from a ' + gw + ' × ' + gh + ' grid, ' +
        (metricMode ? 'in metres (pinhole camera from focal length and sensor width)' : 'depth in focus steps (near is in front)') + '.';
    }
    if (Me.metric) {
      var tb = document.createElement('button');
      tb.textContent = 'show in metres';
      tb.onclick = function () {
        metricMode = !metricMode;
        tb.textContent = metricMode ? 'show in focus steps' : 'show in metres';
        gl.bindBuffer(gl.ARRAY_BUFFER, posBuffer);
        gl.bufferData(gl.ARRAY_BUFFER, geometry(metricMode), gl.STATIC_DRAW);
        note();
        draw3d();
      };
      $('glnote').parentNode.insertBefore(tb, $('glnote'));
    }
    note();
    draw3d();
  }

  // ---- start, and the self-test the browser tests run ----------------------------------
  show(0);
  function nonBlank(data) {
    var n = 0;
    for (var i = 0; i < data.length; i += 4) if (Math.abs(data[i] - 16) + Math.abs(data[i + 1] - 16) + Math.abs(data[i + 2] - 20) > 24) n++;
    return n;
  }
  if (location.hash === '#selftest') {
    var run = function () {
      var r = map.getBoundingClientRect();
      map.dispatchEvent(new MouseEvent('click', { bubbles: true, clientX: r.left + r.width / 2, clientY: r.top + r.height / 2 }));
      var sc = $('surface'), cc = $('curves');
      var out = {
        errors: errors,
        layers: D.layers.length,
        selected: selected,
        pixel: $('pxlabel').textContent,
        info_rows: $('pxinfo').rows.length,
        surface_nonblank: nonBlank(sc.getContext('2d').getImageData(0, 0, sc.width, sc.height).data),
        curves_nonblank: nonBlank(cc.getContext('2d').getImageData(0, 0, cc.width, cc.height).data),
        webgl: !!gl,
        triangles: triangles,
        gl_nonblank: 0
      };
      if (gl) {
        draw3d();
        var px = new Uint8Array(glc.width * glc.height * 4);
        gl.readPixels(0, 0, glc.width, glc.height, gl.RGBA, gl.UNSIGNED_BYTE, px);
        out.gl_nonblank = nonBlank(px);
      }
      var pre = $('selftest-result');
      pre.textContent = JSON.stringify(out);
      pre.hidden = false;
      window.scrollTo(0, 0);
    };
    if (map.complete && map.naturalWidth) run(); else map.addEventListener('load', run);
  }
})();
