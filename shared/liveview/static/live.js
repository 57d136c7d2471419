// The live view: the hand as frames drawn by the server, joint and progress plots from
// server-sent events. No libraries: plain canvas. window.liveview says what was drawn
// (tests read it).
"use strict";
(function () {
  const base = location.pathname.replace(/\/+$/, "");
  const HISTORY_S = 10;
  const state = { frames: 0, frameSeq: 0, frameTime: null, states: 0, lastT: null, error: null };
  window.liveview = state;
  let info = null;
  const points = []; // {t, q, p}
  const el = (id) => document.getElementById(id);
  const colour = (i, n) => `hsl(${Math.round((360 * i) / Math.max(n, 1))},70%,42%)`;

  function setStatus(text, isError) {
    const s = el("status");
    s.textContent = text;
    s.className = isError ? "error" : "";
  }

  async function loadStatus() {
    try {
      const r = await fetch(base + "/status", { cache: "no-store" });
      const body = await r.json();
      if (!r.ok) throw new Error(body.detail || r.statusText);
      if (body.task && (!info || info.task !== body.task || info.joint_names.length !== body.joint_names.length)) {
        info = body;
        points.length = 0;
        el("progress-title").textContent = `${body.progress_name} [${body.progress_unit}]`;
        el("legend").innerHTML = body.joint_names
          .map((n, i) => `<span><i style="background:${colour(i, body.joint_names.length)}"></i>${n}</span>`)
          .join("");
      }
      state.error = body.error;
      const what = body.task ? `${body.title} (${body.task}), hand ${body.hand}` : `hand ${body.hand}`;
      setStatus(`${what}: ${body.states} states received, ${body.frames} frames drawn, ${body.dropped} bad messages dropped` + (body.error ? ` (${body.error})` : ""), !!body.error);
    } catch (e) {
      state.error = String(e.message || e);
      setStatus(`live view unavailable: ${state.error}`, true);
    }
    setTimeout(loadStatus, 2000);
  }

  function listen() {
    const source = new EventSource(base + "/events");
    source.addEventListener("states", (ev) => {
      for (const p of JSON.parse(ev.data)) {
        if (points.length && p.t < points[points.length - 1].t) points.length = 0; // a reset
        points.push(p);
        state.states += 1;
        state.lastT = p.t;
      }
      const oldest = state.lastT - HISTORY_S;
      while (points.length && points[0].t < oldest) points.shift();
      schedule();
    });
  }

  let pending = false;
  function schedule() {
    if (!pending) {
      pending = true;
      requestAnimationFrame(() => {
        pending = false;
        drawJoints();
        drawProgress();
      });
    }
  }

  function axes(ctx, w, h, lo, hi, t0, t1, unit) {
    ctx.clearRect(0, 0, w, h);
    ctx.strokeStyle = "#ddd";
    ctx.fillStyle = "#777";
    ctx.font = "11px sans-serif";
    for (let k = 0; k <= 4; k++) {
      const y = 10 + ((h - 30) * k) / 4;
      ctx.beginPath(); ctx.moveTo(40, y); ctx.lineTo(w - 5, y); ctx.stroke();
      ctx.fillText((hi - ((hi - lo) * k) / 4).toFixed(2), 2, y + 4);
    }
    ctx.fillText(`${t0.toFixed(1)} s`, 40, h - 5);
    ctx.fillText(`${t1.toFixed(1)} s`, w - 45, h - 5);
    if (unit) ctx.fillText(unit, w / 2, h - 5);
  }

  function line(ctx, w, h, lo, hi, t0, t1, value, stroke) {
    const sx = (t) => 40 + ((w - 45) * (t - t0)) / Math.max(t1 - t0, 1e-6);
    const sy = (v) => 10 + ((h - 30) * (hi - v)) / Math.max(hi - lo, 1e-6);
    ctx.strokeStyle = stroke;
    ctx.beginPath();
    let started = false;
    for (const p of points) {
      const v = value(p);
      if (v === null || v === undefined) continue;
      if (started) ctx.lineTo(sx(p.t), sy(v)); else { ctx.moveTo(sx(p.t), sy(v)); started = true; }
    }
    ctx.stroke();
  }

  function span() {
    const t1 = points.length ? points[points.length - 1].t : HISTORY_S;
    return [Math.max(0, t1 - HISTORY_S), Math.max(t1, HISTORY_S)];
  }

  function drawJoints() {
    const c = el("joints"), ctx = c.getContext("2d");
    const [t0, t1] = span();
    let lo = -1.6, hi = 1.6;
    if (info && info.joint_ranges.length) {
      lo = Math.min(...info.joint_ranges.map((r) => r[0]));
      hi = Math.max(...info.joint_ranges.map((r) => r[1]));
    }
    axes(ctx, c.width, c.height, lo, hi, t0, t1, "");
    const n = points.length ? points[points.length - 1].q.length : 0;
    for (let i = 0; i < n; i++) line(ctx, c.width, c.height, lo, hi, t0, t1, (p) => p.q[i], colour(i, n));
  }

  function drawProgress() {
    const c = el("progress"), ctx = c.getContext("2d");
    const [t0, t1] = span();
    const vals = points.map((p) => p.p).filter((v) => v !== null && v !== undefined);
    let lo = vals.length ? Math.min(...vals) : 0, hi = vals.length ? Math.max(...vals) : 1;
    if (hi - lo < 0.05) { lo -= 0.025; hi += 0.025; }
    axes(ctx, c.width, c.height, lo, hi, t0, t1, "");
    line(ctx, c.width, c.height, lo, hi, t0, t1, (p) => p.p, "#c33");
  }

  async function frames() {
    const canvas = el("hand"), ctx = canvas.getContext("2d");
    for (;;) {
      try {
        const r = await fetch(`${base}/frame.jpg?after=${state.frameSeq}`, { cache: "no-store" });
        if (!r.ok) throw new Error((await r.json()).detail || r.statusText);
        const seq = Number(r.headers.get("X-Frame-Seq"));
        const t = Number(r.headers.get("X-State-Time"));
        const image = await createImageBitmap(await r.blob());
        if (canvas.width !== image.width || canvas.height !== image.height) {
          canvas.width = image.width;
          canvas.height = image.height;
        }
        ctx.drawImage(image, 0, 0);
        image.close();
        state.frames += 1;
        state.frameSeq = seq;
        state.frameTime = t;
        el("frame-time").textContent = t.toFixed(2);
        el("frame-seq").textContent = String(seq);
      } catch (e) {
        state.error = String(e.message || e);
        await new Promise((ok) => setTimeout(ok, 1000));
      }
    }
  }

  loadStatus();
  listen();
  frames();
  schedule();
})();
