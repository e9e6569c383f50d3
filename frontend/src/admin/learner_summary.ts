// A live learner in one line for a researcher (GET .../learner: `kind` and the learner's
// introspect() figures, which differ per kind): what it has learned and how big it is,
// and for the temporal ROGER its consolidations; on the study route, whether it is the live
// trial's or the one a trial saved at its end. Pure, so the tests read it directly.

export type LearnerInfo = { kind: string } & Record<string, unknown>;

const NAMES: Record<string, string> = { sogp: "SOGP", roger: "ROGER", roger_temporal: "temporal ROGER", lwpr: "LWPR" };

function num(v: unknown): number | null {
  return typeof v === "number" && Number.isFinite(v) ? v : null;
}

function count(n: number, one: string, many = `${one}s`): string {
  return `${n} ${n === 1 ? one : many}`;
}

export function learnerSummary(info: LearnerInfo): string {
  const parts = [NAMES[info.kind] ?? info.kind];
  // the study route says whose: the live trial's, or the one a trial saved at its end
  const trial = num(info.trial_index);
  const policy = num(info.policy_id);
  if (info.live === false) parts.push(`trial ${trial ?? "?"}, ended (saved as policy ${policy ?? "?"})`);
  else if (info.live === true && trial !== null) parts.push(`trial ${trial}, live`);
  const seen = num(info.points_seen);
  if (seen !== null) parts.push(`${count(seen, "point")} learned`);
  const bv = num(info.basis_vectors);
  if (info.kind === "sogp" && bv !== null) {
    const cap = num(info.capacity);
    parts.push(cap === null ? count(bv, "basis vector") : `${bv} / ${cap} basis vectors`);
  }
  const perParticle = Array.isArray(info.points_per_expert) ? info.points_per_expert.length : null;
  if (perParticle !== null) {
    const distinct = num(info.distinct_experts);
    parts.push(count(perParticle, "expert") + (distinct === null ? "" : ` (best particle; ${distinct} distinct)`));
  }
  const active = num(info.active_expert);
  if (active !== null) parts.push(`active expert ${active}`);
  const trans = num(info.transitions);
  if (trans !== null) parts.push(count(trans, "transition"));
  const rfs = num(info.receptive_fields);
  if (rfs !== null) parts.push(count(rfs, "receptive field"));
  const c = info.consolidation as { running?: unknown; done?: unknown; failed?: unknown; skipped?: unknown } | undefined;
  if (c !== undefined && c !== null && typeof c === "object") {
    const done = num(c.done) ?? 0;
    const failed = num(c.failed) ?? 0;
    const skipped = num(c.skipped) ?? 0;
    parts.push(`consolidations: ${done} done${failed > 0 ? `, ${failed} failed` : ""}`
      + `${skipped > 0 ? `, ${skipped} skipped (window full)` : ""}${c.running === true ? ", one running" : ""}`);
  }
  const mem = num(info.memory_bytes);
  if (mem !== null) parts.push(mem >= 1 << 20 ? `${(mem / (1 << 20)).toFixed(1)} MB` : `${Math.round(mem / 1024)} kB`);
  return parts.join(" · ");
}
