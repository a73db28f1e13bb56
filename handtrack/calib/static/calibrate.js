// handtrack click page: label the 21 markers of the calibration frame.
// Plain script, no build step. Every request carries the page token.
"use strict";

(function () {
  const token = document.body.dataset.token;
  const SNAP_PX = 12; // image pixels: a click this close to a blob snaps to its centre
  // Hand diagram positions (SVG units) of the 21 markers, back of a right hand, fingers up.
  const DIAGRAM = [[110, 222], [85, 189], [69, 145], [60, 114], [53, 91], [91, 128], [81, 87], [76, 62],
    [71, 42], [110, 124], [110, 76], [110, 46], [110, 24], [127, 132], [136, 88], [142, 60], [147, 39],
    [142, 142], [156, 112], [165, 93], [173, 77]];
  const CHAIN_COLOUR = { wrist: "#ffffff", thumb: "#ff5a36", index: "#ffd400", middle: "#3ddc84",
    ring: "#36c5ff", little: "#d36bff" };

  const el = (id) => document.getElementById(id);
  const canvas = el("frame");
  const ctx = canvas.getContext("2d");
  let state = null;          // from /api/state
  let image = null;
  let scale = 1;
  let labels = [];           // 21 × null | {u, v, depth_mm, snapped}
  let current = 0;           // marker being asked for, -1 when all are labelled
  const history = [];        // undo stack: {items: [[index, previous]]}
  let chainOf = [];

  function withToken(path) {
    return path + (path.includes("?") ? "&" : "?") + "t=" + encodeURIComponent(token);
  }

  async function call(path, body) {
    const opts = { headers: { "X-Handtrack-Token": token } };
    if (body !== undefined) {
      opts.method = "POST";
      opts.headers["Content-Type"] = "application/json";
      opts.body = JSON.stringify(body);
    }
    const resp = await fetch(withToken(path), opts);
    let data = {};
    try { data = await resp.json(); } catch (e) { data = { error: "unexpected answer (" + resp.status + ")" }; }
    if (!resp.ok && !data.error) data.error = "request failed (" + resp.status + ")";
    return data;
  }

  function status(text, ok) {
    const s = el("status");
    s.textContent = text || "";
    s.className = ok ? "ok" : "";
  }

  function colour(i) { return CHAIN_COLOUR[chainOf[i]]; }

  function nextUnlabelled(from) {
    for (let k = 0; k < 21; k++) {
      const i = (from + k) % 21;
      if (!labels[i]) return i;
    }
    return -1;
  }

  // ---- drawing ---------------------------------------------------------------
  function draw() {
    if (!image) return;
    ctx.drawImage(image, 0, 0, canvas.width, canvas.height);
    const toC = (u, v) => [(u + 0.5) * scale, (v + 0.5) * scale];
    ctx.lineWidth = 1.5;
    for (const b of state.blobs) {
      const [x, y] = toC(b.u, b.v);
      ctx.strokeStyle = "rgba(255,230,0,0.9)";
      ctx.beginPath(); ctx.arc(x, y, 7 * Math.max(1, scale / 1.5), 0, 2 * Math.PI); ctx.stroke();
    }
    // chain lines
    ctx.lineWidth = 2;
    for (const [name, idx] of Object.entries(state.chains)) {
      const pts = [0].concat(idx).map((i) => labels[i]);
      ctx.strokeStyle = CHAIN_COLOUR[name];
      for (let k = 1; k < pts.length; k++) {
        if (!pts[k - 1] || !pts[k]) continue;
        const [x0, y0] = toC(pts[k - 1].u, pts[k - 1].v);
        const [x1, y1] = toC(pts[k].u, pts[k].v);
        ctx.beginPath(); ctx.moveTo(x0, y0); ctx.lineTo(x1, y1); ctx.stroke();
      }
    }
    ctx.font = "11px sans-serif";
    labels.forEach((p, i) => {
      if (!p) return;
      const [x, y] = toC(p.u, p.v);
      ctx.fillStyle = colour(i);
      ctx.strokeStyle = "#000";
      ctx.beginPath(); ctx.arc(x, y, 4, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
      ctx.fillStyle = p.depth_mm === null ? "#ff3030" : "#ffffff";
      ctx.fillText(String(i) + (p.depth_mm === null ? " no depth!" : ""), x + 6, y - 5);
    });
  }

  function renderList() {
    const list = el("list");
    list.textContent = "";
    state.markers.forEach((name, i) => {
      const li = document.createElement("li");
      const p = labels[i];
      li.dataset.index = String(i);
      let val = "—";
      if (p) {
        val = "(" + p.u.toFixed(1) + ", " + p.v.toFixed(1) + ") ";
        val += p.depth_mm === undefined ? "…" : (p.depth_mm === null ? "⚠ no depth" : Math.round(p.depth_mm) + " mm");
        if (!p.snapped) val += " (not on a blob)";
      }
      if (p && p.depth_mm === null) li.className = "nodepth";
      if (i === current) li.classList.add("current");
      const b = document.createElement("span"); b.textContent = name + " ";
      const v = document.createElement("span"); v.className = "val"; v.textContent = val;
      li.append(b, v);
      li.addEventListener("click", () => select(i));
      list.append(li);
    });
    el("current-name").textContent = current >= 0 ? state.markers[current] : "all done — check and save";
    const dots = el("diagram-dots");
    dots.textContent = "";
    DIAGRAM.forEach(([x, y], i) => {
      const c = document.createElementNS("http://www.w3.org/2000/svg", "circle");
      c.setAttribute("cx", x); c.setAttribute("cy", y);
      c.setAttribute("r", i === current ? 7 : 4.5);
      c.setAttribute("fill", labels[i] ? colour(i) : "#ffffff");
      c.setAttribute("stroke", i === current ? "#c00000" : "#234");
      c.setAttribute("stroke-width", i === current ? 3 : 1.2);
      c.dataset.index = String(i);
      const t = document.createElementNS("http://www.w3.org/2000/svg", "title");
      t.textContent = state.markers[i];
      c.append(t);
      c.addEventListener("click", () => select(i));
      dots.append(c);
    });
    const left = handedness() === "left";
    el("diagram-hand").setAttribute("transform", left ? "translate(220,0) scale(-1,1)" : "");
    el("diagram-caption").textContent = "back of the " + (left ? "left" : "right") + " hand";
    el("save").disabled = labels.some((p) => !p);
    draw();
  }

  function handedness() {
    const v = el("hand").value;
    if (v) return v;
    return state && state.hand ? state.hand : "right";
  }

  // ---- labelling -------------------------------------------------------------
  function select(i) {
    current = i;
    el("preview").hidden = true;
    status("Click " + state.markers[i] + " in the picture.");
    renderList();
  }

  async function fetchDepth(i) {
    const p = labels[i];
    const d = await call("/api/depth?u=" + p.u + "&v=" + p.v);
    if (labels[i] === p) {
      p.depth_mm = d.depth_mm === undefined ? null : d.depth_mm;
      if (p.depth_mm === null) status("No depth reading under " + state.markers[i] + ": calibration needs one.");
      renderList();
    }
  }

  function assign(items) {
    // items: [[index, label]] applied as one undo step
    history.push({ items: items.map(([i]) => [i, labels[i]]) });
    for (const [i, p] of items) labels[i] = p;
    for (const [i] of items) fetchDepth(i);
  }

  canvas.addEventListener("click", (ev) => {
    if (current < 0) { status("All markers are labelled. Click a name in the list to re-click it."); return; }
    const r = canvas.getBoundingClientRect();
    const u = (ev.clientX - r.left) * (state.image_size[0] / r.width) - 0.5;
    const v = (ev.clientY - r.top) * (state.image_size[1] / r.height) - 0.5;
    let best = null, bestD = SNAP_PX;
    for (const b of state.blobs) {
      const d = Math.hypot(b.u - u, b.v - v);
      if (d <= bestD) { best = b; bestD = d; }
    }
    const p = best ? { u: best.u, v: best.v, snapped: true } : { u: u, v: v, snapped: false };
    const other = labels.findIndex((q, j) => q && j !== current && Math.hypot(q.u - p.u, q.v - p.v) < 1);
    if (other >= 0) {
      status("That blob is already " + state.markers[other] + ". Undo, or re-click " + state.markers[other] + " first.");
      return;
    }
    const i = current;
    assign([[i, p]]);
    status(best ? "" : "No blob there: the raw click is used for " + state.markers[i] + ".");
    current = nextUnlabelled(i + 1);
    el("preview").hidden = true;
    renderList();
  });

  el("undo").addEventListener("click", undo);
  document.addEventListener("keydown", (ev) => {
    if ((ev.ctrlKey || ev.metaKey) && ev.key === "z") { ev.preventDefault(); undo(); }
  });
  function undo() {
    const h = history.pop();
    if (!h) { status("Nothing to undo."); return; }
    for (const [i, prev] of h.items) labels[i] = prev;
    current = h.items[0][0];
    el("preview").hidden = true;
    status("Undone: click " + state.markers[current] + " again.");
    renderList();
  }

  el("clear").addEventListener("click", () => {
    assign(labels.map((p, i) => [i, null]).filter(([i]) => labels[i]));
    current = 0;
    el("preview").hidden = true;
    renderList();
  });

  el("hand").addEventListener("change", renderList);

  el("autolabel").addEventListener("click", async () => {
    status("Labelling automatically…", true);
    const r = await call("/api/autolabel", {});
    if (r.error) { status("Auto-label: " + r.error); return; }
    assign(r.pixels.map((p, i) => [i, { u: p[0], v: p[1], snapped: true }]));
    el("hand").value = r.handedness;
    current = -1;
    status("Auto-labelled a " + r.handedness + " hand: check every marker, re-click any that is wrong.", true);
    renderList();
  });

  function body() {
    return { pixels: labels.map((p) => (p ? [p.u, p.v] : null)), handedness: el("hand").value || null };
  }

  el("save").addEventListener("click", async () => {
    status("Computing…", true);
    const r = await call("/api/preview", body());
    if (r.error) { status(r.error); return; }
    status("");
    el("preview-hand").textContent = "Hand: " + r.handedness;
    const tb = el("lengths").querySelector("tbody");
    tb.textContent = "";
    for (const [chain, ls] of Object.entries(r.link_lengths_mm)) {
      const tr = document.createElement("tr");
      for (const cell of [chain].concat(ls.map((x) => x.toFixed(1)))) {
        const td = document.createElement("td"); td.textContent = cell; tr.append(td);
      }
      tb.append(tr);
    }
    el("preview-rms").textContent = "Hand-model fit: " + r.ik_rms_mm.toFixed(2) + " mm RMS";
    const radii = Object.entries(r.finger_radii_mm).map(([chain, rs]) => chain + " " + rs.map(
      (x, k) => x.toFixed(1) + (r.finger_radii_measured[chain][k] ? "" : "*")).join(" / "));
    el("preview-surface").textContent = "Finger radii (mm, * = fall-back): " + radii.join("; ") +
      ". Palm half thickness " + r.palm_half_thickness_mm.toFixed(1) + " mm" +
      (r.palm_measured ? "." : " (fall-back).");
    const ul = el("warnings");
    ul.textContent = "";
    const ws = r.warnings.length ? r.warnings : ["No warnings."];
    for (const w of ws) { const li = document.createElement("li"); li.textContent = w; ul.append(li); }
    el("preview").hidden = false;
  });

  el("back").addEventListener("click", () => { el("preview").hidden = true; });

  el("confirm").addEventListener("click", async () => {
    const r = await call("/api/save", body());
    if (r.error) { status(r.error); return; }
    el("preview").hidden = true;
    for (const id of ["undo", "autolabel", "clear", "save", "confirm"]) el(id).disabled = true;
    status("Saved " + r.saved + ". You can close this tab.", true);
    document.body.dataset.saved = "1";
  });

  // ---- start -----------------------------------------------------------------
  async function start() {
    state = await call("/api/state");
    if (state.error) { status(state.error); return; }
    chainOf = new Array(21).fill("wrist");
    for (const [name, idx] of Object.entries(state.chains)) for (const i of idx) chainOf[i] = name;
    labels = new Array(21).fill(null);
    if (state.hand) el("hand").value = state.hand;
    el("autolabel").disabled = !state.can_autolabel;
    el("source").textContent = state.source + ", frame " + state.frame_index;
    const [w, h] = state.image_size;
    scale = Math.max(1, Math.min(2, (window.innerWidth - 460) / w));
    canvas.width = Math.round(w * scale);
    canvas.height = Math.round(h * scale);
    image = new Image();
    image.onload = () => { document.body.dataset.ready = "1"; renderList(); };
    image.src = withToken("/frame.png");
    renderList();
    status("Click WRIST in the picture.", true);
  }
  start();
})();
