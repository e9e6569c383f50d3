// Admin dashboard: live sessions, demonstrators with sample counts and lag, policies and
// their learner internals. The server refuses these routes to non-admins (403); the page
// refuses to render for them too.

import { api, loadAuth, ApiError } from "../net/api.ts";
import { el } from "../ui/dom.ts";

interface SessionRow {
  id: string;
  task: string | null;
  demonstrator: string;
  learner_kind: string;
  state: string;
  user_id: number | null;
  created_at: string | null;
  live: Record<string, unknown> | null;
}

interface UserRow {
  id: number;
  username: string;
  kind: string;
  role: string;
}

interface PolicyRow {
  id: number;
  name: string | null;
  kind: string;
  points_seen: number;
  session_id: string | null;
  size_bytes: number;
}

function table(id: string, head: string[], rows: (string | number | Node)[][]): HTMLTableElement {
  return el("table", { id, class: "data" },
    el("thead", {}, el("tr", {}, ...head.map((h) => el("th", { scope: "col" }, h)))),
    el("tbody", {}, ...rows.map((r) => el("tr", {}, ...r.map((c) => el("td", {}, c))))),
  );
}

function fmt(v: unknown): string {
  if (typeof v === "number") return Number.isInteger(v) ? String(v) : v.toFixed(3);
  if (v === null || v === undefined) return "—";
  if (typeof v === "object") return JSON.stringify(v).slice(0, 120);
  return String(v);
}

export async function mountDashboard(root: HTMLElement): Promise<() => void> {
  const auth = loadAuth();
  if (auth === null || auth.user.role !== "admin") {
    root.replaceChildren(el("section", { class: "card", id: "forbidden", role: "alert" },
      el("h2", {}, "Admins only"), el("p", {}, "The dashboard is for researchers with the admin role.")));
    return () => undefined;
  }
  const stats = el("div", { id: "stats", class: "stats" });
  const sessions = el("div", { id: "sessions" });
  const users = el("div", { id: "demonstrators" });
  const policies = el("div", { id: "policies" });
  const internals = el("div", { id: "policy-internals" });
  const status = el("p", { role: "status", id: "dash-status" });
  root.replaceChildren(
    el("section", { class: "dashboard" },
      el("h2", {}, "Dashboard"), stats, status,
      el("h3", {}, "Sessions"), sessions,
      el("h3", {}, "Demonstrators"), users,
      el("h3", {}, "Policies"), policies, internals,
    ),
  );

  const showPolicy = async (id: number): Promise<void> => {
    const p = await api<Record<string, unknown>>(`/api/policies/${id}`);
    const inside = (p.internals ?? {}) as Record<string, unknown>;
    internals.replaceChildren(el("h4", {}, `Policy ${id} internals`),
      table("internals-table", ["figure", "value"], Object.entries(inside).map(([k, v]) => [k, fmt(v)])));
  };

  const refresh = async (): Promise<void> => {
    try {
      const [st, ss, us, ps] = await Promise.all([
        api<Record<string, unknown>>("/api/admin/stats"),
        api<SessionRow[]>("/api/admin/sessions?limit=50"),
        api<UserRow[]>("/api/admin/users?limit=100"),
        api<PolicyRow[]>("/api/policies"),
      ]);
      stats.replaceChildren(...Object.entries(st).map(([k, v]) => el("span", { class: "stat" }, el("b", {}, fmt(v)), ` ${k.replace(/_/g, " ")}`)));
      sessions.replaceChildren(table("sessions-table", ["id", "user", "task", "demonstrator", "learner", "state", "tick", "clients", "actions", "late", "export"],
        ss.map((s) => [
          s.id, fmt(s.user_id), fmt(s.task), s.demonstrator, s.learner_kind, s.state,
          fmt(s.live?.tick), fmt(s.live?.clients), fmt(s.live?.actions_received), fmt(s.live?.late_actions),
          el("span", { class: "row" },
            el("a", { href: `/api/sessions/${s.id}/samples.csv`, "data-export": "csv" }, "CSV"),
            el("a", { href: `/api/sessions/${s.id}/samples.parquet`, "data-export": "parquet" }, "Parquet"),
            el("a", { href: `/api/sessions/${s.id}/lerobot.zip`, "data-export": "lerobot" }, "LeRobot")),
        ])));
      const demonstrators = us.filter((u) => u.role !== "admin").slice(0, 30);
      const lags = await Promise.all(demonstrators.map((u) =>
        api<Record<string, unknown>>(`/api/admin/users/${u.id}/lag`).catch(() => ({}) as Record<string, unknown>)));
      users.replaceChildren(table("demonstrators-table", ["user", "kind", "samples", "late", "lag p50", "lag p95"],
        demonstrators.map((u, i) => [u.username, u.kind, fmt(lags[i].n), fmt(lags[i].late), fmt(lags[i].p50), fmt(lags[i].p95)])));
      policies.replaceChildren(table("policies-table", ["id", "name", "kind", "points seen", "session", "size", ""],
        ps.map((p) => {
          const b = el("button", { type: "button" }, "internals");
          b.addEventListener("click", () => void showPolicy(p.id));
          return [p.id, fmt(p.name), p.kind, p.points_seen, fmt(p.session_id), `${Math.round(p.size_bytes / 1024)} kB`, b];
        })));
      status.textContent = `updated ${new Date().toLocaleTimeString()}`;
    } catch (e) {
      status.textContent = e instanceof ApiError ? `${e.status}: ${e.message}` : String(e);
    }
  };
  await refresh();
  const timer = setInterval(() => void refresh(), 3000);
  return () => clearInterval(timer);
}
