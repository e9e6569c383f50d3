// Hash routes: #/ (log in, new session, the shootout challenge), #/play/<session id>,
// #/leaderboard, #/shootout/<id>, #/admin, #/studies and #/studies/<id> (crowd studies:
// researchers and admins). A study's participants have a
// page of their own at /s/<slug> (participate.html, src/study/).

import "./style.css";
import { mountDashboard } from "./admin/dashboard.ts";
import { mountStudies, mountStudy } from "./admin/studies.ts";
import { mountPlay } from "./game/play.ts";
import { mountHome } from "./home.ts";
import { mountLeaderboard, mountShootout } from "./shootout/pages.ts";
import { loadAuth } from "./net/api.ts";
import { el } from "./ui/dom.ts";

const root = document.getElementById("app") as HTMLElement;
const nav = document.getElementById("nav") as HTMLElement;
let cleanup: () => void = () => undefined;

function renderNav(): void {
  const auth = loadAuth();
  nav.replaceChildren(
    el("a", { href: "#/" }, "Play"),
    ...(auth !== null ? [el("a", { href: "#/leaderboard", id: "nav-leaderboard" }, "Leaderboard")] : []),
    ...(auth?.user.role === "admin" ? [el("a", { href: "#/admin", id: "nav-admin" }, "Dashboard")] : []),
    ...(auth?.user.role === "admin" || auth?.user.role === "researcher"
      ? [el("a", { href: "#/studies", id: "nav-studies" }, "Studies")]
      : []),
    el("span", { class: "who" }, auth === null ? "not logged in" : auth.user.username),
  );
}

async function route(): Promise<void> {
  cleanup();
  cleanup = () => undefined;
  renderNav();
  const hash = location.hash.replace(/^#/, "") || "/";
  try {
    if (hash.startsWith("/play/")) {
      const h = await mountPlay(root, decodeURIComponent(hash.slice("/play/".length)));
      cleanup = () => h.stop();
    } else if (hash === "/leaderboard") {
      await mountLeaderboard(root);
    } else if (hash.startsWith("/shootout/")) {
      await mountShootout(root, Number(hash.slice("/shootout/".length)));
    } else if (hash === "/admin") {
      cleanup = await mountDashboard(root);
    } else if (hash === "/studies") {
      cleanup = await mountStudies(root);
    } else if (hash.startsWith("/studies/")) {
      cleanup = await mountStudy(root, Number(hash.slice("/studies/".length)));
    } else {
      await mountHome(root, () => void route());
    }
  } catch (e) {
    root.replaceChildren(el("p", { role: "alert", class: "card" }, `Could not open this page: ${String(e)}`));
  }
}

window.addEventListener("hashchange", () => void route());
void route();
