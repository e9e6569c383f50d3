// The thanks page's shootout: a participant who has finished may challenge their study's
// crowd robot (the policy learned from everybody's demonstrations), with their study token.
// The completion code stays on screen above it.

import type { Auth } from "../net/api.ts";
import { challengePanel, playShootout } from "../shootout/shootout.ts";
import { el } from "../ui/dom.ts";

export function offerChallenge(root: HTMLElement, token: string | null): void {
  if (token === null) return;
  const auth: Auth = { token, user: { id: 0, username: "", role: "participant" } };
  const area = el("div", { id: "challenge-area" });
  const panel = challengePanel(auth, (s) => {
    void playShootout(area, s, auth).catch((e: unknown) => {
      area.replaceChildren(el("p", { role: "alert" }, `The shootout could not be played: ${String(e)}`));
    });
  });
  area.append(panel.node);
  root.append(area);
  void panel.load().catch(() => undefined);
}
