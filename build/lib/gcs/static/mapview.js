// The map: Leaflet in L.CRS.Simple, one map unit = one metre of the mission frame
// (x east, y north; Leaflet's [lat, lng] is [y, x]). Layers: the probability map as a
// heatmap image, the area, obstacles, the plan (curve, control points, camera footprints),
// scans and detections, the map's peak, and each live vehicle with heading and trail. A team
// (mission file v3, team plan file) draws every member in its own colour, with a legend.

/* global L */

import { isTeamPlan, teamMembers } from "./team.js";

const SENSOR_DEFAULTS = { fov_deg: 120, range_min_m: 0, range_max_m: 20 };
const TRAIL_POINTS = 600;
const PLAN_COLOUR = "#f60";
const VEHICLE_COLOUR = "#ff0080";  // .vehicle-arrow in console.css
const TRAIL_COLOUR = "#c06";

const ll = (p) => L.latLng(p[1], p[0]);

// Bernstein polynomial on [0, T]: de Casteljau for the point, the hodograph for the velocity.
function casteljau(points, s) {
  let work = points.map((p) => [p[0], p[1]]);
  for (let r = work.length - 1; r > 0; r -= 1) {
    for (let i = 0; i < r; i += 1) {
      work[i] = [(1 - s) * work[i][0] + s * work[i + 1][0], (1 - s) * work[i][1] + s * work[i + 1][1]];
    }
  }
  return work[0];
}

// The curves of a plan file: one for v1, one per segment for v2 (composite plans).
export function planPieces(plan) {
  if (plan.segments) return plan.segments.map((seg) => ({ cpts: seg.control_points_m, duration_s: seg.duration_s }));
  return [{ cpts: plan.control_points_m, duration_s: plan.duration_s }];
}

function curveSample(cpts, duration, t) {
  const n = cpts.length - 1;
  const s = Math.min(Math.max(t / duration, 0), 1);
  const hodo = [];
  for (let i = 0; i < n; i += 1) {
    hodo.push([(n * (cpts[i + 1][0] - cpts[i][0])) / duration, (n * (cpts[i + 1][1] - cpts[i][1])) / duration]);
  }
  const v = n > 0 ? casteljau(hodo, s) : [0, 0];
  return { position: casteljau(cpts, s), psi: Math.atan2(v[1], v[0]) };
}

export function planSample(plan, t) {
  const pieces = planPieces(plan);
  let start = 0;
  let k = 0;
  while (k < pieces.length - 1 && t > start + pieces[k].duration_s) {
    start += pieces[k].duration_s;
    k += 1;
  }
  return curveSample(pieces[k].cpts, pieces[k].duration_s, t - start);
}

// Camera footprint: the annular sector in front of the vehicle (psi counter-clockwise from +x).
function footprint(position, psi, sensor) {
  const half = (sensor.fov_deg * Math.PI) / 360;
  const ring = [];
  const steps = 12;
  for (let i = 0; i <= steps; i += 1) {
    const a = psi - half + (2 * half * i) / steps;
    ring.push([position[0] + sensor.range_max_m * Math.cos(a), position[1] + sensor.range_max_m * Math.sin(a)]);
  }
  for (let i = steps; i >= 0; i -= 1) {
    const a = psi - half + (2 * half * i) / steps;
    ring.push([position[0] + sensor.range_min_m * Math.cos(a), position[1] + sensor.range_min_m * Math.sin(a)]);
  }
  return ring.map(ll);
}

// Colour ramp (dark blue -> green -> yellow) for a value in [0, 1].
function ramp(u) {
  const stops = [[0, [20, 30, 90]], [0.5, [30, 160, 120]], [1, [250, 230, 40]]];
  for (let i = 1; i < stops.length; i += 1) {
    if (u <= stops[i][0]) {
      const [u0, c0] = stops[i - 1];
      const [u1, c1] = stops[i];
      const w = (u - u0) / (u1 - u0);
      return c0.map((c, k) => Math.round(c + w * (c1[k] - c)));
    }
  }
  return stops[stops.length - 1][1];
}

export class MapView {
  constructor(element) {
    this.map = L.map(element, { crs: L.CRS.Simple, minZoom: -5, maxZoom: 6, zoomSnap: 0.25 });
    this.map.attributionControl.setPrefix('<a href="https://leafletjs.com">Leaflet</a>');
    this.layers = {};
    for (const name of ["area", "obstacles", "plan", "footprints", "scans", "peak", "vehicles"]) {
      this.layers[name] = L.layerGroup().addTo(this.map);
    }
    this.heat = null;
    this.vehicles = new Map();
    this.members = [];  // the shown team: [{name, colour, cls, ...}] (team.js teamMembers)
    this.crew = new Map();  // vehicle_id -> its team member, while a team flight is shown
    this.mapVersion = 0;
    const legend = L.control({ position: "topright" });
    legend.onAdd = () => {
      this.legend = L.DomUtil.create("div", "map-legend");
      this.legend.hidden = true;
      return this.legend;
    };
    legend.addTo(this.map);
    // The cursor's position in the mission frame (metres).
    const where = L.control({ position: "bottomleft" });
    where.onAdd = () => {
      this.cursor = L.DomUtil.create("div", "cursor-position");
      this.cursor.textContent = "x, y (m)";
      return this.cursor;
    };
    where.addTo(this.map);
    this.map.on("mousemove", (e) => {
      this.cursor.textContent = `x ${e.latlng.lng.toFixed(1)} m, y ${e.latlng.lat.toFixed(1)} m`;
    });
    L.control.layers(null, {
      "camera footprints": this.layers.footprints, scans: this.layers.scans, plan: this.layers.plan,
    }, { collapsed: true }).addTo(this.map);
  }

  setMission(mission) {
    for (const name of ["area", "obstacles", "plan", "footprints", "scans", "peak"]) this.layers[name].clearLayers();
    if (this.heat) this.heat.remove();
    this.heat = null;
    this.mission = mission;
    this.members = teamMembers(mission, null);
    this.showLegend();
    if (!mission) return;
    const a = mission.area;
    const outline = { color: "#444", weight: 1, fill: false, interactive: false };
    let bounds;
    if (a.kind === "polygon") {
      // a polygon area (mission file v2): its outer ring and its holes, one Leaflet polygon
      const rings = [a.vertices_m, ...(a.holes_m || [])].map((ring) => ring.map(ll));
      const area = L.polygon(rings, { ...outline, className: "search-area" }).addTo(this.layers.area);
      for (const hole of a.holes_m || []) {
        L.polygon(hole.map(ll), { ...outline, dashArray: "4 3", fill: true, fillColor: "#888", fillOpacity: 0.2,
          className: "search-area-hole" }).addTo(this.layers.area);
      }
      bounds = area.getBounds();
    } else {
      bounds = L.latLngBounds([a.y_min_m, a.x_min_m], [a.y_max_m, a.x_max_m]);
      L.rectangle(bounds, outline).addTo(this.layers.area);
    }
    for (const ob of mission.obstacles || []) {
      const style = { color: "#b22", weight: 2, fillColor: "#b22", fillOpacity: 0.35, className: "obstacle" };
      if (ob.kind === "circle") L.circle(ll(ob.center_m), { radius: ob.radius_m, ...style }).addTo(this.layers.obstacles);
      else L.polygon(ob.vertices_m.map(ll), style).addTo(this.layers.obstacles);
    }
    const ends = this.members.length ? this.members
      : [{ name: "", colour: null, cls: "", start: mission.start, goal: mission.goal }];
    for (const m of ends) {
      const label = m.name ? `${m.name} ` : "";
      const style = (fallback) => ({ radius: 5, color: m.colour || fallback, fillOpacity: 1,
        className: m.name ? `team-end ${m.cls}` : "" });
      if (m.start) L.circleMarker(ll(m.start.position_m), style("#070")).bindTooltip(`${label}start`).addTo(this.layers.area);
      if (m.goal) L.circleMarker(ll(m.goal.position_m), style("#007")).bindTooltip(`${label}goal`).addTo(this.layers.area);
    }
    this.map.fitBounds(bounds.pad(0.05));
  }

  // The legend of the shown team: each member's colour, name and the vehicle flying it.
  showLegend() {
    this.legend.hidden = this.members.length === 0;
    const flying = new Map([...this.crew].map(([vid, m]) => [m.name, vid]));
    this.legend.replaceChildren(...this.members.map((m) => {
      const entry = L.DomUtil.create("div", `legend-entry ${m.cls}`);
      const swatch = L.DomUtil.create("span", "swatch", entry);
      swatch.style.background = m.colour;
      entry.append(flying.has(m.name) ? `${m.name} (vehicle ${flying.get(m.name)})` : m.name);
      return entry;
    }));
  }

  // A plan file v1 or v2 as one orange curve; a team plan file as every member's curve in its
  // colour (class `plan-curve member-NAME`), each with its control points and footprints.
  setPlan(plan) {
    this.layers.plan.clearLayers();
    this.layers.footprints.clearLayers();
    if (!plan) return;
    if (!isTeamPlan(plan)) {
      this.drawPlan(plan, { name: "", colour: PLAN_COLOUR, cls: "", sensor: null });
      return;
    }
    if (!this.members.length) this.members = teamMembers(null, plan);
    for (const v of plan.vehicles) {
      const member = this.members.find((m) => m.name === v.name) || { name: v.name, colour: PLAN_COLOUR, cls: "" };
      this.drawPlan(v.plan, member);
    }
    // each pair's closest approach found by the certificate: the two positions at that instant
    const planOf = new Map(plan.vehicles.map((v) => [v.name, v.plan]));
    for (const pair of plan.certificate.pairs) {
      const ends = [pair.first, pair.second].map((name) => ll(planSample(planOf.get(name), pair.at_time_s).position));
      L.polyline(ends, { color: pair.holds ? "#ddd" : "#f22", weight: 2, dashArray: "2 3",
        className: pair.holds ? "closest-approach" : "closest-approach too-close" })
        .bindTooltip(`${pair.first}-${pair.second}: ${pair.min_separation_sampled_m.toFixed(2)} m apart at ` +
          `t ${pair.at_time_s.toFixed(1)} s (separation ${plan.certificate.separation_m} m)`).addTo(this.layers.plan);
    }
    this.showLegend();
  }

  drawPlan(plan, member) {
    const { name, colour, cls } = member;
    const pieces = planPieces(plan);
    const steps = Math.min(4000, Math.max(200, 24 * pieces.length));  // a composite plan: enough per segment
    const curve = [];
    for (let i = 0; i <= steps; i += 1) curve.push(ll(planSample(plan, (plan.duration_s * i) / steps).position));
    const line = L.polyline(curve, { color: colour, weight: 3, className: `plan-curve ${cls}`.trim() }).addTo(this.layers.plan);
    if (name) line.bindTooltip(name + (plan.objective == null ? "" : `: J ${plan.objective.toPrecision(3)}`), { sticky: true });
    const points = pieces.flatMap((piece) => piece.cpts);
    L.polyline(points.map(ll), { color: colour, weight: 1, dashArray: "4 4" }).addTo(this.layers.plan);
    const label = name ? `${name} control point` : "control point";
    points.forEach((p, i) => {
      L.circleMarker(ll(p), { radius: 4, color: colour, fillColor: "#fff", fillOpacity: 1, weight: 2 })
        .bindTooltip(`${label} ${i}: (${p[0].toFixed(1)}, ${p[1].toFixed(1)}) m`).addTo(this.layers.plan);
    });
    const sensor = { ...SENSOR_DEFAULTS, ...((this.mission && this.mission.sensor) || {}), ...(member.sensor || {}) };
    for (let i = 0; i <= 10; i += 1) {
      const { position, psi } = planSample(plan, (plan.duration_s * i) / 10);
      L.polygon(footprint(position, psi, sensor), {
        color: name ? colour : "#fa3", weight: 1, fillOpacity: 0.08, interactive: false,
        className: `footprint ${cls}`.trim(),
      }).addTo(this.layers.footprints);
    }
  }

  // The probability map (MapOut): a canvas image of n x n cells centred on the grid nodes.
  setProbability(out) {
    const { grid, values } = out;
    const n = grid.n;
    const canvas = document.createElement("canvas");
    canvas.width = n;
    canvas.height = n;
    const ctx = canvas.getContext("2d");
    const image = ctx.createImageData(n, n);
    const top = Math.max(...values) || 1;
    for (let row = 0; row < n; row += 1) {
      for (let col = 0; col < n; col += 1) {
        const v = values[row * n + col];
        const k = ((n - 1 - row) * n + col) * 4; // y rows from y_min: the first row is the bottom
        const [r, g, b] = ramp(Math.sqrt(v / top));
        image.data.set([r, g, b, v > 0 ? 200 : 0], k);
      }
    }
    ctx.putImageData(image, 0, 0);
    const hx = (grid.x_max_m - grid.x_min_m) / (2 * (n - 1));
    const hy = (grid.y_max_m - grid.y_min_m) / (2 * (n - 1));
    const bounds = [[grid.y_min_m - hy, grid.x_min_m - hx], [grid.y_max_m + hy, grid.x_max_m + hx]];
    const url = canvas.toDataURL("image/png");
    if (this.heat) this.heat.setUrl(url).setBounds(L.latLngBounds(bounds));
    else this.heat = L.imageOverlay(url, bounds, { className: "heatmap", opacity: 0.85 }).addTo(this.map);
    this.heat.bringToBack();
    this.mapVersion += 1;
    this.heat.getElement().dataset.version = String(this.mapVersion);
    this.setPeak(out.peak);
  }

  setPeak(peak) {
    this.layers.peak.clearLayers();
    if (!peak) return;
    L.circleMarker(ll(peak.position_m), { radius: 9, color: "#fff", weight: 3, fill: false, className: "peak" })
      .bindTooltip(`peak p = ${peak.probability.toFixed(4)}`).addTo(this.layers.peak);
  }

  setScans(scans) {
    this.layers.scans.clearLayers();
    for (const s of scans) {
      const hit = s.detections > 0;
      L.circleMarker(ll(s.position_m), {
        radius: hit ? 6 : 4, color: hit ? "#f0f" : "#0ff", weight: 1, fillOpacity: 1,
        className: hit ? "scan detection" : "scan",
      }).bindTooltip(`scan ${s.id} at t = ${s.time_s} s: ${s.detections} detection(s)`).addTo(this.layers.scans);
    }
  }

  // The vehicles of a shown team flight: vehicle_id -> member name; their markers and trails
  // take the member's colour and a permanent label. An empty map drops the labels.
  setCrew(nameOf) {
    this.crew = new Map();
    for (const [vid, name] of nameOf) {
      const member = this.members.find((m) => m.name === name);
      if (member) this.crew.set(vid, member);
    }
    for (const [vid, v] of this.vehicles) this.styleVehicle(vid, v);
    this.showLegend();
  }

  memberOf(vid) {
    return this.crew.get(vid) || null;
  }

  styleVehicle(vid, v) {
    const member = this.crew.get(vid) || null;
    if (v.member === member) return;  // a new vehicle's member is undefined: styled once
    if (v.member) v.trail.getElement().classList.remove(v.member.cls);
    v.member = member;
    v.trail.setStyle({ color: member ? member.colour : TRAIL_COLOUR });
    if (member) v.trail.getElement().classList.add(member.cls);
    const arrow = v.marker.getElement() && v.marker.getElement().querySelector(".vehicle-arrow");
    if (arrow) {
      arrow.className = member ? `vehicle-arrow ${member.cls}` : "vehicle-arrow";
      arrow.style.background = member ? member.colour : VEHICLE_COLOUR;
    }
    v.marker.unbindTooltip();
    if (!member) v.marker.bindTooltip(`vehicle ${vid}`);
    else {
      v.marker.bindTooltip(`${member.name} (vehicle ${vid})`, {
        permanent: true, direction: "right", offset: [12, 0], className: `vehicle-label ${member.cls}`,
      });
    }
  }

  // One vehicle of the stream snapshot: an arrow turned to its compass heading, and its trail.
  updateVehicle(state) {
    if (!state.position_m) return;
    let v = this.vehicles.get(state.vehicle_id);
    if (!v) {
      const icon = L.divIcon({
        className: "vehicle-icon",
        html: `<div class="vehicle-arrow" data-vehicle="${state.vehicle_id}"></div>`,
        iconSize: [22, 22], iconAnchor: [11, 11],
      });
      v = {
        marker: L.marker(ll(state.position_m), { icon, zIndexOffset: 1000 }).addTo(this.layers.vehicles),
        trail: L.polyline([], { color: TRAIL_COLOUR, weight: 2, className: "trail" }).addTo(this.layers.vehicles),
        member: undefined,
      };
      this.vehicles.set(state.vehicle_id, v);
      this.styleVehicle(state.vehicle_id, v);
    }
    v.marker.setLatLng(ll(state.position_m));
    const arrow = v.marker.getElement() && v.marker.getElement().querySelector(".vehicle-arrow");
    if (arrow) arrow.style.transform = `rotate(${state.heading_deg || 0}deg)`;
    const points = v.trail.getLatLngs();
    points.push(ll(state.position_m));
    if (points.length > TRAIL_POINTS) points.shift();
    v.trail.setLatLngs(points);
  }
}
