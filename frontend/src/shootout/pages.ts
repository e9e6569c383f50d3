// The app's shootout pages: #/leaderboard (the board, the shootouts, the challenge) and
// #/shootout/<id> (playing one, then its result beside the board's newest shootouts).

import { api, loadAuth } from "../net/api.ts";
import { fetchLeaderboard, leaderboardPanel, shootoutTable } from "../leaderboard/leaderboard.ts";
import { el } from "../ui/dom.ts";
import { challengePanel, playShootout, type ShootoutOut } from "./shootout.ts";

function startShootout(s: ShootoutOut): void {
  location.hash = `#/shootout/${s.id}`;
}

/** The leaderboard for everyone, with the challenge. */
export async function mountLeaderboard(root: HTMLElement): Promise<void> {
  const auth = loadAuth();
  if (auth === null) {
    location.hash = "#/";
    return;
  }
  const status = el("p", { role: "status", id: "leaderboard-status" });
  const board = leaderboardPanel((e) => { status.textContent = String(e); });
  const challenge = challengePanel(auth, startShootout);
  root.replaceChildren(el("section", { class: "dashboard", id: "leaderboard-page" }, challenge.node, board.node, status));
  await Promise.all([board.refresh(), challenge.load().catch((e: unknown) => { status.textContent = String(e); })]);
}

/** Play shootout ``id``; the result stays with the board's newest shootouts under it. */
export async function mountShootout(root: HTMLElement, id: number): Promise<void> {
  const auth = loadAuth();
  if (auth === null) {
    location.hash = "#/";
    return;
  }
  const so = await api<ShootoutOut>(`/api/shootouts/${id}`);
  const board = el("div", { id: "shootout-board", class: "scroll" });
  const after = el("div", {}, board,
    el("p", { class: "row" }, el("a", { href: "#/leaderboard", id: "to-leaderboard" }, "Leaderboard"), " · ",
      el("a", { href: "#/", id: "new-session" }, "Play")));
  if (so.state !== "playing") {
    root.replaceChildren(el("section", { class: "card", id: "shootout-result" }, `This shootout is ${so.state}.`, after));
  } else {
    await playShootout(root, so, auth, after);
  }
  try {
    board.replaceChildren(shootoutTable(await fetchLeaderboard(1)));
  } catch {
    board.textContent = "The leaderboard could not be loaded.";
  }
}
