/* featbench "my submissions": redraws each status cell from /my/submissions.json every 2 s
   while a submission is queued or running. */
(function () {
  "use strict";
  var table = document.getElementById("submissions");
  if (!table) { return; }
  var url = table.dataset.poll;
  var ACTIVE = {queued: true, running: true};

  function text(tag, cls, value) {
    var el = document.createElement(tag);
    if (cls) { el.className = cls; }
    el.textContent = value;
    return el;
  }

  function draw(td, s) {
    while (td.firstChild) { td.removeChild(td.firstChild); }
    td.appendChild(text("span", "badge " + s.status, s.status));
    td.appendChild(document.createTextNode(" "));
    if (s.status === "queued") {
      td.appendChild(text("span", "detail", "position " + s.position + " in the queue"));
    } else if (s.status === "running") {
      var p = document.createElement("progress");
      p.className = "running";
      p.setAttribute("aria-label", "scoring submission " + s.id);
      td.appendChild(p);
      td.appendChild(document.createTextNode(" "));
      td.appendChild(text("span", "detail", (s.stage ? s.stage + ", " : "") +
        "for " + (s.running_s || 0) + " s" +
        (s.attempt > 1 ? ", attempt " + s.attempt : "")));
    } else if (s.status === "scored") {
      var parts = [];
      if (s.headline !== null) { parts.push("headline " + s.headline.toFixed(2)); }
      if (s.kappa !== null) { parts.push("kappa " + s.kappa.toFixed(2)); }
      td.appendChild(text("span", "detail", parts.join(", ")));
      td.appendChild(document.createTextNode(" "));
      var a = text("a", "report-link", "Report");
      a.href = s.report_url;
      td.appendChild(a);
    } else if (s.status === "failed") {
      td.appendChild(text("span", "detail", s.error || ""));
    }
  }

  function anyActive() {
    return Array.prototype.some.call(table.tBodies[0].rows, function (r) {
      return ACTIVE[r.dataset.status];
    });
  }

  function poll() {
    var xhr = new XMLHttpRequest();
    xhr.open("GET", url);
    xhr.setRequestHeader("Accept", "application/json");
    xhr.addEventListener("load", function () {
      if (xhr.status !== 200) { return; }
      var body;
      try { body = JSON.parse(xhr.responseText); } catch (e) { return; }
      body.submissions.forEach(function (s) {
        var row = document.getElementById("sub-" + s.id);
        if (!row) { return; }
        row.dataset.status = s.status;
        draw(row.querySelector("td.status"), s);
        var cancel = row.querySelector(".act-cancel");
        if (cancel) { cancel.hidden = s.status !== "queued"; }
        var del = row.querySelector(".act-delete");
        if (del) { del.hidden = !!ACTIVE[s.status]; }
      });
      if (anyActive()) { window.setTimeout(poll, 2000); }
    });
    xhr.send();
  }

  if (anyActive()) { window.setTimeout(poll, 1000); }
})();
