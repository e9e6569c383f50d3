import { describe, expect, it } from "vitest";
import { locationCells, rankText, type Leaderboard, type LeaderboardEntry } from "../src/leaderboard/leaderboard.ts";

function entry(rank: number, goals: number, attempts: number, you = false): LeaderboardEntry {
  const g = Array(13).fill(0);
  const a = Array(13).fill(0);
  g[0] = goals;
  a[0] = attempts;
  return { rank, kind: "human", name: `p${rank}`, policy_id: null, you, goals, attempts, seconds: 10, locations_scored: goals > 0 ? 1 : 0, goals_per_location: g, attempts_per_location: a };
}

describe("leaderboard", () => {
  it("states the viewer's rank out of all competitors", () => {
    const me = entry(2, 1, 3, true);
    const board: Leaderboard = { task: "score", locations: 13, total: 7, entries: [entry(1, 4, 5)], me };
    expect(rankText(board)).toBe("2 of 7 · 1 goal in 3 attempts");
    expect(rankText({ ...board, me: entry(5, 2, 1, true) })).toBe("5 of 7 · 2 goals in 1 attempt");
    expect(rankText({ ...board, me: null })).toMatch(/no rank yet/);
  });

  it("shows goals/attempts per location and marks untried ones", () => {
    const cells = locationCells(entry(1, 2, 3));
    expect(cells).toHaveLength(13);
    expect(cells[0]).toBe("2/3");
    expect(cells.slice(1).every((c) => c === "·")).toBe(true);
  });
});
