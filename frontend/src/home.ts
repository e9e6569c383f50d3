// Home: log in (guest in one click, or a user) and pick a task and a learner.

import { api, loadAuth, login, loginGuest, logout as logoutEverywhere, saveAuth, ApiError } from "./net/api.ts";
import { el } from "./ui/dom.ts";

const TASKS: [string, string][] = [
  ["ugs", "Unimap goal scorer"],
  ["mgs", "Multimap goal scorer"],
  ["goalie", "Goalie"],
];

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
  const task = el("select", { id: "task" }, ...TASKS.map(([v, l]) => el("option", { value: v }, l)));
  const learner = el("select", { id: "learner" });
  const demonstrator = el("select", { id: "demonstrator" },
    el("option", { value: "human" }, "me (mixed initiative)"),
    el("option", { value: "hgc" }, "me + human-gated hand-coded controller"),
  );
  const start = el("select", { id: "start" }, el("option", { value: "" }, "random"));
  for (let i = 0; i < 13; i++) start.append(el("option", { value: String(i) }, `location ${i + 1}`));
  // enabled once the learner list is in, so a quick Enter cannot send an empty learner
  const go = el("button", { id: "start-session", type: "submit", class: "primary", disabled: "" }, "Start session");
  const logout = el("button", { id: "logout", type: "button" }, "Log out");
  const form = el("form", { class: "card", "aria-label": "new session" },
    el("h2", {}, "New session"),
    el("label", { for: "task" }, "Task"), task,
    el("label", { for: "learner" }, "Learner"), learner,
    el("label", { for: "demonstrator" }, "Demonstrator"), demonstrator,
    el("label", { for: "start" }, "Start location"), start,
    el("div", { class: "row" }, go, logout),
  );
  root.replaceChildren(
    el("section", { class: "home" },
      el("p", { id: "whoami" }, `Logged in as ${auth.user.username} (${auth.user.role})`),
      form,
      status,
    ),
  );
  logout.addEventListener("click", () => {
    logout.setAttribute("disabled", "");
    void logoutEverywhere(auth).then(onAuth);
  });
  try {
    const kinds = await api<string[]>("/api/learners");
    for (const k of kinds) learner.append(el("option", { value: k }, k));
    if (kinds.includes("roger")) learner.value = "roger";
    go.removeAttribute("disabled");
  } catch (e) {
    status.textContent = String(e);
  }
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    go.setAttribute("disabled", "");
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
        }
        status.textContent = String(err);
        go.removeAttribute("disabled");
      }
    })();
  });
}
