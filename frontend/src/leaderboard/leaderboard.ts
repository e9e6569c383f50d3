// The score leaderboard (GET /api/leaderboard?task=score): humans and policies ranked by
// goals from the 13 standard start locations, then fewest attempts, then least time; below
// it the newest shootout challenges, a person against a crowd robot. Any logged-in user
// may read it; #/leaderboard and the dashboard show the tables, the play page the user's
// rank.

import { api } from "../net/api.ts";
import { el } from "../ui/dom.ts";

export interface LeaderboardEntry {
  rank: number;
  kind: "human" | "policy" | "robot"; // robot: a crowd policy (docs/crowd.md)
  name: string;
  policy_id: number | null;
  you: boolean;
  goals: number;
  attempts: number;
  seconds: number;
  locations_scored: number;
  goals_per_location: number[];
  attempts_per_location: number[];
}

/** One finished shootout challenge (src/shootout/shootout.ts). */
export interface ShootoutRow {
  id: number;
  name: string;
  you: boolean;
  robot: string;
  scope: string;
  human_role: "scorer" | "goalie";
  human_points: number;
  robot_points: number;
  shots: number;
  winner: "human" | "robot" | "draw";
  finished_at: string | null;
}

export interface Leaderboard {
  task: "score";
  locations: number;
  total: number;
  entries: LeaderboardEntry[];
  me: LeaderboardEntry | null;
  shootouts?: ShootoutRow[];
  shootout_totals?: { human: number; robot: number; draw: number };
}

export function fetchLeaderboard(limit = 50): Promise<Leaderboard> {
  return api<Leaderboard>(`/api/leaderboard?task=score&limit=${limit}`);
}

/** "3 of 7 · 2 goals in 5 attempts", or why there is no rank yet. */
export function rankText(board: Leaderboard): string {
  const me = board.me;
  if (me === null) return "no rank yet: score from a start location";
  const g = me.goals === 1 ? "goal" : "goals";
  const a = me.attempts === 1 ? "attempt" : "attempts";
  return `${me.rank} of ${board.total} · ${me.goals} ${g} in ${me.attempts} ${a}`;
}

/** Goals per location as "g/a" cells; "·" where the competitor never tried. */
export function locationCells(e: LeaderboardEntry): string[] {
  return e.goals_per_location.map((g, i) => {
    const a = e.attempts_per_location[i] ?? 0;
    return a === 0 ? "·" : `${g}/${a}`;
  });
}

export function leaderboardTable(board: Leaderboard): HTMLElement {
  if (board.entries.length === 0) {
    return el("p", { id: "leaderboard-empty" }, "Nobody has played from the start locations yet.");
  }
  const locs = Array.from({ length: board.locations }, (_, i) => String(i + 1));
  const head = ["rank", "name", "", "goals", "attempts", "time", ...locs];
  return el("table", { id: "leaderboard-table", class: "data" },
    el("caption", {}, `Score: goals / attempts per start location (${board.total} competitors)`),
    el("thead", {}, el("tr", {}, ...head.map((h) => el("th", { scope: "col" }, h)))),
    el("tbody", {}, ...board.entries.map((e) =>
      el("tr", { "data-kind": e.kind, ...(e.you ? { class: "you", "aria-current": "true" } : {}) },
        el("td", {}, e.rank),
        el("td", {}, e.name, e.you ? " (you)" : ""),
        el("td", {}, e.kind),
        el("td", {}, e.goals),
        el("td", {}, e.attempts),
        el("td", {}, `${Math.round(e.seconds)} s`),
        ...locationCells(e).map((c) => el("td", {}, c)),
      ))),
  );
}

/** "3 – 2 (person)", from the person's side: who won, by how much. */
export function shootoutCells(r: ShootoutRow): string[] {
  const role = r.human_role === "scorer" ? "shooting" : "keeping goal";
  const won = r.winner === "human" ? "person" : r.winner === "robot" ? "robot" : "draw";
  return [r.name + (r.you ? " (you)" : ""), role, `${r.human_points} – ${r.robot_points}`, r.robot, won];
}

/** Person against robot, newest first, with the tally of who won. */
export function shootoutTable(board: Leaderboard): HTMLElement {
  const rows = board.shootouts ?? [];
  if (rows.length === 0) {
    return el("p", { id: "shootouts-empty" }, "No shootout against the crowd robot has been played yet.");
  }
  const t = board.shootout_totals ?? { human: 0, robot: 0, draw: 0 };
  return el("table", { id: "shootout-table", class: "data" },
    el("caption", {}, `Shootouts, person against crowd robot: people won ${t.human}, robots ${t.robot}, ${t.draw} drawn`),
    el("thead", {}, el("tr", {}, ...["person", "as", "score", "robot", "winner"].map((h) => el("th", { scope: "col" }, h)))),
    el("tbody", {}, ...rows.map((r) =>
      el("tr", { "data-shootout": String(r.id), "data-winner": r.winner, ...(r.you ? { class: "you", "aria-current": "true" } : {}) },
        ...shootoutCells(r).map((c) => el("td", {}, c))))),
  );
}

/** A panel that (re)loads the board on ``refresh()``; errors go to ``report``. */
export function leaderboardPanel(report: (e: unknown) => void): { node: HTMLElement; refresh: () => Promise<void> } {
  const body = el("div", { class: "scroll" });
  const duels = el("div", { class: "scroll" });
  const node = el("section", { id: "leaderboard", "aria-label": "leaderboard" }, el("h3", {}, "Leaderboard"), body, duels);
  const refresh = async (): Promise<void> => {
    try {
      const board = await fetchLeaderboard();
      body.replaceChildren(leaderboardTable(board));
      duels.replaceChildren(shootoutTable(board));
    } catch (e) {
      report(e);
    }
  };
  return { node, refresh };
}
