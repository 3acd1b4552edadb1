// The Team panel: for a mission with a team, a vehicle choice per member, Fly team
// (POST /team-flights) and hold, resume, abort, RTL for all; the shown team flight's status,
// start gate and members, read again while it flies. The map colours and labels the vehicles
// of the shown team flight by member.

import { api, apiLast } from "./api.js";
import { TEAM_LIVE, commandText, memberText, teamFlightBody, teamFlightText, teamMembers } from "./team.js";

const $ = (id) => document.getElementById(id);
const REFRESH_MS = 1000;  // while the team flight can change: the stream does not carry it

export class TeamPanel {
  // view: the MapView; log(text): the console's log; options(): {time_scale?, policy, set_vehicle_limits}
  constructor({ view, log, options }) {
    this.view = view;
    this.log = log;
    this.options = options;
    this.missionId = null;
    this.members = [];
    this.vehicles = [];
    this.vehiclesKey = "";
    this.team = null;  // the shown team flight
    this.busy = false;
    this.lastAt = 0;
  }

  get active() {
    return this.members.length > 0;
  }

  // A mission chosen (null for none): the panel shows for a team, with its latest team flight.
  async setMission(missionId, mission) {
    this.missionId = missionId;
    this.members = teamMembers(mission, null);
    this.team = null;
    this.view.setCrew(new Map());
    $("team").hidden = !this.active;
    $("team-status").textContent = "no team flight";
    $("team-status").dataset.status = "";
    $("team-members").replaceChildren();
    $("team-vehicles").replaceChildren();  // another team's choices do not carry over
    this.renderChoices();
    if (!this.active) return;
    const latest = await apiLast(`/team-flights?mission_id=${missionId}`);
    if (latest && missionId === this.missionId) this.show(latest);
  }

  // The registered vehicles ({id, name, connected}), as the choices of every member.
  // Redrawn only when the list changed, so an open choice is not closed under the operator.
  setVehicles(vehicles) {
    const key = JSON.stringify(vehicles.map((v) => [v.id, v.name, v.connected]));
    if (key === this.vehiclesKey) return;
    this.vehiclesKey = key;
    this.vehicles = vehicles;
    this.renderChoices();
  }

  // The operator's choice per member: {name: "vehicle id" or ""}.
  choices() {
    return Object.fromEntries([...$("team-vehicles").querySelectorAll("select")]
      .map((select) => [select.dataset.member, select.value]));
  }

  renderChoices() {
    const keep = this.choices();
    $("team-vehicles").replaceChildren(...this.members.map((m) => {
      const label = document.createElement("label");
      label.className = `team-choice ${m.cls}`;
      const swatch = document.createElement("span");
      swatch.className = "swatch";
      swatch.style.background = m.colour;
      const select = document.createElement("select");
      select.id = `team-vehicle-${m.cls}`;
      select.dataset.member = m.name;
      select.append(new Option("(choose a vehicle)", ""),
        ...this.vehicles.map((v) => new Option(`${v.id}: ${v.name}${v.connected ? "" : " (no link)"}`, v.id)));
      select.value = this.vehicles.some((v) => String(v.id) === keep[m.name]) ? keep[m.name] : "";
      label.append(swatch, `${m.name} `, select);
      return label;
    }));
  }

  async fly() {
    if (!this.active) throw new Error("fly team: choose a mission with a team first");
    const choices = this.choices();
    if (!Object.values(choices).some(Boolean)) {
      throw new Error(`fly team: choose a registered vehicle for each team member (${Object.keys(choices).join(", ")})`);
    }
    const team = await api("POST", "/team-flights", teamFlightBody(this.missionId, choices, this.options()));
    this.log(`team flight ${team.id} started: ` + team.members.map((m) => `${m.name} on vehicle ${m.vehicle_id}`).join(", "));
    this.show(team);
  }

  async command(verb) {
    if (!this.team) throw new Error(`${verb} team: no team flight shown (fly the team first)`);
    // a resume takes the Flight panel's time scale and limits switch; the others take no body
    const { time_scale: scale, set_vehicle_limits: limits } = this.options();
    const body = verb !== "resume" ? undefined
      : { set_vehicle_limits: limits, ...(scale === undefined ? {} : { time_scale: scale }) };
    const out = await api("POST", `/team-flights/${this.team.id}/${verb}`, body);
    this.log(commandText(out));
    this.show(out.team_flight);
  }

  show(team) {
    if (team.mission_id !== this.missionId) return;
    this.team = team;
    $("team-status").textContent = teamFlightText(team);
    $("team-status").dataset.status = team.status;
    $("team-status").dataset.teamFlight = String(team.id);
    $("team-status").dataset.startGate = team.start_gate;
    const byName = new Map(this.members.map((m) => [m.name, m]));
    $("team-members").replaceChildren(...team.members.map((m) => {
      const member = byName.get(m.name) || { cls: "", colour: "#888" };
      const row = document.createElement("div");
      row.className = `team-member ${member.cls}`;
      row.dataset.status = m.status || "";
      row.dataset.vehicleId = String(m.vehicle_id);
      row.style.borderLeftColor = member.colour;
      row.textContent = memberText(m);
      return row;
    }));
    this.view.setCrew(new Map(team.members.map((m) => [m.vehicle_id, m.name])));
  }

  // The stream says what flies. A flight of this mission that the shown team flight does not
  // list is a new team flight (started here or in another browser) or a member resumed: read
  // the mission's latest team flight. Otherwise read the shown one again while it can change.
  onSnapshot(snap) {
    if (!this.active) return;
    const known = new Set(this.team ? this.team.members.flatMap((m) => m.flights) : []);
    const fresh = snap.flights.some((f) => f.mission_id === this.missionId && !known.has(f.flight_id));
    this.reload(fresh).catch((exc) => this.log(exc.message, true));
  }

  // At most one read a second; `latest`: the mission's newest team flight, not the shown one.
  async reload(latest) {
    const live = this.team && TEAM_LIVE.includes(this.team.status);
    if (!(latest || live) || this.busy || Date.now() - this.lastAt < REFRESH_MS) return;
    this.busy = true;
    try {
      const team = latest || !this.team ? await apiLast(`/team-flights?mission_id=${this.missionId}`)
        : await api("GET", `/team-flights/${this.team.id}`);
      if (team) this.show(team);
    } finally {
      this.busy = false;
      this.lastAt = Date.now();
    }
  }
}
