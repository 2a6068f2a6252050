// The disturbance readout of repetitive control on estimated periods (docs/architecture.md §2,
// "Physiological disturbance rejection"): the cardiac and respiratory periods the estimators
// locked to (null: not locked) and whether each learner compensates.

function rhythm(name, periodS, engaged) {
  const digits = periodS < 2 ? 3 : 2;
  const perMin = (60 / periodS).toFixed(periodS < 2 ? 0 : 1);
  return `${name} ${periodS.toFixed(digits)} s (${perMin} /min), ${engaged ? "engaged" : "off"}`;
}

/** The readout for a telemetry frame's `controller` section. */
export function disturbanceText(c) {
  const parts = [];
  if (Number.isFinite(c?.disturbance_period_s)) {
    parts.push(rhythm("cardiac", c.disturbance_period_s, c.compensation_engaged));
  }
  if (Number.isFinite(c?.respiratory_period_s)) {
    parts.push(rhythm("respiratory", c.respiratory_period_s, c.respiratory_engaged));
  }
  return parts.length ? `disturbance period: ${parts.join("; ")}` : "disturbance period: not locked";
}
