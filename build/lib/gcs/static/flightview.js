// What the Flight panel says about the chosen vehicle and the shown flight: pure functions of
// the service's answers (a vehicle's live state, a flight with its replans), no DOM.

// Armed and at least this high, a vehicle can be taken over in the air (the service's bound;
// it also wants the vehicle in its setpoint or hold mode, and says so when it is not).
export const HANDOVER_ALTITUDE_M = 2;

export function inAir(s) {
  return Boolean(s && s.connected && s.armed && s.altitude_m != null && s.altitude_m >= HANDOVER_ALTITUDE_M);
}

// "vehicle 1 in the air: OFFBOARD armed, alt 10.0 m"
export function airStateText(vid, s) {
  if (!vid) return "no vehicle";
  if (!s || !s.connected) return `vehicle ${vid}: no link`;
  const alt = s.altitude_m == null ? "?" : s.altitude_m.toFixed(1);
  return `vehicle ${vid} ${inAir(s) ? "in the air" : "on the ground"}: ${s.mode}${s.armed ? " armed" : ""}, alt ${alt} m`;
}

// An adaptive flight's replans: how many were tried, how many flown, and the last one.
// null for a flight that is not adaptive; counts are null where the replans were left out.
export function replanSummary(flight) {
  if (!flight.adaptive) return null;
  const replans = flight.adaptive.replans;
  if (!replans) return { tried: null, accepted: null, text: "adaptive" };
  const accepted = replans.filter((r) => r.accepted).length;
  let text = `adaptive: replans ${replans.length}, accepted ${accepted}`;
  const last = replans[replans.length - 1];
  if (last) {
    const j = (v) => (v == null ? "?" : Number(v.toPrecision(5)).toString());
    text += `\nlast #${last.seq} (${last.reason}): ` +
      (last.accepted ? `flown, J ${j(last.j_before)} -> ${j(last.j_after)}` : `not flown: ${last.message}`);
  }
  return { tried: replans.length, accepted, text };
}
