import { describe, expect, it } from "vitest";
import { learnerSummary } from "../src/admin/learner_summary.ts";

describe("a participant's learner in one line", () => {
  it("names the kind and what it has learned, per kind", () => {
    expect(learnerSummary({ kind: "sogp", points_seen: 1, basis_vectors: 1, capacity: 300, memory_bytes: 2048 }))
      .toBe("SOGP · 1 point learned · 1 / 300 basis vectors · 2 kB");
    expect(learnerSummary({ kind: "roger_temporal", points_seen: 900, points_per_expert: [500, 400], distinct_experts: 7,
      active_expert: 1, transitions: 12, consolidation: { running: true, done: 2, failed: 1 }, memory_bytes: 3 * (1 << 20) }))
      .toBe("temporal ROGER · 900 points learned · 2 experts (best particle; 7 distinct) · active expert 1 · 12 transitions"
        + " · consolidations: 2 done, 1 failed, one running · 3.0 MB");
    expect(learnerSummary({ kind: "lwpr", points_seen: 0, receptive_fields: 0 })).toBe("LWPR · 0 points learned · 0 receptive fields");
  });
  it("counts the consolidations a full window skipped", () => {
    expect(learnerSummary({ kind: "roger_temporal", consolidation: { running: false, done: 3, failed: 0, skipped: 2 } }))
      .toBe("temporal ROGER · consolidations: 3 done, 2 skipped (window full)");
  });
  it("says whether it is the live trial's or a saved one", () => {
    expect(learnerSummary({ kind: "sogp", live: true, trial_index: 2, points_seen: 5 })).toBe("SOGP · trial 2, live · 5 points learned");
    expect(learnerSummary({ kind: "sogp", live: false, trial_index: 1, policy_id: 7, points_seen: 5 }))
      .toBe("SOGP · trial 1, ended (saved as policy 7) · 5 points learned");
  });
  it("shows what it does not know as nothing, never NaN or [object Object]", () => {
    const s = learnerSummary({ kind: "mystery", points_seen: "many", memory_bytes: NaN, consolidation: null });
    expect(s).toBe("mystery");
  });
});
