// Home: log in (guest in one click, or a user) and pick a task and a learner, or challenge
// a crowd robot to a shootout.

import { api, loadAuth, login, loginGuest, logout as logoutEverywhere, saveAuth, ApiError } from "./net/api.ts";
import { retryText, sessionRefusal } from "./net/refusal.ts";
import { el } from "./ui/dom.ts";
import { challengePanel } from "./shootout/shootout.ts";

// The tasks come from the server (GET /api/tasks, backend/sim/task.py): one definition of
// titles, goals and the 1-based, named start locations.
interface TaskInfo {
  name: string;
  title: string;
  description: string;
  start_locations: { index: number; name: string }[];
}

export async function mountHome(root: HTMLElement, onAuth: () => void): Promise<void> {
  const auth = loadAuth();
  const status = el("p", { id: "home-status", role: "status" });
  if (auth === null) {
    const user = el("input", { id: "username", autocomplete: "username", required: "", minlength: "3" });
    const pass = el("input", { id: "password", type: "password", autocomplete: "current-password", required: "", minlength: "8" });
    const guestBtn = el("button", { id: "guest", type: "button", class: "primary" }, "Play as guest");
    const loginBtn = el("button", { id: "login", type: "submit" }, "Log in");
    const registerBtn = el("button", { id: "register", type: "button" }, "Register");
    const form = el("form", { class: "card", "aria-label": "log in" },
      el("h2", {}, "Log in"),
      el("label", { for: "username" }, "Username"), user,
      el("label", { for: "password" }, "Password"), pass,
      el("div", { class: "row" }, loginBtn, registerBtn),
    );
    const go = async (f: () => Promise<unknown>): Promise<void> => {
      try {
        await f();
        onAuth();
      } catch (e) {
        status.textContent = e instanceof ApiError ? `${e.status}: ${e.message}` : String(e);
      }
    };
    guestBtn.addEventListener("click", () => void go(loginGuest));
    form.addEventListener("submit", (e) => {
      e.preventDefault();
      void go(() => login(user.value, pass.value));
    });
    registerBtn.addEventListener("click", () => void go(() => login(user.value, pass.value, true)));
    root.replaceChildren(
      el("section", { class: "home" },
        el("div", { class: "card" }, el("h2", {}, "Teach a robot dog to play soccer"),
          el("p", {}, "You see what the robot sees. Hold a control to demonstrate, let go to watch the learner."),
          guestBtn),
        form,
        status,
      ),
    );
    return;
  }
  const task = el("select", { id: "task" });
  const goal = el("p", { id: "task-goal", class: "hint" });
  const learner = el("select", { id: "learner" });
  const demonstrator = el("select", { id: "demonstrator" },
    el("option", { value: "human" }, "me (mixed initiative)"),
    el("option", { value: "hgc" }, "me + human-gated hand-coded controller"),
  );
  const start = el("select", { id: "start" }, el("option", { value: "" }, "random"));
  // enabled once the learner list is in, so a quick Enter cannot send an empty learner
  const go = el("button", { id: "start-session", type: "submit", class: "primary", disabled: "" }, "Start session");
  const logout = el("button", { id: "logout", type: "button" }, "Log out");
  const form = el("form", { class: "card", "aria-label": "new session" },
    el("h2", {}, "New session"),
    el("label", { for: "task" }, "Task"), task, goal,
    el("label", { for: "learner" }, "Learner"), learner,
    el("label", { for: "demonstrator" }, "Demonstrator"), demonstrator,
    el("label", { for: "start" }, "Start location"), start,
    el("div", { class: "row" }, go, logout),
  );
  // The shootout against the crowd robots (none listed for a study's participant).
  const challenge = challengePanel(auth, (s) => { location.hash = `#/shootout/${s.id}`; });
  root.replaceChildren(
    el("section", { class: "home" },
      el("p", { id: "whoami" }, `Logged in as ${auth.user.username} (${auth.user.role})`),
      form,
      challenge.node,
      status,
    ),
  );
  void challenge.load().catch(() => undefined);
  logout.addEventListener("click", () => {
    logout.setAttribute("disabled", "");
    void logoutEverywhere(auth).then(onAuth);
  });
  try {
    const tasks = await api<TaskInfo[]>("/api/tasks");
    for (const t of tasks) task.append(el("option", { value: t.name }, t.title));
    // start locations are 1-based everywhere (the API, the protocol, the field test)
    for (const loc of tasks[0]?.start_locations ?? []) {
      start.append(el("option", { value: String(loc.index) }, `${loc.index}: ${loc.name}`));
    }
    const describe = (): void => {
      goal.textContent = tasks.find((t) => t.name === task.value)?.description ?? "";
    };
    task.addEventListener("change", describe);
    describe();
    const kinds = await api<string[]>("/api/learners");
    for (const k of kinds) learner.append(el("option", { value: k }, k));
    if (kinds.includes("roger")) learner.value = "roger";
    go.removeAttribute("disabled");
  } catch (e) {
    status.textContent = String(e);
  }
  // A refusal stays on screen with a countdown; Start is enabled again when it runs out.
  let countdown: ReturnType<typeof setInterval> | null = null;
  const refuse = (err: unknown): void => {
    const r = sessionRefusal(err, Date.now());
    const wait = el("span", { id: "retry-after" });
    const links = el("span", { id: "my-live-sessions" });
    status.replaceChildren(el("span", { id: "refusal", "data-kind": r.kind }, r.text), " ", wait, " ", links);
    if (countdown !== null) clearInterval(countdown);
    countdown = null;
    if (r.retryAtMs === null) {
      go.removeAttribute("disabled");
    } else {
      const update = (): void => {
        if (!wait.isConnected) { // replaced by a newer message, or the page was left
          if (countdown !== null) clearInterval(countdown);
          return;
        }
        wait.textContent = retryText(r.retryAtMs, Date.now());
        if (Date.now() >= (r.retryAtMs as number)) {
          go.removeAttribute("disabled");
          if (countdown !== null) clearInterval(countdown);
          countdown = null;
        }
      };
      update();
      countdown = setInterval(update, 1000);
    }
    // At the per-user cap the way on is the session already running: offer it.
    if (r.kind === "session_limit") {
      void api<{ id: string; state: string; task: string | null }[]>("/api/sessions").then((mine) => {
        const live = mine.filter((m) => m.state !== "ended");
        links.replaceChildren(...live.map((m, i) =>
          el("a", { href: `#/play/${encodeURIComponent(m.id)}`, class: "resume" }, i === 0 ? "Go back to your running session" : `session ${i + 1}`)));
      }, () => undefined);
    }
  };
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    go.setAttribute("disabled", "");
    status.textContent = "starting…";
    void (async () => {
      try {
        const s = await api<{ id: string }>("/api/sessions", {
          method: "POST",
          body: JSON.stringify({
            platform: "aibo",
            task: task.value,
            learner_kind: learner.value,
            demonstrator: demonstrator.value,
            start: start.value === "" ? null : Number(start.value),
          }),
        });
        // the session's start location, for the game context (the REST view has no field)
        if (start.value !== "") localStorage.setItem(`rgame.start.${s.id}`, start.value);
        location.hash = `#/play/${s.id}`;
      } catch (err) {
        if (err instanceof ApiError && err.status === 401) {
          saveAuth(null);
          onAuth();
          return;
        }
        refuse(err);
      }
    })();
  });
}
