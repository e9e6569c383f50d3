import { describe, expect, it } from "vitest";
import { parseCsv, summarise } from "../src/admin/samples.ts";

describe("sample summaries", () => {
  it("parses the export CSV and counts control by source", () => {
    const csv = "tick,source,learner_confidence\n0,default,0\n1,demonstrator,0.2\n2,demonstrator,0.5\n3,learner,0.9\n";
    const rows = parseCsv(csv);
    expect(rows).toHaveLength(4);
    expect(rows[1]).toEqual({ tick: "1", source: "demonstrator", learner_confidence: "0.2" });
    const s = summarise(rows);
    expect(s.share).toEqual({ demonstrator: 2, learner: 1, default: 1 });
    expect(s.ticks).toEqual([0, 1, 2, 3]);
    expect(s.learnerConfidence).toEqual([0, 0.2, 0.5, 0.9]);
  });

  it("thins long logs evenly to at most maxPoints", () => {
    const lines = ["tick,source,learner_confidence"];
    for (let i = 0; i < 1000; i++) lines.push(`${i},learner,${i / 1000}`);
    const s = summarise(parseCsv(lines.join("\n")), 100);
    expect(s.ticks.length).toBeLessThanOrEqual(100);
    expect(s.ticks[0]).toBe(0);
    expect(s.ticks[1]).toBe(10);
    expect(s.n).toBe(1000);
    expect(parseCsv("")).toEqual([]);
  });
});

describe("replay", () => {
  it("rebuilds perception and applied action vectors of every logged tick in column order", async () => {
    const { replayTicks } = await import("../src/admin/replay.ts");
    const csv = [
      "tick,episode,source,perception.a,perception.b,demonstrator_action.u,action.u,action.v",
      "0,0,default,0.5,-2,,0,0",
      "1,0,demonstrator,0.25,1,0.3,0.3,-1",
    ].join("\n");
    const t = replayTicks(parseCsv(csv));
    expect(t).toEqual([
      { tick: 0, episode: 0, source: "default", perception: [0.5, -2], action: [0, 0] },
      { tick: 1, episode: 0, source: "demonstrator", perception: [0.25, 1], action: [0.3, -1] },
    ]);
    expect(replayTicks([])).toEqual([]);
  });
});
