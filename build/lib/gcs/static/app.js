// The console's controller: the controls, the REST calls behind them, and the live stream.
// All state lives in the service; this page only mirrors it, so several can be open at once.
// A mission with a team is flown from the Team panel (teampanel.js).

import { api, apiAll, apiLast, credentialState, setToken, streamUrl } from "./api.js";
import { airStateText, inAir, replanSummary } from "./flightview.js";
import { MapView } from "./mapview.js";
import { isTeamPlan, teamCertificateRows } from "./team.js";
import { TeamPanel } from "./teampanel.js";

const $ = (id) => document.getElementById(id);
const view = new MapView($("map"));
const state = {
  missionId: null, mission: null, planId: null, jobId: null, flightId: null,
  flightAdaptive: null, airKey: null,
  peakKey: null, mapBusy: false, mapPending: false, mapTimer: null, lastMapAt: 0,
};

// Messages ---------------------------------------------------------------------------

function log(text, isError = false) {
  const item = document.createElement("li");
  item.textContent = `${new Date().toLocaleTimeString()} ${text}`;
  if (isError) item.className = "error";
  $("log").prepend(item);
}

function showError(exc) {
  const box = $("error");
  box.textContent = exc.message || String(exc);
  box.hidden = false;
  log(box.textContent, true);
}

function clearError() {
  $("error").hidden = true;
  $("error").textContent = "";
}

// Run a control's action; any refusal is shown readably, never thrown away.
function action(id, fn) {
  $(id).addEventListener("click", async () => {
    clearError();
    try {
      await fn();
    } catch (exc) {
      showError(exc);
    }
  });
}

// rows: [key, value] or [key, value, the row's class]
function table(element, rows) {
  element.replaceChildren(...rows.map(([key, value, cls]) => {
    const tr = document.createElement("tr");
    if (cls) tr.className = cls;
    const k = document.createElement("td");
    const v = document.createElement("td");
    k.textContent = key;
    v.textContent = typeof value === "number" ? Number(value.toPrecision(5)).toString() : String(value);
    tr.append(k, v);
    return tr;
  }));
}

const selectedVehicle = () => Number($("vehicle-select").value) || null;

function timeScale() {
  const value = $("time-scale").value.trim();
  return value === "" ? undefined : Number(value);
}

// The Flight panel's options, for a team flight too.
function flightOptions() {
  const options = { policy: $("policy").value, set_vehicle_limits: $("set-limits").checked };
  if (timeScale() !== undefined) options.time_scale = timeScale();
  return options;
}

const team = new TeamPanel({ view, log, options: flightOptions });

// Missions, plans, jobs --------------------------------------------------------------

async function refreshMissions() {
  const missions = await apiAll("/missions");
  const select = $("mission-select");
  const keep = state.missionId;
  select.replaceChildren(new Option("(none)", ""),
    ...missions.map((m) => new Option(`${m.id}: ${m.name}${m.plan_id ? "" : " (unplanned)"}`, m.id)));
  select.value = keep ? String(keep) : "";
  const current = missions.find((m) => m.id === keep);
  if (current && current.plan_id !== state.planId) await showPlan(current.plan_id);
}

async function selectMission(id) {
  state.missionId = id;
  state.peakKey = null;
  state.planId = undefined;
  state.flightId = null;
  if (!id) {
    state.mission = null;
    view.setMission(null);
    await team.setMission(null, null);
    return;
  }
  const row = await api("GET", `/missions/${id}`);
  state.mission = row.mission;
  view.setMission(row.mission);
  $("mission-select").value = String(id);
  await Promise.all([showPlan(row.plan_id), refreshMap(), followJobs(), team.setMission(id, row.mission)]);
  if (team.active) {
    $("flight-status").textContent = "a team mission: flown from the Team panel";
    $("flight-status").dataset.status = "";
    return;
  }
  const latest = await apiLast(`/flights?mission_id=${id}`);
  // the list leaves an adaptive flight's replans out: the flight itself has them
  if (latest) showFlight(await api("GET", `/flights/${latest.id}`));
}

async function createMission(body, origin) {
  const row = await api("POST", "/missions", body);
  log(`mission ${row.id} (${row.name}) stored from ${origin}`);
  await refreshMissions();
  await selectMission(row.id);
}

async function showPlan(planId) {
  state.planId = planId;
  if (!planId) {
    view.setPlan(null);
    table($("certificate"), [["plan", "none yet"]]);
    return;
  }
  const plan = await api("GET", `/plans/${planId}`);
  view.setPlan(plan);
  if (isTeamPlan(plan)) {
    table($("certificate"), teamCertificateRows(planId, plan));
    return;
  }
  const cert = plan.certificate || {};
  table($("certificate"), [
    ["plan", planId], ["feasible", plan.feasible], ["objective J", plan.objective],
    ["degree", plan.segments ? `${plan.segments.length} segments of degree ${Math.max(...plan.segments.map((s) => s.degree))}` : plan.degree],
    ["duration s", plan.duration_s],
    ...Object.entries(cert), ["solver", (plan.solver || {}).status],
  ]);
}

async function watchJob(job) {
  state.jobId = job.id;
  while (state.jobId === job.id) {
    $("job-progress").value = job.progress;
    $("job-status").textContent = `job ${job.id} (${job.kind}): ${job.status} ${Math.round(job.progress * 100)}% ${job.message}`;
    if (!["queued", "running"].includes(job.status)) break;
    await new Promise((resolve) => setTimeout(resolve, 300));
    job = await api("GET", `/jobs/${job.id}`);
  }
  if (job.status === "succeeded") {
    log(`job ${job.id} succeeded: plan ${job.plan_id}`);
    if (job.mission_id === state.missionId) await showPlan(job.plan_id);
  } else if (job.status !== "queued" && job.status !== "running") {
    showError(new Error(`job ${job.id} ${job.status}: ${job.message}`));
  }
}

// A job another browser started shows here too.
async function followJobs() {
  if (!state.missionId) return;
  const last = await apiLast(`/jobs?mission_id=${state.missionId}`);
  if (!last) {
    $("job-progress").value = 0;
    $("job-status").textContent = "no job";
  } else if (last.id !== state.jobId) {
    watchJob(last).catch(showError);
  }
}

// Map and scans ----------------------------------------------------------------------

async function refreshMap() {
  if (!state.missionId) return;
  if (state.mapBusy) {
    state.mapPending = true;
    return;
  }
  state.mapBusy = true;
  try {
    const id = state.missionId;
    const [out, scans] = await Promise.all([api("GET", `/missions/${id}/map`), apiAll(`/missions/${id}/scans`, 1000)]);
    if (id !== state.missionId) return;
    state.lastMapAt = Date.now();
    view.setProbability(out);
    view.setScans(scans);
    const hits = scans.reduce((total, s) => total + s.detections, 0);
    $("map-status").textContent = `scans ${out.scans}, detections ${hits}\n` +
      `peak p = ${out.peak.probability.toFixed(4)} at (${out.peak.position_m.map((v) => v.toFixed(0)).join(", ")}) m`;
    $("map-status").dataset.scans = String(out.scans);
  } finally {
    state.mapBusy = false;
  }
  if (state.mapPending) {
    state.mapPending = false;
    await refreshMap();
  }
}

// Scans arrive in bursts: one refresh per quarter second at most.
function requestMap() {
  if (state.mapTimer) return;
  state.mapTimer = setTimeout(() => {
    state.mapTimer = null;
    refreshMap().catch(showError);
  }, 250);
}

// Vehicles and flights ---------------------------------------------------------------

async function refreshVehicles() {
  const vehicles = await apiAll("/vehicles");
  const select = $("vehicle-select");
  const keep = select.value;
  select.replaceChildren(new Option("(none)", ""),
    ...vehicles.map((v) => new Option(`${v.id}: ${v.name} ${v.connected ? "" : "(no link)"}`, v.id)));
  select.value = vehicles.some((v) => String(v.id) === keep) ? keep : (vehicles.length ? String(vehicles[0].id) : "");
  team.setVehicles(vehicles);
}

// The "take over in the air" switch follows the chosen vehicle's live state: set when it is
// in the air, cleared when it is down or another vehicle is chosen; in between the operator's
// choice stands (the service refuses a combination that does not fit the vehicle).
function showAirState(vid, s) {
  const air = inAir(s);
  const key = `${vid}:${air}`;
  if (key !== state.airKey) {
    state.airKey = key;
    $("airborne").checked = air;
  }
  $("airborne-state").textContent = airStateText(vid, s);
  $("airborne-state").dataset.inAir = String(air);
}

async function refreshAirState() {
  const vid = selectedVehicle();
  const s = vid ? await api("GET", `/vehicles/${vid}/state`) : null;
  if (vid === selectedVehicle()) showAirState(vid, s);
}

function showReplans(flight) {
  const box = $("flight-replans");
  const summary = replanSummary(flight);
  box.hidden = summary === null;
  if (summary === null) return;
  box.textContent = summary.text;
  box.dataset.replans = String(summary.tried);
  box.dataset.accepted = String(summary.accepted);
}

// The shown flight, read again while it flies (for its replans) and once more when it ended
// unseen between two snapshots (a flight refused in its preflight may never be in the stream).
async function refreshFlight() {
  const id = state.flightId;
  if (!id) return;
  const live = activeFlights.has(id);
  const ended = !["starting", "running", "holding", "flying"].includes($("flight-status").dataset.status);
  if (live ? state.flightAdaptive === false : ended) return;
  const flight = await api("GET", `/flights/${id}`);
  if (id !== state.flightId) return;
  state.flightAdaptive = Boolean(flight.adaptive);
  if (live) showReplans(flight);
  else showFlight(flight);
}

function showFlight(flight) {
  state.flightId = flight.id;
  state.flightAdaptive = Boolean(flight.adaptive);
  $("flight-status").textContent = `flight ${flight.id} (vehicle ${flight.vehicle_id}): ${flight.status}\n${flight.message}`;
  $("flight-status").dataset.status = flight.status;
  showReplans(flight);
  const report = flight.report;
  if (report && report.tracking) {
    table($("tracking"), [["flight", flight.id], ["outcome", report.outcome], ...Object.entries(report.tracking),
      ["setpoints sent", report.setpoints_sent]]);
  } else if (report) {
    table($("tracking"), [["flight", flight.id], ["outcome", report.outcome], ["tracking", "no samples"]]);
  }
}

async function flightCommand(verb, body) {
  if (!state.flightId) throw new Error(`${verb}: no flight selected (fly first)`);
  const flight = await api("POST", `/flights/${state.flightId}/${verb}`, body);
  log(`flight ${state.flightId}: ${verb} -> flight ${flight.id} ${flight.status}`);
  showFlight(flight);
}

async function vehicleCommand(actionName) {
  const vid = selectedVehicle();
  if (!vid) throw new Error(`${actionName}: register or choose a vehicle first`);
  const body = { action: actionName };
  if (timeScale() !== undefined) body.time_scale = timeScale();
  const out = await api("POST", `/vehicles/${vid}/commands`, body);
  log(`vehicle ${vid}: ${out.message}`);
}

// The live stream ----------------------------------------------------------------------

let activeFlights = new Set();

function onSnapshot(snap) {
  const rows = [];
  for (const v of snap.vehicles) {
    view.updateVehicle(v);
    const fixed = (value, digits) => (value == null ? "?" : value.toFixed(digits));
    const row = document.createElement("div");
    row.dataset.vehicleId = String(v.vehicle_id);
    if (v.position_m) [row.dataset.x, row.dataset.y] = v.position_m.map(String);
    const pos = v.position_m ? v.position_m.map((c) => c.toFixed(1)).join(", ") : "?";
    const member = view.memberOf(v.vehicle_id);
    if (member) {
      row.className = `team-member ${member.cls}`;
      row.style.borderLeftColor = member.colour;
    }
    row.textContent = (member ? `${member.name}: ` : "") +
      `vehicle ${v.vehicle_id}: ${v.mode}${v.armed ? " armed" : ""} (${pos}) m, ` +
      `alt ${fixed(v.altitude_m, 1)} m, hdg ${fixed(v.heading_deg, 0)}` +
      (v.lat_deg == null ? "" : `, ${v.lat_deg.toFixed(6)}° ${v.lon_deg.toFixed(6)}°`);
    rows.push(row);
  }
  $("vehicles").replaceChildren(...rows);
  const vid = selectedVehicle();
  showAirState(vid, snap.vehicles.find((v) => v.vehicle_id === vid) || null);
  const now = new Set();
  for (const f of snap.flights) {
    now.add(f.flight_id);
    // a team's member flights are shown by the Team panel
    const shown = f.mission_id === state.missionId && !team.active;
    if (shown && (state.flightId === null || f.flight_id >= state.flightId)) {
      if (f.flight_id !== state.flightId) {
        state.flightAdaptive = null;  // started elsewhere: its first read says
        $("flight-replans").hidden = true;
      }
      state.flightId = f.flight_id;
      $("flight-status").textContent = `flight ${f.flight_id} (vehicle ${f.vehicle_id}): ${f.phase} ` +
        `${Math.round(f.fraction * 100)}% t = ${f.plan_time_s.toFixed(1)} s`;
      $("flight-status").dataset.status = "flying";
    }
  }
  for (const id of activeFlights) {
    if (!now.has(id) && id === state.flightId) api("GET", `/flights/${id}`).then(showFlight).catch(showError);
  }
  activeFlights = now;
  team.onSnapshot(snap);
  // A new peak means new scans: redraw now. Scans that see no probability mass leave the
  // peak as it was, so while the mission is flown the map is also redrawn every second.
  const peak = snap.maps.find((m) => m.mission_id === state.missionId);
  const key = peak ? `${peak.peak.cell}:${peak.peak.probability}` : null;
  const flown = snap.flights.some((f) => f.mission_id === state.missionId);
  if ((peak && key !== state.peakKey) || (flown && Date.now() - state.lastMapAt > 1000)) requestMap();
  if (peak) state.peakKey = key;
}

function connect() {
  const socket = new WebSocket(streamUrl());
  socket.onmessage = (event) => onSnapshot(JSON.parse(event.data));
  socket.onopen = () => log("live stream connected");
  socket.onclose = () => {
    log("live stream closed; reconnecting", true);
    setTimeout(connect, 1000);
  };
}

// Controls ---------------------------------------------------------------------------

action("scenario-load", async () => {
  const name = $("scenario-select").value;
  if (!name) throw new Error("choose a scenario first");
  await createMission(await api("GET", `/scenarios/${encodeURIComponent(name)}`), `scenario ${name}`);
});

$("mission-file").addEventListener("change", async (event) => {
  clearError();
  const file = event.target.files[0];
  if (!file) return;
  try {
    let body;
    try {
      body = JSON.parse(await file.text());
    } catch (exc) {
      throw new Error(`${file.name} is not JSON: ${exc.message}`);
    }
    await createMission(body, `file ${file.name}`);
  } catch (exc) {
    showError(exc);
  } finally {
    event.target.value = "";
  }
});

$("mission-select").addEventListener("change", () => {
  clearError();
  selectMission(Number($("mission-select").value) || null).catch(showError);
});

action("plan", async () => {
  if (!state.missionId) throw new Error("plan: load or choose a mission first");
  await watchJob(await api("POST", `/missions/${state.missionId}/plan`));
});

action("token-save", async () => {
  setToken($("token").value.trim());
  $("token").value = "";
  $("token-state").textContent = await credentialState();
});

action("vehicle-register", async () => {
  const body = { url: $("vehicle-url").value.trim() };
  if ($("vehicle-name").value.trim()) body.name = $("vehicle-name").value.trim();
  const row = await api("POST", "/vehicles", body);
  log(`vehicle ${row.id} (${row.name}) registered at ${row.url}`);
  await refreshVehicles();
  $("vehicle-select").value = String(row.id);
  await refreshAirState();
});

$("vehicle-select").addEventListener("change", () => {
  clearError();
  refreshAirState().catch(showError);
});

action("fly", async () => {
  const vid = selectedVehicle();
  if (!state.missionId || !vid) throw new Error("fly: choose a planned mission and a vehicle first");
  const body = { mission_id: state.missionId, vehicle_id: vid, policy: $("policy").value };
  if (timeScale() !== undefined) body.time_scale = timeScale();
  if ($("adaptive").checked) body.adaptive = true;
  if ($("set-limits").checked) body.set_vehicle_limits = true;
  if ($("airborne").checked) body.airborne = true;
  const flight = await api("POST", "/flights", body);
  log(`flight ${flight.id} started: mission ${flight.mission_id} on vehicle ${vid}` +
    (body.airborne ? ", taken over in the air" : ""));
  showFlight(flight);
});

action("hold", () => flightCommand("hold"));
action("resume", () => {
  const body = { set_vehicle_limits: $("set-limits").checked };
  if (timeScale() !== undefined) body.time_scale = timeScale();
  return flightCommand("resume", body);
});
action("abort", () => flightCommand("abort"));
action("land", () => vehicleCommand("land"));
action("rtl", () => vehicleCommand("rtl"));

action("team-fly", () => team.fly());
for (const verb of ["hold", "resume", "abort", "rtl"]) action(`team-${verb}`, () => team.command(verb));

action("replan", async () => {
  const vid = selectedVehicle();
  if (!state.missionId || !vid) throw new Error("replan: choose a mission and the vehicle flying it");
  const body = { vehicle_id: vid, fly: $("replan-fly").checked };
  const duration = $("replan-duration").value.trim();
  if (duration !== "") body.duration_s = Number(duration);
  if (timeScale() !== undefined) body.time_scale = timeScale();
  await watchJob(await api("POST", `/missions/${state.missionId}/replan`, body));
});

// Start ------------------------------------------------------------------------------

async function start() {
  $("token-state").textContent = await credentialState();
  const scenarios = await apiAll("/scenarios");
  $("scenario-select").replaceChildren(...scenarios.map((s) => new Option(s.name, s.name)));
  await Promise.all([refreshMissions(), refreshVehicles()]);
  connect();
  setInterval(() => {
    Promise.all([refreshMissions(), refreshVehicles(), followJobs(), refreshMap(), refreshFlight(), team.reload(false)])
      .catch((exc) => log(exc.message, true));
  }, 3000);
}

start().catch(showError);
