// The fisheyedet page: the public HTTP API only (GET /v1/models, POST …/detect, POST …/frames).
// No framework and no build step: the file is served as it is, from the binary.
"use strict";

const $ = (id) => document.getElementById(id);
const CAMERAS = ["FV", "MVL", "MVR", "RV"];
// One colour per class id (vehicle, pedestrian, then the rest), opaque so a picture shows them.
const COLOURS = ["#ff2d55", "#00e5ff", "#ffd60a", "#30d158", "#bf5af2", "#ff9f0a"];
let chosen = [];

function headers() {
  const key = $("key").value.trim();
  return key ? { authorization: "Bearer " + key } : {};
}

function showError(text) {
  const e = $("error");
  e.textContent = text;
  e.hidden = !text;
}

// The server's error as it sent it: {"error": {"code", "message"}}.
async function failure(res) {
  try {
    const body = await res.json();
    if (body && body.error && body.error.message) {
      return `${res.status} ${body.error.code}: ${body.error.message}`;
    }
  } catch (_) { /* not JSON */ }
  return `${res.status} ${res.statusText}`;
}

async function loadModels() {
  showError("");
  const select = $("model");
  const previous = select.value;
  select.replaceChildren();
  $("run").disabled = true;
  let res;
  try {
    res = await fetch("/v1/models", { headers: headers() });
  } catch (e) {
    showError("the server cannot be reached: " + e.message);
    return;
  }
  if (!res.ok) {
    showError(await failure(res));
    return;
  }
  const { models } = await res.json();
  for (const m of models) {
    const o = document.createElement("option");
    o.value = m.name;
    o.textContent = m.ready ? `${m.name} (${m.representation})` : `${m.name} (${m.state})`;
    o.disabled = !m.ready;
    o.dataset.tiles = m.tiles || "none";
    select.append(o);
  }
  const ready = models.filter((m) => m.ready).map((m) => m.name);
  select.value = ready.includes(previous) ? previous : (ready.includes("polygon24") ? "polygon24" : ready[0] || "");
  select.dataset.loaded = String(models.length);
  updateRun();
}

function updateRun() {
  $("run").disabled = !$("model").value || chosen.length === 0;
  // The first Tiles choice names what the server does for this model when none is asked.
  const o = $("model").selectedOptions[0];
  $("tiles").options[0].textContent = `server default (${o ? o.dataset.tiles : "none"})`;
}

// Camera names for the chosen files: from their names, else FV, MVL, MVR, RV in order.
function cameraNames(files) {
  const named = files.map((f) => {
    const m = f.name.toUpperCase().match(/(?:^|[^A-Z])(FV|MVL|MVR|RV)(?:[^A-Z]|$)/);
    return m ? m[1] : null;
  });
  if (named.every((n) => n) && new Set(named).size === named.length) return named;
  if (files.length <= CAMERAS.length) return CAMERAS.slice(0, files.length);
  return files.map((_, i) => "camera" + i);
}

function choose(files) {
  chosen = Array.from(files).slice(0, 8);
  const names = cameraNames(chosen);
  $("chosen").textContent = chosen.length === 0 ? "" : chosen.length === 1
    ? `1 image: ${chosen[0].name}`
    : `${chosen.length} images: ` + chosen.map((f, i) => `${names[i]} = ${f.name}`).join(", ");
  updateRun();
}

function query(extra) {
  const q = new URLSearchParams({ score_threshold: $("score").value || "0.25" });
  if ($("masks").checked) q.set("masks", "rle");
  if ($("tiles").value) q.set("tiles", $("tiles").value);
  for (const [k, v] of Object.entries(extra)) q.set(k, v);
  return q.toString();
}

async function detect(event) {
  event.preventDefault();
  showError("");
  $("results").replaceChildren();
  $("map-view").hidden = true;
  $("status").textContent = "running…";
  $("status").dataset.state = "running";
  const model = encodeURIComponent($("model").value);
  const names = cameraNames(chosen);
  let res;
  let cameras;
  try {
    if (chosen.length === 1) {
      res = await fetch(`/v1/models/${model}/detect?${query({})}`, {
        method: "POST",
        headers: { ...headers(), "content-type": chosen[0].type || "image/jpeg" },
        body: chosen[0],
      });
      if (res.ok) {
        const r = await res.json();
        cameras = [{ camera: chosen[0].name, width: r.width, height: r.height, detections: r.detections }];
      }
    } else {
      const form = new FormData();
      chosen.forEach((f, i) => form.append(names[i], f, f.name));
      res = await fetch(`/v1/models/${model}/frames?${query({})}`, { method: "POST", headers: headers(), body: form });
      if (res.ok) cameras = (await res.json()).cameras;
    }
  } catch (e) {
    return finish("error", "the request failed: " + e.message);
  }
  if (!res.ok) return finish("error", await failure(res));
  const order = chosen.length === 1 ? [0] : cameras.map((c) => names.indexOf(c.camera));
  for (let i = 0; i < cameras.length; i++) {
    await drawCamera(cameras[i], chosen[order[i]]);
  }
  const total = cameras.reduce((n, c) => n + c.detections.length, 0);
  if (chosen.length > 1 && $("map").checked) {
    const err = await showMap(model, names);
    if (err) return finish("error", err);
  }
  finish("done", `${total} detections on ${cameras.length} image${cameras.length > 1 ? "s" : ""}`);
}

function finish(state, text) {
  $("status").dataset.state = state;
  if (state === "error") {
    showError(text);
    $("status").textContent = "";
  } else {
    $("status").textContent = text;
  }
}

async function showMap(model, names) {
  const form = new FormData();
  chosen.forEach((f, i) => form.append(names[i], f, f.name));
  const res = await fetch(`/v1/models/${model}/frames?${query({ render: "bev" })}`, {
    method: "POST", headers: headers(), body: form,
  });
  if (!res.ok) return "map: " + await failure(res);
  const img = $("bev");
  const loaded = new Promise((ok) => { img.onload = ok; img.onerror = ok; });
  img.src = URL.createObjectURL(await res.blob());
  await loaded;
  $("map-view").hidden = false;
  return null;
}

async function drawCamera(cam, file) {
  const bitmap = await createImageBitmap(file);
  const canvas = document.createElement("canvas");
  canvas.className = "camera";
  canvas.width = cam.width;
  canvas.height = cam.height;
  canvas.dataset.camera = cam.camera;
  canvas.dataset.detections = String(cam.detections.length);
  const g = canvas.getContext("2d");
  g.drawImage(bitmap, 0, 0, cam.width, cam.height);
  const line = Math.max(2, Math.round(cam.width / 320));
  for (const d of cam.detections) {
    const colour = COLOURS[d.class_id % COLOURS.length];
    if (d.segmentation && d.segmentation.counts) paintMask(g, d.segmentation, colour);
    g.strokeStyle = colour;
    g.lineWidth = line;
    g.beginPath();
    shapePath(g, d);
    g.stroke();
    label(g, d, colour, line);
  }
  const figure = document.createElement("figure");
  const caption = document.createElement("figcaption");
  caption.textContent = `${cam.camera}: ` + (cam.detections.length === 0 ? "no detections" :
    cam.detections.map((d) => `${d.class} ${d.score.toFixed(2)}`).join(", "));
  figure.append(canvas, caption);
  $("results").append(figure);
}

// The representation's own shape: polygon, ellipse, oriented box, else the box.
function shapePath(g, d) {
  if (d.polygon && d.polygon.length > 2) {
    d.polygon.forEach(([x, y], i) => (i ? g.lineTo(x, y) : g.moveTo(x, y)));
    g.closePath();
  } else if (d.ellipse) {
    const e = d.ellipse;
    g.ellipse(e.cx, e.cy, Math.max(e.a, 0), Math.max(e.b, 0), (e.angle_deg * Math.PI) / 180, 0, 2 * Math.PI);
  } else if (d.oriented_box) {
    d.oriented_box.corners.forEach(([x, y], i) => (i ? g.lineTo(x, y) : g.moveTo(x, y)));
    g.closePath();
  } else {
    const [x1, y1, x2, y2] = d.bbox;
    g.rect(x1, y1, x2 - x1, y2 - y1);
  }
}

function label(g, d, colour, line) {
  const text = `${d.class} ${d.score.toFixed(2)}`;
  const size = 6 * line + 4;
  g.font = `bold ${size}px system-ui, sans-serif`;
  const w = g.measureText(text).width + 2 * line;
  const x = Math.max(0, d.bbox[0]);
  const y = Math.max(size + line, d.bbox[1]);
  g.fillStyle = colour;
  g.fillRect(x, y - size - line, w, size + line);
  g.fillStyle = "#000";
  g.fillText(text, x + line, y - line);
}

// pycocotools' compressed RLE string → run lengths (rleFrString in its maskApi.c).
function rleCounts(s) {
  const counts = [];
  let p = 0;
  while (p < s.length) {
    let x = 0;
    let k = 0;
    let more = 1;
    while (more) {
      const c = s.charCodeAt(p) - 48;
      x |= (c & 0x1f) << (5 * k);
      more = c & 0x20;
      p++;
      k++;
      if (!more && c & 0x10) x |= -1 << (5 * k);
    }
    if (counts.length > 2) x += counts[counts.length - 2];
    counts.push(x);
  }
  return counts;
}

// The mask, half transparent, over the image (COCO RLE runs go down the columns).
function paintMask(g, rle, colour) {
  const [h, w] = rle.size;
  const overlay = g.getImageData(0, 0, w, h);
  const px = overlay.data;
  const r = parseInt(colour.slice(1, 3), 16);
  const gr = parseInt(colour.slice(3, 5), 16);
  const b = parseInt(colour.slice(5, 7), 16);
  let i = 0;
  rleCounts(rle.counts).forEach((n, run) => {
    if (run % 2 === 1) {
      for (let j = i; j < i + n && j < w * h; j++) {
        const o = 4 * ((j % h) * w + Math.floor(j / h));
        px[o] = (px[o] + r) >> 1;
        px[o + 1] = (px[o + 1] + gr) >> 1;
        px[o + 2] = (px[o + 2] + b) >> 1;
      }
    }
    i += n;
  });
  g.putImageData(overlay, 0, 0);
}

const drop = $("drop");
drop.addEventListener("dragover", (e) => { e.preventDefault(); drop.classList.add("over"); });
drop.addEventListener("dragleave", () => drop.classList.remove("over"));
drop.addEventListener("drop", (e) => {
  e.preventDefault();
  drop.classList.remove("over");
  choose(e.dataTransfer.files);
});
$("files").addEventListener("change", (e) => choose(e.target.files));
$("model").addEventListener("change", updateRun);
$("key").addEventListener("change", () => {
  sessionStorage.setItem("fisheyedet-key", $("key").value.trim());
  loadModels();
});
$("controls").addEventListener("submit", detect);
$("key").value = sessionStorage.getItem("fisheyedet-key") || "";
loadModels();
