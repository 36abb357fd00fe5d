/* featbench: while the first start builds the default benchmark, keep the banner's progress
   current from /api/v1/health every 2 s, and reload the page once the benchmark is ready. */
(function () {
  "use strict";
  var box = document.getElementById("preparing");
  if (!box) { return; }
  function tick() {
    var xhr = new XMLHttpRequest();
    xhr.open("GET", box.dataset.poll);
    xhr.onload = function () {
      var body;
      try { body = JSON.parse(xhr.responseText); } catch (e) { body = null; }
      var p = body && body.preparing;
      if (!body) { setTimeout(tick, 2000); return; }
      if (!p) { window.location.reload(); return; }
      if (p.state === "failed") {
        box.textContent = "Preparing the benchmark failed: " + (p.error || "");
        return;
      }
      box.textContent = p.state === "registering"
        ? "Preparing the benchmark: registering it and queueing the baselines\u2026"
        : "Preparing the benchmark (" + (p.done || 0) + "/" + (p.total || 55) +
          " shapes)\u2026 this page updates by itself.";
      setTimeout(tick, 2000);
    };
    xhr.onerror = function () { setTimeout(tick, 5000); };
    xhr.send();
  }
  setTimeout(tick, 2000);
})();
