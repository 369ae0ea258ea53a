// hiviz dashboard: hover details, frame selection, live updates over server-sent events.
// Plain JavaScript, no build step; the pages work (less live) without it.

// A revoked token or an expired cookie (a 401, or a page's own URL answering with the login
// page): log in again, back here. Whether it was so.
function shutOut(r) {
  if (r.status !== 401 && !(r.redirected && new URL(r.url).pathname === "/login")) return false;
  location.href = "/login?next=" + encodeURIComponent(location.pathname + location.search);
  return true;
}

// Text (a worker's name is whatever its operator gave) into HTML built as a string.
function esc(x) {
  return String(x).replace(/[&<>"']/g, function (c) {
    return { "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c];
  });
}
(function () {
  "use strict";
  var VIRIDIS = [[68, 1, 84], [71, 44, 122], [59, 81, 139], [44, 113, 142], [33, 144, 141],
                 [39, 173, 129], [92, 200, 99], [170, 220, 50], [253, 231, 37]];
  var PENDING = "#d9dde3";
  var TERMINAL = { finished: 1, failed: 1, cancelled: 1 };

  function color(t) {
    t = Math.min(1, Math.max(0, t)) * (VIRIDIS.length - 1);
    var i = Math.min(Math.floor(t), VIRIDIS.length - 2), u = t - i, a = VIRIDIS[i], b = VIRIDIS[i + 1];
    var hex = "#";
    for (var k = 0; k < 3; k++) {
      var v = Math.round(a[k] + (b[k] - a[k]) * u);
      hex += (v < 16 ? "0" : "") + v.toString(16);
    }
    return hex;
  }
  function $(sel, root) { return (root || document).querySelector(sel); }
  function $all(sel, root) { return Array.prototype.slice.call((root || document).querySelectorAll(sel)); }
  function fmt(x, d) { return Number(x).toFixed(d); }

  function name4(n) { var s = String(n); while (s.length < 4) s = "0" + s; return s; }

  // -- hover / tap details on heatmap cells ------------------------------------------------
  var tip = $("#tip");
  function showTip(rect, x, y) {
    if (!tip) return;
    var d = rect.dataset, html;
    if (d.ms === undefined) {
      html = "<b>window " + esc(d.window) + "</b><br><span class=k>not rendered yet</span>";
    } else if (d.worker !== undefined) {
      html = "<b>window " + esc(d.window) + "</b> &middot; " + fmt(d.ms, 2) + " ms<br>" +
        "<span class=k>worker</span> " + esc(d.worker) + "<br>" +
        "<span class=k>primitives tiled</span> " + esc(d.tiled) + "<br>" +
        "<span class=k>cubes culled</span> " + esc(d.culled) + "<br>" +
        "<span class=k>depth complexity</span> " + fmt(d.depth, 2);
    } else if (d.frames !== undefined) {
      html = "<b>window " + esc(d.window) + "</b> &middot; " + fmt(d.ms, 2) + " ms mean<br>" +
        "<span class=k>over</span> " + esc(d.frames) + " frame" + (d.frames == 1 ? "" : "s");
    } else {
      html = "<b>window " + esc(d.window) + "</b> &middot; " + fmt(d.ms, 2) + " ms<br><span class=k>details when the frame is assembled</span>";
    }
    tip.innerHTML = html;
    tip.style.display = "block";
    var w = tip.offsetWidth, h = tip.offsetHeight;
    tip.style.left = Math.min(window.innerWidth - w - 8, x + 14) + "px";
    tip.style.top = Math.max(8, Math.min(window.innerHeight - h - 8, y + 14)) + "px";
    $all(".heatmap rect.hot").forEach(function (r) { r.classList.remove("hot"); });
    rect.classList.add("hot");
  }
  function hideTip() {
    if (tip) tip.style.display = "none";
    $all(".heatmap rect.hot").forEach(function (r) { r.classList.remove("hot"); });
  }
  document.addEventListener("mousemove", function (e) {
    var r = e.target.closest ? e.target.closest(".heatmap rect.cell") : null;
    if (r) showTip(r, e.clientX, e.clientY); else hideTip();
  });
  document.addEventListener("click", function (e) {  // phones: tap a cell
    var r = e.target.closest ? e.target.closest(".heatmap rect.cell") : null;
    if (r) showTip(r, e.clientX, e.clientY);
  });
  // Keyboard: a heatmap is one tab stop; the arrow keys move between its windows (Escape hides).
  // Delegated, like the pointer's: the live job page replaces its figures as frames assemble.
  document.addEventListener("keydown", function (e) {
    var svg = e.target.closest ? e.target.closest("svg.heatmap") : null;
    if (!svg) return;
    var cells = $all("rect.cell", svg);
    if (!cells.length) return;
    if (e.key === "Escape") { hideTip(); return; }
    var y0 = cells[0].getAttribute("y"), cols = cells.filter(function (c) { return c.getAttribute("y") === y0; }).length;
    var step = { ArrowRight: 1, ArrowLeft: -1, ArrowDown: cols, ArrowUp: -cols }[e.key];
    if (step === undefined) return;
    e.preventDefault();
    var cur = cells.indexOf(svg.querySelector("rect.cell.hot"));
    var next = cur < 0 ? 0 : Math.max(0, Math.min(cells.length - 1, cur + step));
    var b = cells[next].getBoundingClientRect();
    showTip(cells[next], b.left + b.width / 2, b.top + b.height / 2);
  });
  document.addEventListener("focusout", function (e) {
    if (e.target.matches && e.target.matches("svg.heatmap")) hideTip();
  });
  function prepareHeatmaps(root) {
    $all("svg.heatmap", root).forEach(function (svg) {
      svg.setAttribute("tabindex", "0");
      svg.setAttribute("aria-label", (svg.getAttribute("aria-label") || "") + "; arrow keys: window details");
    });
    // Native <title> tooltips would double ours.
    $all(".heatmap rect.cell title", root).forEach(function (t) { t.parentNode.setAttribute("aria-label", t.textContent); t.remove(); });
  }
  prepareHeatmaps(document);

  // -- the job page ------------------------------------------------------------------------
  var dataEl = $("#hiviz-job");
  if (!dataEl) return initLists();
  var job = JSON.parse(dataEl.textContent);
  var heat = $("#heatmap");
  var records = job.records || {};      // frame -> window -> details (assembled frames)
  var live = {};                        // frame -> window -> {ms, worker} from events
  var assembled = {};
  job.assembled.forEach(function (f) { assembled[f] = true; });
  var vmax = job.vmax || 0;
  var selected = job.selected;
  var received = 0, seen = 0;

  var scaleMode = "frame";
  function windowIndex(key) { return String(parseInt(String(key).replace(/^w/, ""), 10)); }
  function frameMax(f) {
    var m = 0, full = cellsOf(f), part = live[String(f)] || {};
    Object.keys(full).forEach(function (k) { m = Math.max(m, full[k].ms); });
    Object.keys(part).forEach(function (k) { m = Math.max(m, part[k].ms); });
    return m;
  }
  function scaleMax() { return scaleMode === "frame" ? frameMax(selected) : vmax; }
  $all("[data-scale]").forEach(function (b) {
    b.addEventListener("click", function () {
      scaleMode = b.dataset.scale;
      $all("[data-scale]").forEach(function (o) { o.classList.toggle("on", o === b); });
      paint();
    });
  });
  function cellsOf(f) { return records[String(f)] || {}; }
  function liveOf(f) { return live[String(f)] || (live[String(f)] = {}); }

  function paint() {
    var full = cellsOf(selected), partial = live[String(selected)] || {}, top = scaleMax();
    $all("rect.cell", heat).forEach(function (rect) {
      var w = rect.dataset.window, d = full[w] || full[Number(w)], p = partial[w];
      var keys = ["ms", "worker", "tiled", "culled", "depth"];
      keys.forEach(function (k) { delete rect.dataset[k]; });
      if (d) {
        keys.forEach(function (k) { rect.dataset[k] = d[k]; });
      } else if (p) {
        rect.dataset.ms = p.ms;
      }
      var ms = rect.dataset.ms;
      rect.setAttribute("fill", ms === undefined ? PENDING : color(top > 0 ? ms / top : 0));
      rect.classList.toggle("done", ms !== undefined);
    });
    heat.dataset.frame = selected;
    $("#heatmap-frame").textContent = selected;
    var vm = $("#heatmap-vmax");
    if (vm) vm.textContent = fmt(top, 2) + " ms";
  }

  function frameUrl(pattern, f) { return pattern.replace("NAME", name4(f)); }

  function showImages() {
    var p = $("#sel-preview"), w = $("#sel-work");
    var cap = p && p.parentNode.querySelector("figcaption");
    if (cap) cap.textContent = "frame " + selected;
    if (assembled[selected]) {
      if (p) p.src = frameUrl(job.preview, selected);
      if (w && job.has_work) w.src = frameUrl(job.work, selected);
    } else {
      if (p) p.removeAttribute("src");
      if (w) w.removeAttribute("src");
    }
  }

  function loadFrame(f) {
    if (!job.api || !assembled[f] || records[String(f)]) return Promise.resolve();
    return fetch(job.api + "/windows/" + f + ".json", { credentials: "same-origin" })
      .then(function (r) { return r.ok ? r.json() : []; })
      .then(function (list) {
        var out = {};
        list.forEach(function (r) {
          var c = r.counters || {}, area = Math.max(1, r.rect[2] * r.rect[3]);
          out[r.window] = { ms: r.render_ms, worker: r.worker || "",
            tiled: c.prims_tiled || 0, culled: (c.nodes_culled_frustum || 0) + (c.nodes_culled_occlusion || 0),
            depth: Math.round(1000 * (c.work_total ?? c.samples_traversed ?? 0) / area) / 1000 };
          vmax = Math.max(vmax, r.render_ms);
        });
        records[String(f)] = out;
      });
  }

  function select(f) {
    selected = f;
    $all("#strip .frame").forEach(function (b) { b.classList.toggle("sel", Number(b.dataset.frame) === f); });
    showImages();
    loadFrame(f).then(paint);
    paint();
    if (history.replaceState && job.api) history.replaceState(null, "", "?frame=" + f);
  }
  $all("#strip .frame").forEach(function (b) {
    b.addEventListener("click", function () { select(Number(b.dataset.frame)); });
  });

  // -- controls ----------------------------------------------------------------------------
  function showControls(state) {
    $all("#controls button[data-verb]").forEach(function (b) {
      b.hidden = b.dataset.when.split(" ").indexOf(state) < 0;
    });
  }
  $all("#controls button[data-verb]").forEach(function (b) {
    b.addEventListener("click", function () {
      if (b.dataset.confirm && !window.confirm(b.dataset.confirm)) return;
      b.disabled = true;
      fetch(job.api + "/" + b.dataset.verb, { method: "POST", credentials: "same-origin",
        headers: { "X-Hiviz-Dashboard": "1" } })
        .then(function (r) { return r.json(); })
        .then(function (body) {
          if (!body.state) { alert(body.detail); return; }
          setState(body.state, body.detail || "");
          // Retried or resumed from a page without a live stream: load it live.
          if (!TERMINAL[body.state] && (!es || replay)) setTimeout(function () { location.reload(); }, 300);
        })
        .finally(function () { b.disabled = false; });
    });
  });

  function setState(state, reason) {
    job.state = state;
    var el = $("#job-state");
    el.textContent = state;
    el.className = "state state-" + state;
    showControls(state);
    if (reason !== undefined && $("#job-reason")) $("#job-reason").textContent = reason;
  }
  showControls(job.state);

  // -- live: the job's event stream --------------------------------------------------------
  var doneCount = Number(($("#windows-done") || {}).textContent || 0);
  var total = Number(($("#windows-total") || {}).textContent || 1);
  function progress() {
    if ($("#windows-done")) $("#windows-done").textContent = doneCount;
    if ($("#job-bar")) $("#job-bar").style.width = (100 * doneCount / Math.max(1, total)).toFixed(1) + "%";
    if ($("#frames-done")) $("#frames-done").textContent = Object.keys(assembled).length;
  }
  function stripBar(f) {
    var b = $('#strip .frame[data-frame="' + f + '"]');
    if (!b) return;
    var n = Object.keys(liveOf(f)).length;
    b.querySelector(".bar i").style.width = (assembled[f] ? 100 : 100 * n / job.windows_per_frame).toFixed(1) + "%";
    if (assembled[f] && !b.querySelector("img")) {
      var img = document.createElement("img");
      img.src = frameUrl(job.preview, f);
      img.alt = "frame " + f;
      b.querySelector(".thumb").appendChild(img);
      b.classList.add("done");
    }
  }

  // The totals, the whole-shot heatmap, the charts and the timeline cover the assembled frames:
  // the server draws them, so after a frame is assembled the page fetches itself and swaps
  // those parts in (data-live), at most once every few seconds and one fetch at a time; a frame
  // assembled during a fetch gets another one after it.
  var figuresBusy = false, figuresDue = null, figuresDirty = false, figuresLast = 0, FIGURES_EVERY_MS = 2500;
  function refreshFiguresSoon() {
    if (figuresBusy) { figuresDirty = true; return; }
    if (figuresDue) return;
    figuresDue = setTimeout(refreshFigures, Math.max(0, figuresLast + FIGURES_EVERY_MS - Date.now()));
  }
  function swapLive(el, fresh) {
    // A heatmap holding the keyboard focus gets it back, on the same window.
    var focused = el.contains(document.activeElement) ? document.activeElement.id : null;
    var hot = focused && el.querySelector("rect.cell.hot");
    var hotWindow = hot ? hot.dataset.window : null;
    el.innerHTML = fresh.innerHTML;
    prepareHeatmaps(el);
    if (!focused) return;
    var svg = document.getElementById(focused);
    if (!svg) return;
    svg.focus({ preventScroll: true });
    var cell = hotWindow === null ? null : svg.querySelector('rect.cell[data-window="' + hotWindow + '"]');
    if (cell) { var b = cell.getBoundingClientRect(); showTip(cell, b.left + b.width / 2, b.top + b.height / 2); }
  }
  function refreshFigures() {
    figuresDue = null;
    if (TERMINAL[job.state]) return;
    figuresBusy = true;
    figuresDirty = false;
    figuresLast = Date.now();
    fetch(location.pathname + "?frame=" + selected, { credentials: "same-origin" })
      .then(function (r) { return shutOut(r) || !r.ok ? null : r.text(); })
      .then(function (html) {
        if (!html) return;
        var fresh = new DOMParser().parseFromString(html, "text/html");
        $all("[data-live]").forEach(function (el) {
          var now = fresh.querySelector('[data-live="' + el.dataset.live + '"]');
          if (now) swapLive(el, now);
        });
        var data = fresh.getElementById("hiviz-job");
        if (data) vmax = Math.max(vmax, JSON.parse(data.textContent).vmax || 0);
        document.body.dataset.figuresRefreshed = Number(document.body.dataset.figuresRefreshed || 0) + 1;
      })
      .catch(function () { figuresDirty = true; })  // offline for a moment: try again later
      .finally(function () {
        figuresBusy = false;
        if (figuresDirty) refreshFiguresSoon();
      });
  }

  var es = null;
  // A failed or cancelled job's stream is replayed once: its windows rendered in frames never
  // assembled are in no timing file, only in its events.
  var replay = Boolean(job.api) && (job.state === "failed" || job.state === "cancelled");
  if (job.api && (!TERMINAL[job.state] || replay) && window.EventSource) {
    es = new EventSource(job.api + "/events");
    document.body.dataset.sse = "open";
    es.addEventListener("window", function (e) {
      var d = JSON.parse(e.data), slot = liveOf(d.frame), wi = windowIndex(d.window);
      received++;
      document.body.dataset.eventsReceived = received;
      if (!slot[wi]) {
        slot[wi] = { ms: d.ms, worker: d.worker };
        // The stream replays the job's history first: count distinct windows, never twice.
        seen++;
        doneCount = Math.max(doneCount, Math.min(total, seen));
      }
      vmax = Math.max(vmax, d.ms || 0);
      stripBar(d.frame);
      if (d.frame === selected) paint();
      progress();
    });
    es.addEventListener("frame", function (e) {
      var d = JSON.parse(e.data);
      received++;
      // The stream replays the job's history first: the page already shows those frames.
      var isNew = !assembled[d.frame];
      assembled[d.frame] = true;
      stripBar(d.frame);
      progress();
      if (d.frame === selected) loadFrame(d.frame).then(function () { paint(); showImages(); });
      if (isNew && !replay) refreshFiguresSoon();
    });
    es.addEventListener("job", function (e) {
      var d = JSON.parse(e.data);
      received++;
      document.body.dataset.eventsReceived = received;
      if (replay) return;  // history: the page already shows the job's last state
      if (!TERMINAL[d.state]) { setState(d.state, d.reason); return; }
      // A terminal state in the replayed history may be an old one (a job failed, then retried):
      // only the job's current state ends the page's following.
      fetch(job.api, { credentials: "same-origin" }).then(function (r) { return r.ok ? r.json() : null; })
        .then(function (body) {
          if (!body || !TERMINAL[body.state]) return;
          setState(body.state, body.reason);
          es.close();
          document.body.dataset.sse = "closed";
          // The finished page has the timeline, charts and totals: load it.
          setTimeout(function () { location.reload(); }, 600);
        });
    });
    // The ETA and the window count from the job itself, every few seconds (the stream has no ETA).
    var poll = replay ? null : setInterval(function () {
      fetch(job.api, { credentials: "same-origin" }).then(function (r) {
        return shutOut(r) || !r.ok ? null : r.json();
      })
        .then(function (body) {
          if (!body) return;
          if (TERMINAL[body.state]) { clearInterval(poll); return; }
          doneCount = Math.max(doneCount, body.progress.windows_done);
          progress();
          var eta = $("#eta");
          if (eta) eta.textContent = body.eta_seconds == null ? "" : "ETA " + fmt(body.eta_seconds, 1) + " s";
        });
    }, 3000);
    es.onerror = function () {
      if (replay) {  // the server ends a finished job's stream once its history is sent
        es.close();
        document.body.dataset.sse = "closed";
        return;
      }
      document.body.dataset.sse = "retrying";
      // EventSource hides the status: ask the job itself whether we are still let in.
      fetch(job.api, { credentials: "same-origin" }).then(shutOut);
    };
  }
  paint();

  function initLists() {}
})();

// -- jobs and workers lists: refresh from the JSON API every few seconds -------------------
(function () {
  "use strict";
  var page = document.body.dataset.page;
  function toLogin(r) { return shutOut(r) || !r.ok ? null : r.json(); }
  var filter = new URLSearchParams(location.search).get("state");
  function refreshJobs() {
    // The same query as the page's own list (api/app/routers/dashboard.py: 200 newest).
    fetch("/v1/jobs?limit=200" + (filter ? "&state=" + encodeURIComponent(filter) : ""),
          { credentials: "same-origin" }).then(toLogin)
      .then(function (body) {
        if (!body) return;
        // A new job, or one that left the page's state filter: the server renders the list.
        var want = body.jobs.map(function (j) { return j.id; }).sort().join(",");
        var have = Array.prototype.map.call(document.querySelectorAll("tr[data-job]"),
          function (row) { return row.dataset.job; }).sort().join(",");
        if (want !== have) { location.reload(); return; }
        body.jobs.forEach(function (j) {
          var row = document.querySelector('tr[data-job="' + j.id + '"]');
          if (!row) return;
          var st = row.querySelector(".state");
          st.textContent = j.state; st.className = "state state-" + j.state;
          row.querySelector(".bar i").style.width = (100 * j.fraction).toFixed(1) + "%";
          row.querySelector(".pct").textContent = Math.round(100 * j.fraction) + "%";
        });
      });
  }
  function refreshWorkers() {
    fetch("/v1/workers", { credentials: "same-origin" }).then(toLogin)
      .then(function (body) {
        if (!body) return;
        var tbody = document.querySelector("#workers tbody");
        if (!tbody) return;
        tbody.innerHTML = "";
        body.workers.forEach(function (w) {
          var tr = document.createElement("tr");
          var job = w.job ? '<a class="mono" href="/jobs/' + encodeURIComponent(w.job) + '">' + esc(w.job.slice(0, 12)) + "</a> " + esc(w.task || "") : (w.busy ? "another tenant's job" : "");
          var st = w.silent ? '<span class="state state-failed" title="no heartbeat: likely gone">silent</span>'
            : w.busy ? '<span class="state state-running">busy</span>' : '<span class="state">idle</span>';
          tr.innerHTML = "<td class=mono></td><td class=wide></td><td>" + st +
            "</td><td>" + job + '</td><td><div class="bar"><i style="width:' + (100 * (w.load || 0)).toFixed(0) + '%"></i></div></td><td>' +
            w.heartbeat_age_s.toFixed(1) + " s ago</td>";
          tr.children[0].textContent = w.name; tr.children[1].textContent = w.host;
          tbody.appendChild(tr);
        });
        if (!body.workers.length) tbody.innerHTML = '<tr><td colspan=6 class="empty">no live workers</td></tr>';
      });
  }
  if (page === "jobs") setInterval(refreshJobs, 3000);
  if (page === "workers") setInterval(refreshWorkers, 3000);
})();
