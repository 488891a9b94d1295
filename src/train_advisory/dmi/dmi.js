// Driver display: connects to the stack's rosbridge endpoint (same host and port as this page)
// with roslibjs, and shows the advice, the plan ahead and the plan status, and from the
// replanner's diagnostics a journey it rejected (the current journey and plan are kept) and
// whether it is still preparing (loading or compiling its engine: no advice until it is ready).
// Advice the replanner marks stale (no train position within its stale_after_s), or advice that
// stops coming, is shown as paused: the action is blanked and a banner says how long the train
// position (from the diagnostics' state_age_s) or the advice has been missing.
// SI on the wire; km/h and kWh on the screen only.
"use strict";

const KMH_PER_MPS = 3.6;
const J_PER_KWH = 3.6e6;
const AHEAD_M = 10000;
const STATUS = ["ok", "degraded", "stale", "infeasible", "none"];
const $ = (id) => document.getElementById(id);

const REPLANNER = "train_advisory/replanner";   // its status in /diagnostics
const ADVICE_TIMEOUT_MS = 3000;                 // advice older than this on the screen is paused

// sampleTime: clock time of the replanner's latest train state (from its diagnostics), NaN when
// it has none (or no diagnostics came yet)
const state = { plan: null, advice: null, lastAdvice: 0, notice: "", preparing: false, sampleTime: NaN };
window.dmi = state;  // for tests and curious integrators

function fmt(x, digits) {
  return Number.isFinite(x) ? x.toFixed(digits) : "–";
}

const stampS = (t) => (t ? t.sec + t.nanosec * 1e-9 : NaN);

// why stale advice is stale, in the driver's words: the train position has been missing for so
// long (clock seconds, at the advice's time) or, unknown, just missing
function positionLost() {
  const a = state.advice;
  const age = a && a.header ? stampS(a.header.stamp) - state.sampleTime : NaN;
  return (Number.isFinite(age) && age >= 0 ? `No train position for ${age.toFixed(0)} s` : "No train position")
    + " — advice paused";
}

// `why`: the stale banner's text (default: the train position is missing)
function setStatus(code, reason, why) {
  const name = STATUS[code] || "none";
  const preparing = name === "none" && state.preparing;
  const badge = $("plan-status");
  badge.className = "badge " + name;
  badge.textContent = preparing ? "PREPARING" : name === "none" ? "NO PLAN" : "PLAN " + name.toUpperCase();
  badge.title = reason || "";
  const banner = $("banner");
  if (preparing) {
    banner.className = "banner preparing";
    banner.textContent = "Preparing the advisory — no advice yet";
  } else if (name === "stale") {
    banner.className = "banner stale";
    banner.textContent = why || positionLost();
  } else if (name === "degraded" || name === "infeasible") {
    banner.className = "banner " + name;
    banner.textContent = {
      degraded: "Plan degraded — last valid plan kept",
      infeasible: "Schedule cannot be met — fastest plan shown",
    }[name] + (reason ? ": " + reason : "");
  } else {
    banner.className = "banner hidden";
  }
  showAction(name === "stale" ? null : state.advice);
}

// the action box: the advice's action, or blank (paused) for null
function showAction(a) {
  const action = (a && a.action) || "none";
  $("action").className = "action " + action;
  $("action").textContent = action === "none" ? "—" : action.toUpperCase();
  $("u").textContent = a ? fmt(a.u, 2) : "–";
  $("next").textContent = a ? nextText(a) : "";
}

// the plan's next phase and where it begins: "then COAST in 2.3 km" (in metres under 1 km)
function nextText(a) {
  const d = a.next_action_distance_m;
  if (!a.next_action || a.next_action === "none" || !Number.isFinite(d)) return "";
  const where = d < 1000 ? `${Math.max(Math.round(d / 10) * 10, 0)} m` : `${fmt(d / 1000, 1)} km`;
  const speed = a.next_action === "hold" && Number.isFinite(a.next_target_speed_mps)
    ? ` at ${fmt(a.next_target_speed_mps * KMH_PER_MPS, 0)} km/h` : "";
  return `then ${a.next_action.toUpperCase()}${speed} in ${where}`;
}
state.nextText = nextText;

// The arrival the plan and the train's place on it predict ("arrives 3 s late"), and how likely the
// plan is on time when the replanner judges it against a calibration ("92 % on time").
function forecastText(a) {
  const late = a.predicted_arrival_error_s;
  if (!Number.isFinite(late)) return "–";
  const when = Math.abs(late) < 0.5 ? "arrives on time"
    : `arrives ${Math.abs(late).toFixed(0)} s ${late > 0 ? "late" : "early"}`;
  const p = a.on_time_probability;
  return Number.isFinite(p) ? `${when}, ${Math.round(p * 100)} % on time` : when;
}
state.forecastText = forecastText;

function onAdvice(a) {
  state.advice = a;
  state.lastAdvice = Date.now();
  $("speed").textContent = fmt(a.speed_mps * KMH_PER_MPS, 0);
  $("target").textContent = fmt(a.target_speed_mps * KMH_PER_MPS, 0);
  const ahead = a.time_ahead_s;
  $("ahead").textContent = !Number.isFinite(ahead) ? "–" : Math.abs(ahead) < 0.5 ? "on time"
    : (ahead >= 0 ? "+" : "−") + Math.abs(ahead).toFixed(0) + " s " + (ahead >= 0 ? "ahead" : "behind");
  $("forecast").textContent = forecastText(a);
  $("position").textContent = fmt(a.position_m / 1000, 2);
  $("consumed").textContent = fmt(a.consumed_energy_j / J_PER_KWH, 1);
  $("predicted").textContent = fmt(a.predicted_energy_j / J_PER_KWH, 1);
  setStatus(a.status, state.plan ? state.plan.status_reason : "");
  showRestriction();
  showZone(a);
  draw();
}

// The temporary speed restriction the train is in, or the next one ahead (within the plan), as
// {limit_mps, from_m, to_m, distance_m}: chainage from_m (where the train meets it) and to_m
// (where it ends), distance_m 0 when in it; null when there is none ahead. Positions are the
// line's chainage; the run may go towards decreasing chainage.
function nextRestriction(p, position_m) {
  const starts = (p && p.restriction_start_m) || [], ends = p.restriction_end_m || [], lim = p.restriction_limit_mps || [];
  if (!starts.length || starts.length !== ends.length || starts.length !== lim.length) return null;
  const dir = p.destination_m < p.planned_from_position_m ? -1 : 1;
  const here = dir * (Number.isFinite(position_m) ? position_m : p.planned_from_position_m);
  let best = null;
  for (let i = 0; i < starts.length; i++) {
    const a = Math.min(dir * starts[i], dir * ends[i]), b = Math.max(dir * starts[i], dir * ends[i]);
    if (b <= here) continue;                      // behind the train
    const d = Math.max(a - here, 0);
    if (best === null || d < best.distance_m) {
      best = { limit_mps: lim[i], from_m: dir * a, to_m: dir * b, distance_m: d };
    }
  }
  return best;
}
state.nextRestriction = nextRestriction;

function showRestriction() {
  const el = $("restriction");
  const r = state.plan ? nextRestriction(state.plan, state.advice ? state.advice.position_m : NaN) : null;
  if (!r) {
    el.className = "banner restriction hidden";
    el.textContent = "";
    return;
  }
  const where = `km ${fmt(r.from_m / 1000, 1)}–${fmt(r.to_m / 1000, 1)}`;
  el.className = "banner restriction";
  el.textContent = `Speed restriction ${fmt(r.limit_mps * KMH_PER_MPS, 0)} km/h ` +
    (r.distance_m > 0 ? `in ${fmt(r.distance_m / 1000, 1)} km (${where})` : `now, until km ${fmt(r.to_m / 1000, 1)}`);
}

// What the line imposes (the advice's notice: "coast through the neutral section at km 70.0") and
// the next passing window (a train ahead, a junction slot): "pass km 95.0 in 2 min 10 s to 2 min 40 s
// (plan: 2 min 25 s)". Times are clock times; shown from the advice's own stamp.
function zoneText(a) {
  const parts = [];
  if (a && a.notice) parts.push(a.notice.charAt(0).toUpperCase() + a.notice.slice(1));
  if (a && Number.isFinite(a.next_window_position_m)) {
    const now = a.header && a.header.stamp ? a.header.stamp.sec + a.header.stamp.nanosec * 1e-9 : NaN;
    const rel = (t) => {
      if (!Number.isFinite(t) || !Number.isFinite(now)) return "–";
      const d = Math.max(t - now, 0);
      return d >= 60 ? `${Math.floor(d / 60)} min ${Math.round(d % 60)} s` : `${Math.round(d)} s`;
    };
    const early = a.next_window_earliest_s, late = a.next_window_latest_s;
    const span = Number.isFinite(early) && Number.isFinite(late) ? `in ${rel(early)} to ${rel(late)}`
      : Number.isFinite(late) ? `within ${rel(late)}` : `not before ${rel(early)}`;
    parts.push(`Pass km ${fmt(a.next_window_position_m / 1000, 1)} ${span} (plan: ${rel(a.next_window_planned_s)})`);
  }
  return parts.join(" · ");
}
state.zoneText = zoneText;

function showZone(a) {
  const el = $("zone");
  const text = zoneText(a);
  el.className = text ? "banner zone" : "banner zone hidden";
  el.textContent = text;
}

function onPlan(p) {
  state.plan = p;
  $("journey").textContent = `${p.journey_id}: to ${fmt(p.destination_m / 1000, 1)} km, predicted ` +
    `${fmt(p.predicted_energy_j / J_PER_KWH, 0)} kWh, arrival error ${fmt(p.arrival_time_error_s, 1)} s`;
  if (!state.advice) setStatus(p.status, p.status_reason);
  showRestriction();
  draw();
}

// the replanner's journey notice: why the latest journey it received was rejected ("" once one is taken)
function onDiagnostics(d) {
  const status = (d.status || []).find((x) => x.name === REPLANNER);
  if (!status) return;
  const kv = Object.fromEntries((status.values || []).map((x) => [x.key, x.value]));
  state.notice = kv.journey_notice || "";
  state.sampleTime = stampS(d.header && d.header.stamp) - parseFloat(kv.state_age_s);   // NaN for "inf"
  const preparing = kv.ready === "false";
  if (preparing !== state.preparing) {
    state.preparing = preparing;
    const a = state.advice, p = state.plan;
    setStatus(a ? a.status : p ? p.status : STATUS.indexOf("none"), p ? p.status_reason : "");
    draw();
  }
  const notice = $("notice");
  if (state.notice) {
    notice.className = "banner notice";
    notice.textContent = "Journey not taken — " + state.notice.charAt(0).toUpperCase() + state.notice.slice(1);
  } else {
    notice.className = "banner notice hidden";
    notice.textContent = "";
  }
}

function draw() {
  const canvas = $("profile");
  const ctx = canvas.getContext("2d");
  const w = canvas.width, h = canvas.height, pad = 30;
  ctx.clearRect(0, 0, w, h);
  const p = state.plan, a = state.advice;
  if (!p || !p.segment_start_m || p.segment_start_m.length === 0) {
    ctx.fillStyle = "#777";
    ctx.fillText(state.preparing ? "preparing…" : "no plan yet", w / 2 - 30, h / 2);
    return;
  }
  // positions are the line's chainage; a train running towards decreasing chainage reads the
  // profile left to right too: every position is taken as `dir * chainage` (distance along the run)
  const dir = p.destination_m < p.planned_from_position_m ? -1 : 1;
  const along = (c) => dir * c;
  const s0 = a && Number.isFinite(a.position_m) && a.position_m >= 0 ? along(a.position_m)
    : along(p.planned_from_position_m);
  const s1 = Math.min(s0 + AHEAD_M, along(p.destination_m));
  const vmax = Math.max(...(p.speed_limit_mps || []).filter(Number.isFinite), ...p.planned_speed_mps, 1) * 1.1;
  const x = (s) => pad + (w - 2 * pad) * (s - s0) / Math.max(s1 - s0, 1);
  const y = (v) => h - pad - (h - 2 * pad) * v / vmax;
  ctx.strokeStyle = "#333";
  for (let kmh = 50; kmh < vmax * KMH_PER_MPS; kmh += 50) {
    ctx.beginPath(); ctx.moveTo(pad, y(kmh / KMH_PER_MPS)); ctx.lineTo(w - pad, y(kmh / KMH_PER_MPS)); ctx.stroke();
    ctx.fillStyle = "#666"; ctx.fillText(String(kmh), 2, y(kmh / KMH_PER_MPS) + 4);
  }
  const n = p.segment_start_m.length;
  if (p.speed_limit_mps && p.speed_limit_mps.length === n) {
    ctx.strokeStyle = "#ff5050"; ctx.lineWidth = 2; ctx.beginPath();
    let first = true;
    for (let i = 0; i < n; i++) {
      const a0 = Math.max(along(p.segment_start_m[i]), s0), a1 = Math.min(along(p.segment_end_m[i]), s1);
      if (a1 <= a0) continue;
      const v = p.speed_limit_mps[i];
      if (first) { ctx.moveTo(x(a0), y(v)); first = false; } else { ctx.lineTo(x(a0), y(v)); }
      ctx.lineTo(x(a1), y(v));
    }
    ctx.stroke();
  }
  ctx.strokeStyle = "#5ab0ff"; ctx.lineWidth = 2.5; ctx.beginPath();
  let started = false;
  for (let i = 0; i < n; i++) {
    const s = along(p.segment_start_m[i]);
    if (s < s0 - 200 || s > s1) continue;
    const px = x(Math.max(s, s0)), py = y(p.planned_speed_mps[i]);
    if (!started) { ctx.moveTo(px, py); started = true; } else { ctx.lineTo(px, py); }
  }
  ctx.stroke();
  if (a && Number.isFinite(a.speed_mps)) {
    ctx.fillStyle = "#ffd400";
    ctx.beginPath(); ctx.arc(x(s0), y(a.speed_mps), 6, 0, 2 * Math.PI); ctx.fill();
  }
  ctx.fillStyle = "#888";
  ctx.fillText(`${fmt(along(s0) / 1000, 1)} km`, pad, h - 8);
  ctx.fillText(`${fmt(along(s1) / 1000, 1)} km`, w - pad - 50, h - 8);
}

function connect() {
  const ros = new ROSLIB.Ros({ url: `ws://${location.host}` });
  ros.on("connection", () => {
    $("connection").className = "badge ok";
    $("connection").textContent = "connected";
    new ROSLIB.Topic({ ros, name: "/advisory/advice", messageType: "train_advisory_msgs/msg/Advice",
                       throttle_rate: 200, queue_length: 1 }).subscribe(onAdvice);
    new ROSLIB.Topic({ ros, name: "/advisory/plan", messageType: "train_advisory_msgs/msg/AdvisoryPlan",
                       queue_length: 1 }).subscribe(onPlan);
    // not throttled: several nodes publish there, a throttle could keep only another node's status
    new ROSLIB.Topic({ ros, name: "/diagnostics", messageType: "diagnostic_msgs/msg/DiagnosticArray",
                       throttle_rate: 0, queue_length: 5 }).subscribe(onDiagnostics);
  });
  ros.on("error", () => { $("connection").className = "badge bad"; $("connection").textContent = "error"; });
  ros.on("close", () => {
    $("connection").className = "badge bad";
    $("connection").textContent = "disconnected";
    setTimeout(connect, 2000);
  });
}

// advice that stops coming is stale, whatever its last status said
setInterval(() => {
  if (state.advice && Date.now() - state.lastAdvice > ADVICE_TIMEOUT_MS) {
    const s = ((Date.now() - state.lastAdvice) / 1000).toFixed(0);
    setStatus(2, "no advice for " + s + " s", `No advice for ${s} s — advice paused`);
  }
}, 1000);

$("ahead-km").textContent = String(AHEAD_M / 1000);
connect();
