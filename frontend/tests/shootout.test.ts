import { describe, expect, it } from "vitest";
import { shootoutCells, type ShootoutRow } from "../src/leaderboard/leaderboard.ts";
import { challengeLabel, resultText, scoreText, shotText, type Opponent, type ShootoutOut } from "../src/shootout/shootout.ts";

const so = (over: Partial<ShootoutOut> = {}): ShootoutOut => ({
  id: 1, scope: "aibo/goalie", robot: "crowd robot (goalie, version 2)", version_number: 2,
  human_role: "scorer", robot_role: "goalie", locations: [3, 8, 1, 12, 5], shot_seconds: 30,
  state: "playing", played: 2, human_points: 1, robot_points: 1, winner: null, shots: [],
  session_id: "s", websocket: "/ws/sessions/s", ...over,
});

describe("shootout", () => {
  it("names the challenge by the role the person plays", () => {
    const o: Opponent = { scope: "aibo/goalie", robot: "crowd robot (goalie, version 2)", version_number: 2, task: "goalie",
      robot_role: "goalie", human_role: "scorer", field_test_rate: 0.5 };
    expect(challengeLabel(o)).toBe("Shoot past the crowd robot (goalie, version 2)");
    expect(challengeLabel({ ...o, human_role: "goalie", robot_role: "scorer" })).toMatch(/^Keep goal against/);
  });

  it("tells the shot and the score while playing, the result at the end", () => {
    expect(scoreText(so())).toBe("You 1 – 1 Robot");
    expect(shotText(so())).toBe("Shot 3 of 5");
    expect(shotText(so({ played: 5 }))).toBe("Shot 5 of 5");
    expect(shotText(so({ state: "finished", played: 5 }))).toBe("5 of 5 shots played");
    expect(resultText(so({ state: "finished", played: 5, human_points: 3, robot_points: 2, winner: "human" })))
      .toBe("You won 3 – 2 against the crowd robot (goalie, version 2)!");
    expect(resultText(so({ state: "finished", played: 5, human_points: 1, robot_points: 4, winner: "robot" })))
      .toBe("The crowd robot (goalie, version 2) won 1 – 4.");
    expect(resultText(so({ state: "abandoned" }))).toMatch(/left after 2 shots/);
  });

  it("lists a shootout on the leaderboard from the person's side", () => {
    const r: ShootoutRow = { id: 4, name: "ada", you: true, robot: "crowd robot (ugs, version 1)", scope: "aibo/ugs",
      human_role: "goalie", human_points: 3, robot_points: 2, shots: 5, winner: "human", finished_at: null };
    expect(shootoutCells(r)).toEqual(["ada (you)", "keeping goal", "3 – 2", "crowd robot (ugs, version 1)", "person"]);
  });
});
