/* PSFA dashboard: live job progress, cancel/retry, uploads with progress, animate. Plain JS, no build.
   Talks to the /v1 API with the session cookie; unsafe requests carry the X-CSRF-Token header. */
(function () {
  "use strict";

  var POLL_MS = 1000;
  var TERMINAL = { succeeded: true, failed: true, canceled: true };
  var meta = document.querySelector('meta[name="csrf-token"]');
  var CSRF = meta ? meta.getAttribute("content") : "";
  var BASE = document.body.getAttribute("data-base") || "";
  var AREA = document.body.getAttribute("data-area") || "";
  var watching = {};

  function problemText(data, fallback) {
    if (data && (data.detail || data.title)) return (data.code ? data.code + ": " : "") + (data.detail || data.title);
    return fallback;
  }

  function api(method, url, body) {
    var opts = { method: method, credentials: "same-origin", headers: { Accept: "application/json" } };
    if (method !== "GET") opts.headers["X-CSRF-Token"] = CSRF;
    if (body !== undefined) {
      opts.headers["Content-Type"] = "application/json";
      opts.body = JSON.stringify(body);
    }
    return fetch(url, opts).then(function (r) {
      return r.text().then(function (text) {
        var data = null;
        try { data = text ? JSON.parse(text) : null; } catch (e) { data = null; }
        if (!r.ok) {
          var err = new Error(problemText(data, r.status + " " + r.statusText));
          err.status = r.status;
          throw err;
        }
        return data;
      });
    });
  }

  /* XMLHttpRequest for multipart uploads: fetch cannot report upload progress. */
  function upload(url, formData, onProgress) {
    return new Promise(function (resolve, reject) {
      var xhr = new XMLHttpRequest();
      xhr.open("POST", url);
      xhr.setRequestHeader("X-CSRF-Token", CSRF);
      xhr.setRequestHeader("Accept", "application/json");
      xhr.upload.onprogress = function (ev) {
        if (ev.lengthComputable) onProgress(ev.loaded, ev.total);
      };
      xhr.onload = function () {
        var data = null;
        try { data = JSON.parse(xhr.responseText); } catch (e) { data = null; }
        if (xhr.status >= 200 && xhr.status < 300) resolve(data);
        else reject(new Error(problemText(data, xhr.status + " " + xhr.statusText)));
      };
      xhr.onerror = function () { reject(new Error("the upload failed (network error)")); };
      xhr.send(formData);
    });
  }

  function notice(text, link) {
    var el = document.getElementById("notice");
    if (!el) return;
    el.textContent = text;
    if (link) {
      var a = document.createElement("a");
      a.href = link.href;
      a.textContent = link.text;
      el.appendChild(document.createTextNode(" "));
      el.appendChild(a);
    }
  }

  function mb(n) { return (n / 1048576).toFixed(1) + " MB"; }

  /* ---- jobs ------------------------------------------------------------------------------- */
  function jobElements(id) {
    return Array.prototype.filter.call(document.querySelectorAll("[data-job]"), function (el) {
      return el.getAttribute("data-job") === id;
    });
  }

  function errorText(job) {
    if (!job.error || !(job.status === "failed" || job.status === "canceled")) return "";
    return (job.error.code || job.error.type || "error") + ": " + (job.error.detail || job.error.title || "");
  }

  function fillDownloads(span, job) {
    if (!span || job.status !== "succeeded" || span.children.length) return;
    var links = [];
    var arts = (job.urls && job.urls.artifacts) || {};
    Object.keys(arts).forEach(function (fmt) { links.push([fmt, arts[fmt]]); });
    if (job.output && job.output.preview_url) links.push(["preview", job.output.preview_url]);
    links.forEach(function (pair) {
      var a = document.createElement("a");
      a.href = pair[1];
      a.setAttribute("download", "");
      a.textContent = pair[0];
      span.appendChild(a);
      span.appendChild(document.createTextNode(" "));
    });
  }

  function paint(el, job) {
    el.setAttribute("data-status", job.status);
    var badge = el.querySelector(".job-status");
    if (badge) {
      badge.textContent = job.status;
      badge.className = "badge job-status status-" + job.status;
    }
    var pct = Math.max(0, Math.min(100, job.progress.percent));
    var bar = el.querySelector("progress.job-progress");
    if (bar) {
      bar.value = pct;
      bar.textContent = Math.round(pct) + "%";
      bar.setAttribute("aria-valuetext", job.progress.stage + " " + Math.round(pct) + "%");
    }
    var stage = el.querySelector(".job-stage");
    if (stage) stage.textContent = job.progress.stage;
    var percent = el.querySelector(".job-percent");
    if (percent) percent.textContent = Math.round(pct) + "%";
    var err = el.querySelector(".job-error");
    if (err) err.textContent = errorText(job);
    var done = !!TERMINAL[job.status];
    el.querySelectorAll("[data-cancel]").forEach(function (b) { b.hidden = done; });
    el.querySelectorAll("[data-retry]").forEach(function (b) {
      b.hidden = !(job.status === "failed" || job.status === "canceled");
    });
    fillDownloads(el.querySelector(".job-downloads"), job);
  }

  /* One request per tick for every live job on the page (GET /dashboard-api/jobs?ids=...). */
  var ticking = false;
  function tick() {
    var ids = Object.keys(watching);
    if (!ids.length) { ticking = false; return; }
    ticking = true;
    api("GET", "/dashboard-api/jobs?ids=" + ids.map(encodeURIComponent).join(",")).then(function (data) {
      var reload = false;
      var seen = {};
      data.items.forEach(function (job) { seen[job.id] = true; });
      ids.forEach(function (id) { if (!seen[id]) delete watching[id]; });  /* gone, or not ours */
      data.items.forEach(function (job) {
        var els = jobElements(job.id);
        els.forEach(function (el) { paint(el, job); });
        refreshLogs(job.id);
        if (TERMINAL[job.status]) {
          delete watching[job.id];
          if (job.status === "succeeded" && els.some(function (el) { return el.getAttribute("data-reload") === "1"; })) {
            reload = true;
          }
        }
      });
      if (reload) window.location.reload();
      window.setTimeout(tick, POLL_MS);
    }, function () {
      window.setTimeout(tick, 5 * POLL_MS);
    });
  }

  function watch(id) {
    if (!id || watching[id]) return;
    watching[id] = true;
    if (!ticking) { ticking = true; window.setTimeout(tick, 0); }
  }

  function watchAll() {
    document.querySelectorAll("[data-job]").forEach(function (el) {
      var id = el.getAttribute("data-job");
      if (id && !TERMINAL[el.getAttribute("data-status")]) watch(id);
    });
  }

  function refreshLogs(id) {
    var list = document.querySelector('[data-logs="' + id + '"]');
    if (!list) return;
    api("GET", "/v1/jobs/" + encodeURIComponent(id) + "/logs").then(function (data) {
      list.textContent = "";
      data.items.forEach(function (entry) {
        var li = document.createElement("li");
        li.className = "log-" + entry.level;
        var t = document.createElement("time");
        t.textContent = entry.ts.replace("T", " ").slice(0, 19);
        var lvl = document.createElement("span");
        lvl.className = "lvl";
        lvl.textContent = entry.level;
        li.appendChild(t);
        li.appendChild(document.createTextNode(" "));
        li.appendChild(lvl);
        li.appendChild(document.createTextNode(" " + entry.message));
        list.appendChild(li);
      });
    }, function () { /* keep the lines already shown */ });
  }

  /* A new job row from the table's <template>. */
  function addJobRow(tableId, job) {
    var table = document.getElementById(tableId);
    var tpl = document.getElementById(tableId + "-row");
    if (!table || !tpl) return;
    var row = tpl.content.querySelector("tr").cloneNode(true);
    row.setAttribute("data-job", job.id);
    var link = row.querySelector("td a");
    link.href = BASE + "/jobs/" + job.id;
    link.textContent = job.id;
    row.children[1].textContent = job.kind;
    row.querySelectorAll("[data-cancel]").forEach(function (b) {
      b.setAttribute("data-cancel", job.id);
      b.setAttribute("aria-label", "Cancel job " + job.id);
    });
    row.querySelectorAll("[data-retry]").forEach(function (b) {
      b.setAttribute("data-retry", job.id);
      b.setAttribute("aria-label", "Retry job " + job.id);
    });
    var bar = row.querySelector("progress");
    if (bar) bar.setAttribute("aria-label", "Progress of job " + job.id);
    var cells = row.querySelectorAll("td");
    var subjectCell = cells[AREA === "admin" ? 3 : 2];
    if (subjectCell && job.subject_id) {
      var s = document.createElement("a");
      s.href = BASE + "/subjects/" + job.subject_id;
      s.className = "mono";
      s.textContent = job.subject_id;
      subjectCell.appendChild(s);
    }
    var created = row.querySelector("td.nowrap");
    if (created) created.textContent = job.created_at.replace("T", " ").slice(0, 19);
    table.querySelector("tbody").insertBefore(row, table.querySelector("tbody").firstChild);
    var empty = table.parentNode.parentNode.querySelector(".empty");
    if (empty) empty.hidden = true;
    paint(row, job);
    watch(job.id);
  }

  document.addEventListener("click", function (ev) {
    var cancel = ev.target.closest("[data-cancel]");
    if (cancel && cancel.getAttribute("data-cancel")) {
      var id = cancel.getAttribute("data-cancel");
      cancel.disabled = true;
      api("POST", "/v1/jobs/" + encodeURIComponent(id) + "/cancel").then(function (job) {
        jobElements(id).forEach(function (el) { paint(el, job); });
        notice(job.status === "canceled" ? "Job " + id + " canceled." : "Cancellation of " + id + " requested.");
        watch(id);
      }, function (err) { notice("Cancel failed: " + err.message); })
        .then(function () { cancel.disabled = false; });
      return;
    }
    var retry = ev.target.closest("[data-retry]");
    if (retry && retry.getAttribute("data-retry")) {
      var rid = retry.getAttribute("data-retry");
      retry.disabled = true;
      api("POST", "/admin/api/jobs/" + encodeURIComponent(rid) + "/retry").then(function (job) {
        notice("Job " + rid + " retried as", { href: BASE + "/jobs/" + job.id, text: job.id });
        if (document.getElementById("jobs-table")) addJobRow("jobs-table", job);
        else if (document.getElementById("subject-jobs")) addJobRow("subject-jobs", job);
      }, function (err) { notice("Retry failed: " + err.message); })
        .then(function () { retry.disabled = false; });
    }
  });

  /* ---- enroll upload ------------------------------------------------------------------------ */
  var enrollForm = document.getElementById("enroll-form");
  if (enrollForm) {
    enrollForm.addEventListener("submit", function (ev) {
      ev.preventDefault();
      var errorEl = document.getElementById("enroll-error");
      var status = document.getElementById("upload-status");
      var bar = document.getElementById("upload-progress");
      var button = document.getElementById("enroll-submit");
      errorEl.hidden = true;
      var name = enrollForm.elements.name.value.trim();
      var file = enrollForm.elements.video.files[0];
      if (!name || !file) {
        errorEl.textContent = !name ? "Give the person's name." : "Choose a video file.";
        errorEl.hidden = false;
        (!name ? enrollForm.elements.name : enrollForm.elements.video).focus();
        return;
      }
      var data = new FormData();
      data.append("name", name);
      data.append("preset", enrollForm.elements.preset.value);
      var transcript = enrollForm.elements.transcript.value.trim();
      if (transcript) data.append("transcript", transcript);
      data.append("video", file, file.name);
      button.disabled = true;
      bar.value = 0;
      status.textContent = "Uploading…";
      upload("/v1/subjects", data, function (loaded, total) {
        bar.value = (100 * loaded) / total;
        status.textContent = "Uploading " + Math.round((100 * loaded) / total) + "% (" + mb(loaded) + " of " + mb(total) + ")";
      }).then(function (res) {
        bar.value = 100;
        status.textContent = "Uploaded " + mb(file.size) + ". Enrolling " + res.subject.name + ".";
        var box = document.getElementById("enroll-result");
        var link = document.getElementById("enroll-subject-link");
        link.href = BASE + "/subjects/" + res.subject.id;
        link.textContent = res.subject.name + " (" + res.subject.id + ")";
        var jobEl = box.querySelector("[data-job]");
        jobEl.setAttribute("data-job", res.job.id);
        jobEl.querySelectorAll("[data-cancel]").forEach(function (b) { b.setAttribute("data-cancel", res.job.id); });
        box.hidden = false;
        paint(jobEl, res.job);
        watch(res.job.id);
        enrollForm.reset();
      }, function (err) {
        status.textContent = "";
        errorEl.textContent = "Upload refused: " + err.message;
        errorEl.hidden = false;
      }).then(function () { button.disabled = false; });
    });
  }

  /* ---- animate ------------------------------------------------------------------------------ */
  var animateForm = document.getElementById("animate-form");
  if (animateForm) {
    var syncSource = function () {
      var source = animateForm.querySelector('input[name="source"]:checked').value;
      animateForm.querySelectorAll("[data-source]").forEach(function (box) {
        box.hidden = box.getAttribute("data-source") !== source;
      });
    };
    animateForm.querySelectorAll('input[name="source"]').forEach(function (r) { r.addEventListener("change", syncSource); });
    syncSource();
    animateForm.addEventListener("submit", function (ev) {
      ev.preventDefault();
      var errorEl = document.getElementById("animate-error");
      var status = document.getElementById("animate-status");
      var bar = document.getElementById("animate-upload-progress");
      var button = document.getElementById("animate-submit");
      errorEl.hidden = true;
      var source = animateForm.querySelector('input[name="source"]:checked').value;
      var outputs = Array.prototype.map.call(animateForm.querySelectorAll('input[name="outputs"]:checked'),
        function (c) { return c.value; });
      var style = animateForm.elements.style_version_id.value;
      var fail = function (msg, focusEl) {
        errorEl.textContent = msg;
        errorEl.hidden = false;
        if (focusEl) focusEl.focus();
      };
      if (!outputs.length) return fail("Choose at least one output.");
      var request;
      if (source === "text") {
        var text = animateForm.elements.text.value.trim();
        if (!text) return fail("Type the text to speak.", animateForm.elements.text);
        request = api("POST", "/v1/animations", { text: text, voice: animateForm.elements.voice.value.trim() || "en-us",
          style_version_id: style, outputs: outputs });
        status.textContent = "Starting…";
      } else {
        var file = animateForm.elements.audio.files[0];
        if (!file) return fail("Choose an audio file.", animateForm.elements.audio);
        var data = new FormData();
        data.append("style_version_id", style);
        data.append("outputs", outputs.join(","));
        var said = animateForm.elements.transcript.value.trim();
        if (said) data.append("transcript", said);
        data.append("audio", file, file.name);
        bar.hidden = false;
        bar.value = 0;
        request = upload("/v1/animations", data, function (loaded, total) {
          bar.value = (100 * loaded) / total;
          status.textContent = "Uploading " + Math.round((100 * loaded) / total) + "%";
        });
      }
      button.disabled = true;
      request.then(function (job) {
        status.textContent = "Animation job " + job.id + " started.";
        addJobRow("subject-jobs", job);
      }, function (err) {
        status.textContent = "";
        fail("Animation refused: " + err.message);
      }).then(function () { button.disabled = false; });
    });
  }

  /* ---- live sections: re-fetch this page and swap the section (unless focus is inside) ------ */
  function refreshSection(section) {
    var ms = parseInt(section.getAttribute("data-refresh-ms"), 10);
    window.setTimeout(function () {
      if (document.hidden || section.contains(document.activeElement)) { refreshSection(section); return; }
      fetch(window.location.href, { credentials: "same-origin", headers: { Accept: "text/html" } })
        .then(function (r) { return r.ok ? r.text() : null; })
        .then(function (html) {
          if (html) {
            var fresh = new DOMParser().parseFromString(html, "text/html").getElementById(section.id);
            if (fresh && !section.contains(document.activeElement)) {
              section.innerHTML = fresh.innerHTML;
              watchAll();
            }
          }
        }, function () { /* try again next time */ })
        .then(function () { refreshSection(section); });
    }, ms);
  }

  document.querySelectorAll("[data-refresh-ms][id]").forEach(refreshSection);
  watchAll();
})();
