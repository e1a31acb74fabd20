// The gatekeeper page: the queue, a job, the printer. It uses only the JSON API (docs/http.md) and
// builds every element with textContent, so a job name or reason is always text, never markup.
"use strict";

const $ = (id) => document.getElementById(id);
let session = { name: null, csrf: null };

function el(tag, props, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(props || {})) {
    if (key === "text") node.textContent = value;
    else if (key === "class") node.className = value;
    else node.setAttribute(key, value);
  }
  for (const child of children) node.append(child);
  return node;
}

function say(text, error) {
  const box = $("message");
  box.textContent = text;
  box.className = error ? "message error" : "message";
  box.hidden = !text;
}

async function api(method, path, body) {
  const headers = {};
  if (session.csrf && method !== "GET") headers["X-CSRF-Token"] = session.csrf;
  let payload = body;
  if (body !== undefined && !(body instanceof FormData)) {
    headers["Content-Type"] = "application/json";
    payload = JSON.stringify(body);
  }
  const reply = await fetch(path, { method, headers, body: payload, credentials: "same-origin" });
  const text = await reply.text();
  let data = null;
  try { data = JSON.parse(text); } catch (_) { data = { error: text }; }
  if (!reply.ok) throw new Error((data && data.error) || `${reply.status} ${reply.statusText}`);
  return data;
}

function when(unix) {
  return unix ? new Date(unix * 1000).toLocaleString() : "";
}

function duration(seconds) {
  if (seconds === null || seconds === undefined) return "?";
  const s = Math.round(seconds);
  return `${Math.floor(s / 3600)}:${String(Math.floor(s / 60) % 60).padStart(2, "0")}:${String(s % 60).padStart(2, "0")}`;
}

function stateBadge(state) {
  return el("span", { class: `state ${state}`, text: state.replace("_", " ") });
}

function showSession() {
  const inside = Boolean(session.name);
  $("login").hidden = inside;
  $("logout").hidden = !inside;
  $("who").hidden = !inside;
  $("who").textContent = inside ? `key ${session.name}` : "";
  for (const button of document.querySelectorAll(".needs-login")) {
    button.disabled = !inside;
    button.title = inside ? "" : "log in with an API key to change anything";
  }
}

// --- the printer -------------------------------------------------------------------------

function progressText(p) {
  if (!p) return "";
  const eta = p.eta_s === null ? "no estimate in the G-code" : `ETA ${duration(p.eta_s)}`;
  return `${p.percent} % (${p.lines_acked} of ${p.lines_total} lines), ${duration(p.elapsed_s)} elapsed, ${eta}`;
}

async function refreshPrinter() {
  const data = await api("GET", "/api/printer");
  const view = data.gatekeeper;
  $("printer-state").textContent = view.connected ? `printer ${data.state.text.toLowerCase()}` : "printer not connected";
  const ident = [view.firmware, view.firmware_version, view.machine_type].filter(Boolean).join(" ");
  $("printer-ident").textContent = view.connected ? ident : (view.error || "");
  const temps = $("printer-temps");
  temps.replaceChildren(...Object.entries(view.temperatures || {}).map(([sensor, t]) =>
    el("span", { text: `${sensor === "B" ? "bed" : sensor === "T" ? "hotend" : sensor} ${t.actual.toFixed(1)} °C` +
      (t.target ? ` → ${t.target} °C` : "") })));
  const printing = view.printing;
  $("printing").hidden = !printing;
  if (printing) {
    $("printing-name").textContent = `printing job ${printing.id}: ${printing.name}`;
    $("printing-numbers").textContent = progressText(printing.progress);
    $("printing-bar").value = printing.progress ? printing.progress.percent || 0 : 0;
  }
  const waiting = view.awaiting_clear || [];
  $("awaiting").hidden = waiting.length === 0;
  $("awaiting-text").textContent = waiting.length ?
    `Awaiting a clear bed: ${waiting.map((j) => `job ${j.id} ${j.name}`).join(", ")}` : "";
}

// --- the queue -----------------------------------------------------------------------------

function jobRow(job) {
  const link = el("a", { href: `/jobs/${job.id}`, text: job.name });
  const thumb = job.report_urls.png ? el("img", { src: job.report_urls.png, alt: `report of ${job.name}`, loading: "lazy" }) : "";
  return el("tr", { "data-job": String(job.id) },
    el("td", {}, el("span", { class: "muted", text: `${job.id} ` }), link),
    el("td", {}, stateBadge(job.state)),
    el("td", { text: job.would_hold && job.would_hold.length ? `${job.decision} (would hold)` : job.decision || "–" }),
    el("td", { class: "reason", text: job.first_reason || "" }),
    el("td", { text: when(job.updated_at) }),
    el("td", {}, thumb));
}

async function refreshQueue() {
  const data = await api("GET", "/api/queue");
  const rows = data.jobs.slice().reverse().map(jobRow);
  $("jobs").tBodies[0].replaceChildren(...rows);
  $("empty").hidden = rows.length > 0;
  $("queue-state").textContent = data.paused ? "The queue is paused: nothing new is released." : "The queue is running.";
  $("pause").hidden = data.paused;
  $("start").hidden = !data.paused;
}

async function upload(files) {
  if (!session.name) { say("Log in with an API key to upload.", true); return; }
  for (const file of files) {
    const form = new FormData();
    form.append("file", file, file.name);
    try {
      await api("POST", "/api/files/local", form);
      say(`${file.name}: uploaded to incoming/; the gatekeeper judges it now.`);
    } catch (error) {
      say(`${file.name}: ${error.message}`, true);
    }
  }
}

function setUpDropzone() {
  const zone = $("dropzone");
  zone.addEventListener("dragover", (event) => { event.preventDefault(); zone.classList.add("over"); });
  zone.addEventListener("dragleave", () => zone.classList.remove("over"));
  zone.addEventListener("drop", (event) => {
    event.preventDefault();
    zone.classList.remove("over");
    upload(Array.from(event.dataTransfer.files));
  });
  $("file-input").addEventListener("change", (event) => { upload(Array.from(event.target.files)); event.target.value = ""; });
}

// --- one job -------------------------------------------------------------------------------

function jobId() {
  const match = location.pathname.match(/^\/jobs\/(\d+)$/);
  return match ? Number(match[1]) : null;
}

async function refreshJob() {
  const job = await api("GET", `/api/jobs/${jobId()}`);
  document.title = `${job.name} — gatekeeper`;
  $("job-title").replaceChildren(el("span", { class: "muted", text: `job ${job.id} ` }), job.name, " ", stateBadge(job.state));
  // an advisory release keeps saying what would have held it once the job has moved on (printing, done)
  $("job-reason").textContent = job.advisory && !job.reason.includes(job.advisory) ? `${job.reason} — ${job.advisory}` : job.reason;
  $("job-progress").hidden = !job.progress;
  $("job-progress").textContent = progressText(job.progress);
  const report = $("report");
  const url = job.report_urls.html;
  report.hidden = !url;
  if (url && report.getAttribute("src") !== url) report.setAttribute("src", url);
  $("transitions").tBodies[0].replaceChildren(...job.transitions.map((t) => el("tr", {},
    el("td", { text: when(t.at) }), el("td", { text: t.from_state || "–" }), el("td", { text: t.to_state }),
    el("td", { text: t.actor }), el("td", { class: "reason", text: t.reason }))));
  $("files").tBodies[0].replaceChildren(...job.files.map((f) => el("tr", {},
    el("td", { text: f.role }), el("td", { class: "reason", text: f.name }), el("td", { text: `${f.size} B` }),
    el("td", {}, el("code", { text: f.sha256 || "(link: not read)" })))));
}

async function act(action) {
  const reason = $("reason").value.trim();
  try {
    const job = await api("POST", `/api/jobs/${jobId()}/${action}`, { reason });
    say(`job ${job.id}: ${job.state} (${job.reason})`);
    $("reason").value = "";
  } catch (error) {
    say(error.message, true);
  }
  refresh();
}

// --- wiring --------------------------------------------------------------------------------

async function refresh() {
  try {
    await Promise.all([refreshPrinter(), jobId() === null ? refreshQueue() : refreshJob()]);
  } catch (error) {
    say(error.message, true);
  }
}

async function control(path, body) {
  try { await api("POST", path, body || {}); } catch (error) { say(error.message, true); }
  refresh();
}

function setUpEvents() {
  const source = new EventSource("/api/events");
  let pending = null;
  const soon = () => { if (!pending) pending = setTimeout(() => { pending = null; refresh(); }, 150); };
  source.addEventListener("hello", () => $("live").classList.add("on"));
  source.addEventListener("queue", soon);
  source.addEventListener("printer", () => refreshPrinter().catch(() => {}));
  source.onerror = () => $("live").classList.remove("on");
}

async function start() {
  session = await api("GET", "/api/session");
  showSession();
  $("login").addEventListener("submit", async (event) => {
    event.preventDefault();
    try {
      session = await api("POST", "/api/login", { key: $("login-key").value.trim() });
      $("login-key").value = "";
      say("");
    } catch (error) {
      say(error.message, true);
    }
    showSession();
    refresh();
  });
  $("logout").addEventListener("click", async () => {
    await api("POST", "/api/logout", {}).catch(() => {});
    session = { name: null, csrf: null };
    showSession();
  });
  $("pause").addEventListener("click", () => control("/api/queue/pause"));
  $("start").addEventListener("click", () => control("/api/queue/start"));
  $("confirm-clear").addEventListener("click", () => control("/api/printer/clear"));
  for (const button of document.querySelectorAll("[data-action]")) {
    button.addEventListener("click", () => act(button.dataset.action));
  }
  const onJob = jobId() !== null;
  $("queue-view").hidden = onJob;
  $("job-view").hidden = !onJob;
  setUpDropzone();
  setUpEvents();
  await refresh();
  document.body.dataset.ready = "1";
}

start().catch((error) => say(error.message, true));
