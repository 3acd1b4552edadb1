// Unit tests of gcs/static/team.js under Node's own test runner (node --test): the pure
// functions behind the console's team drawing, certificate panel and Team panel.
import assert from "node:assert/strict";
import { test } from "node:test";

import {
  MEMBER_COLOURS, commandText, isTeamPlan, memberClass, memberText, teamCertificateRows, teamFlightBody,
  teamFlightText, teamMembers,
} from "../../gcs/static/team.js";

const MISSION = {
  version: 3,
  team: {
    separation_m: 10,
    vehicles: [
      { name: "alpha", start: { position_m: [5, 70] } },
      { name: "bravo", start: { position_m: [5, 100] }, goal: { position_m: [195, 100] }, sensor: { fov_deg: 90 } },
      { name: "c.3", start: { position_m: [5, 130] } },
    ],
  },
};

const memberPlan = (objective, feasible) => ({
  version: 2, duration_s: 30, objective, feasible,
  certificate: { speed_min_m_s: 16.5, speed_max_m_s: 17, turn_rate_max_deg_s: 145 },
});

const PLAN = {
  kind: "team", version: 1, duration_s: 30, objective: 0.25, feasible: false,
  vehicles: [{ name: "alpha", plan: memberPlan(0.5, true) }, { name: "bravo", plan: memberPlan(0.625, false) }],
  certificate: {
    separation_m: 10, violations: ["bravo: speed 18 m/s above 17 m/s"],
    pairs: [{ first: "alpha", second: "bravo", min_separation_lower_bound_m: 9.5, min_separation_sampled_m: 9.75,
      at_time_s: 4.5, holds: false }],
  },
  solver: { status: "not certified" },
};

test("members come in the mission's team order, each with its own colour and class", () => {
  const members = teamMembers(MISSION, null);
  assert.deepEqual(members.map((m) => [m.name, m.colour, m.cls]),
    [["alpha", MEMBER_COLOURS[0], "member-alpha"], ["bravo", MEMBER_COLOURS[1], "member-bravo"],
      ["c.3", MEMBER_COLOURS[2], "member-c_3"]]);
  assert.deepEqual(members[1].goal, { position_m: [195, 100] });
  assert.deepEqual(members[1].sensor, { fov_deg: 90 });
  assert.equal(new Set(MEMBER_COLOURS).size, 8, "a team has up to 8 vehicles: 8 distinct colours");
});

test("a team plan without its mission names the members; a single vehicle has none", () => {
  assert.deepEqual(teamMembers(null, PLAN).map((m) => m.name), ["alpha", "bravo"]);
  assert.deepEqual(teamMembers({ start: { position_m: [0, 0] } }, { control_points_m: [] }), []);
  assert.equal(isTeamPlan(PLAN), true);
  assert.equal(isTeamPlan({ version: 2, segments: [] }), false);
  assert.equal(isTeamPlan(null), false);
  assert.equal(memberClass("a-b_c.d"), "member-a-b_c_d");
});

test("the certificate rows: the team, every member's own plan, every pair against the separation", () => {
  const rows = teamCertificateRows(7, PLAN);
  const byKey = Object.fromEntries(rows.map(([key, value, cls]) => [key, { value, cls }]));
  assert.equal(byKey.plan.value, "7 (team of 2)");
  assert.equal(byKey.feasible.value, false);
  assert.equal(byKey["team J"].value, 0.25);
  assert.equal(byKey["separation m"].value, 10);
  assert.equal(byKey.alpha.value, "J 0.5, 30 s, speed 16.5-17 m/s");
  assert.equal(byKey.alpha.cls, "member-row member-alpha");
  assert.equal(byKey.bravo.value, "J 0.625, 30 s, speed 16.5-17 m/s, NOT feasible");
  assert.equal(byKey["alpha-bravo"].value, "min >= 9.5 m < 10 m (9.75 m at t 4.5 s): TOO CLOSE");
  assert.equal(byKey["alpha-bravo"].cls, "separation-row too-close");
  assert.equal(byKey.violation.value, "bravo: speed 18 m/s above 17 m/s");
  assert.equal(byKey.solver.value, "not certified");
  const held = structuredClone(PLAN);
  held.certificate.pairs[0] = { ...held.certificate.pairs[0], min_separation_lower_bound_m: 11.25, holds: true };
  const pair = teamCertificateRows(7, held).find(([key]) => key === "alpha-bravo");
  assert.deepEqual(pair.slice(1), ["min >= 11.25 m >= 10 m (9.75 m at t 4.5 s)", "separation-row"]);
});

test("the team flight body leaves an unchosen member out, for the service to name it", () => {
  assert.deepEqual(teamFlightBody(3, { alpha: "1", bravo: "" }, { policy: "hold", time_scale: 4 }),
    { mission_id: 3, vehicles: { alpha: 1 }, policy: "hold", time_scale: 4 });
  assert.deepEqual(teamFlightBody(3, { alpha: "1", bravo: "1" }, {}).vehicles, { alpha: 1, bravo: 1 });
});

test("the team flight, its members and a command's answer as text", () => {
  const team = { id: 2, status: "flying", message: "flying: alpha, bravo", start_gate: "waiting: alpha held",
    plan_clock_spread_s: null, members: [] };
  assert.equal(teamFlightText(team), "team flight 2: flying\nflying: alpha, bravo\nstart gate: waiting: alpha held");
  assert.match(teamFlightText({ ...team, plan_clock_spread_s: 0.125 }), /plan clocks 0.125 s apart$/);
  assert.equal(memberText({ name: "alpha", vehicle_id: 1, flight_id: 4, status: "running", progress: 0.42,
    message: "", link_lost: false }), "alpha (vehicle 1, flight 4): running 42%");
  assert.equal(memberText({ name: "bravo", vehicle_id: 2, flight_id: null, status: null, progress: 0,
    message: "lost", link_lost: true }), "bravo (vehicle 2, no flight): ? 0% LINK LOST lost");
  const out = { action: "hold", team_flight: { id: 2, status: "held" },
    results: [{ name: "alpha", done: true, message: "" }, { name: "bravo", done: false, message: "ended" }] };
  assert.equal(commandText(out), "team flight 2: hold -> held; alpha done; bravo not done (ended)");
});
