"""The device relay: the page's script that streams keys and a gamepad to the server.

viser relays the control panel's widgets, the 3-D gizmo and its buttons (a held button
streams), but nothing of the browser's keyboard beyond the camera keys and nothing of the
Gamepad API (its client never reads ``navigator.getGamepads()``; ``docs/operator.md``). The
operator page therefore ships this script in an HTML element of the control panel. Every 50
ms (and at once when a key goes down or up), while keys are held, a gamepad is deflected or
a pointer is held on the 3-D view, it writes one line (format in
:mod:`qprate.operator.controls`) into the panel's text field labelled :data:`RELAY_LABEL`,
which viser sends to the server like any typed text; the server validates each line before
it is used. It sends one zero line when the keys and gamepad come back to rest, and nothing
while the on-screen dead-man button (which streams by itself) is held.

Keys (CRF axes, +/-): ``w``/``s`` x, ``a``/``d`` y, ``q``/``e`` z, ``u``/``o`` rx,
``i``/``k`` ry, ``j``/``l`` rz; ignored while a text field has the focus. Gamepad (the
browser's standard mapping): left stick right/up -> x/y, right stick up -> z, right stick
right -> -rz.
"""

from __future__ import annotations

import base64

#: Label of the control panel's text field the script writes into.
RELAY_LABEL = "device relay"
#: Period of the relay's frames [s].
RELAY_PERIOD = 0.05
#: Text of the dead-man button (the script recognises it by this text).
DEADMAN_TEXT = "Hold to move (dead-man)"

RELAY_SCRIPT = r"""
(function () {
  if (window.__qprateRelay) { return; }
  window.__qprateRelay = { frames: 0 };
  var LABEL = "%(label)s", DEADMAN = "%(deadman)s", PERIOD = %(period)d;
  var KEYS = { w: [0, 1], s: [0, -1], a: [1, 1], d: [1, -1], q: [2, 1], e: [2, -1],
               u: [3, 1], o: [3, -1], i: [4, 1], k: [4, -1], j: [5, 1], l: [5, -1] };
  var held = {}, pointer = false, deadman = false, seq = 0, wasActive = false, field = null;
  function isForm(t) { return t && (t.tagName === "INPUT" || t.tagName === "TEXTAREA" || t.isContentEditable); }
  window.addEventListener("keydown", function (e) {
    var k = (e.key || "").toLowerCase();
    if (!isForm(e.target) && KEYS.hasOwnProperty(k) && !held[k]) { held[k] = true; tick(); }
  }, true);
  window.addEventListener("keyup", function (e) {
    var k = (e.key || "").toLowerCase();
    if (held[k]) { delete held[k]; tick(); }
  }, true);
  window.addEventListener("blur", function () { held = {}; pointer = false; deadman = false; });
  document.addEventListener("pointerdown", function (e) {
    var t = e.target;
    if (t && t.tagName === "CANVAS") { pointer = true; }
    var b = t && t.closest ? t.closest("button") : null;
    deadman = !!(b && (b.textContent || "").indexOf(DEADMAN) >= 0);
  }, true);
  function up() { pointer = false; deadman = false; }
  document.addEventListener("pointerup", up, true);
  document.addEventListener("pointercancel", up, true);
  function findField() {
    if (field && document.body.contains(field)) { return field; }
    var labels = document.querySelectorAll("label");
    for (var i = 0; i < labels.length; i++) {
      if ((labels[i].textContent || "").trim() !== LABEL) { continue; }
      var n = labels[i];
      while (n && !n.querySelector("input")) { n = n.parentElement; }
      if (n) { n.style.display = "none"; field = n.querySelector("input"); return field; }
    }
    return null;
  }
  function send(text) {
    var el = findField();
    if (!el) { return; }
    var setter = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, "value").set;
    setter.call(el, text);
    el.dispatchEvent(new Event("input", { bubbles: true }));
    window.__qprateRelay.frames += 1;
  }
  function pad(v) {
    var pads = navigator.getGamepads ? navigator.getGamepads() : [];
    var used = false;
    for (var i = 0; i < pads.length; i++) {
      var p = pads[i];
      if (!p || !p.axes) { continue; }
      var a = p.axes, m = [a[0] || 0, -(a[1] || 0), -(a[3] || 0), 0, 0, -(a[2] || 0)];
      for (var j = 0; j < 6; j++) { if (Math.abs(m[j]) > 0.02) { v[j] += m[j]; used = true; } }
    }
    return used;
  }
  function tick() {
    findField();
    var v = [0, 0, 0, 0, 0, 0], keys = false;
    for (var k in held) { if (held.hasOwnProperty(k)) { v[KEYS[k][0]] += KEYS[k][1]; keys = true; } }
    var gp = pad(v), active = keys || gp;
    for (var j = 0; j < 6; j++) { v[j] = Math.max(-1, Math.min(1, v[j])); }
    if (deadman || (!active && !pointer && !wasActive)) { wasActive = active; return; }
    var flags = (pointer ? "p" : "") + (keys ? "k" : "") + (gp ? "g" : "");
    seq += 1;
    send("q1;" + seq + ";" + (flags || "-") + ";" + v.map(function (x) { return x.toFixed(3); }).join(","));
    wasActive = active;
  }
  setInterval(tick, PERIOD);
})();
"""


def relay_script() -> str:
    """The relay's JavaScript source."""
    return RELAY_SCRIPT % {"label": RELAY_LABEL, "deadman": DEADMAN_TEXT, "period": round(RELAY_PERIOD * 1000)}


def relay_html() -> str:
    """An HTML snippet that runs :func:`relay_script` once when the control panel shows it.

    The script travels base64-encoded in the ``onerror`` handler of an image that cannot load
    (viser inserts HTML elements without running ``<script>`` tags); it installs itself once
    per page.
    """
    code = base64.b64encode(relay_script().encode()).decode()
    return (f'<img alt="" src="data:," style="display:none" '
            f'onerror="if(!window.__qprateRelay){{new Function(atob(\'{code}\'))();}}">')
