// A search team in the console: each member's colour and CSS class, the team plan's certificate
// as table rows, and what the Team panel says about a team flight. Pure functions of the
// mission, the team plan file (docs/formats.md#team-plan-file) and the service's team flight
// (GET /team-flights/{id}), no DOM.

// One colour per member, in the mission's team order (a team has at most 8), chosen to stand
// out from the heatmap's ramp, the obstacles' red and the single-vehicle plan's orange.
export const MEMBER_COLOURS = ["#00a0ff", "#ffb000", "#40e040", "#c040ff", "#00e0c0", "#ff6080", "#f0f0f0", "#8080ff"];

// Team flight statuses that can still change (GET /team-flights/{id}).
export const TEAM_LIVE = ["flying", "held"];

export const isTeamPlan = (plan) => Boolean(plan && plan.kind === "team");

// A member's CSS class: `member-alpha` (names are letters, digits and `_ . -`; the dot would
// need escaping in a selector, so it becomes `_`).
export const memberClass = (name) => `member-${String(name).replace(/[^A-Za-z0-9_-]/g, "_")}`;

// The team of a mission (file v3 `team`) or of a team plan, in its order:
// [{name, colour, cls, start, goal, sensor}]; [] for a single vehicle.
export function teamMembers(mission, plan) {
  const listed = (mission && mission.team && mission.team.vehicles) || (isTeamPlan(plan) ? plan.vehicles : []);
  return listed.map((v, i) => ({
    name: v.name, colour: MEMBER_COLOURS[i % MEMBER_COLOURS.length], cls: memberClass(v.name),
    start: v.start, goal: v.goal, sensor: v.sensor,
  }));
}

const fmt = (v, digits = 4) => (v == null ? "?" : Number(Number(v).toPrecision(digits)).toString());

// The Certificate panel for a team plan: [key, value, rowClass] rows. Every member's own plan
// (J alone, duration, certified speed range, feasibility), then every pair's certified minimum
// separation (a lower bound for every instant) against the mission's separation distance.
export function teamCertificateRows(planId, plan) {
  const cert = plan.certificate;
  const rows = [
    ["plan", `${planId} (team of ${plan.vehicles.length})`], ["feasible", plan.feasible, "team-feasible"],
    ["team J", plan.objective == null ? "?" : plan.objective], ["duration s", plan.duration_s],
    ["separation m", cert.separation_m],
  ];
  for (const v of plan.vehicles) {
    const c = v.plan.certificate || {};
    const speed = c.speed_min_m_s == null ? `<= ${fmt(c.speed_max_m_s)}` : `${fmt(c.speed_min_m_s)}-${fmt(c.speed_max_m_s)}`;
    rows.push([v.name, `J ${fmt(v.plan.objective)}, ${fmt(v.plan.duration_s)} s, speed ${speed} m/s` +
      (v.plan.feasible ? "" : ", NOT feasible"), `member-row ${memberClass(v.name)}`]);
  }
  for (const p of cert.pairs) {
    rows.push([`${p.first}-${p.second}`,
      `min >= ${fmt(p.min_separation_lower_bound_m)} m ${p.holds ? ">=" : "<"} ${fmt(cert.separation_m)} m` +
      ` (${fmt(p.min_separation_sampled_m)} m at t ${fmt(p.at_time_s, 3)} s)${p.holds ? "" : ": TOO CLOSE"}`,
      p.holds ? "separation-row" : "separation-row too-close"]);
  }
  for (const why of cert.violations || []) rows.push(["violation", why, "violation"]);
  rows.push(["solver", (plan.solver || {}).status]);
  return rows;
}

// "team flight 3: flying\n<message>\nstart gate: <...>"
export function teamFlightText(team) {
  const spread = team.plan_clock_spread_s == null ? "" : `\nplan clocks ${fmt(team.plan_clock_spread_s, 3)} s apart`;
  return `team flight ${team.id}: ${team.status}\n${team.message}\nstart gate: ${team.start_gate}${spread}`;
}

// "alpha (vehicle 1, flight 4): running 42% <message>"
export function memberText(m) {
  const flight = m.flight_id == null ? "no flight" : `flight ${m.flight_id}`;
  return `${m.name} (vehicle ${m.vehicle_id}, ${flight}): ${m.status || "?"} ${Math.round((m.progress || 0) * 100)}%` +
    (m.link_lost ? " LINK LOST" : "") + (m.message ? ` ${m.message}` : "");
}

// The answer to POST /team-flights/{id}/hold|resume|abort|rtl as one log line.
export function commandText(out) {
  const parts = out.results.map((r) => `${r.name} ${r.done ? "done" : "not done"}${r.message ? ` (${r.message})` : ""}`);
  return `team flight ${out.team_flight.id}: ${out.action} -> ${out.team_flight.status}; ${parts.join("; ")}`;
}

// The body of POST /team-flights from the operator's choices ({name: "vehicle id" or ""}):
// a member left unchosen is left out, so the service's refusal names it.
export function teamFlightBody(missionId, choices, options) {
  const vehicles = {};
  for (const [name, value] of Object.entries(choices)) if (value) vehicles[name] = Number(value);
  return { mission_id: missionId, vehicles, ...options };
}
