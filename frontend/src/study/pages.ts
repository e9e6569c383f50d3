// The participant's pages other than the trial: landing, consent, instructions, the
// questionnaire, thanks (the completion code and the redirect), and the pages that end a
// visit politely (declined, ended, not found, refused with when to come back). Every text
// from the study or the link is set as text or through the safe Markdown: nothing is HTML.
// Each page focuses its main button, so the whole journey works from the keyboard.

import { el } from "../ui/dom.ts";
import type { CompletionView, Device, PublicStudy, Questionnaire } from "./api.ts";
import { colourKey, controlsFigure } from "./controls.ts";
import { DEVICE_NAME } from "./device.ts";
import { renderMarkdown } from "./markdown.ts";

function card(id: string, ...children: (Node | string | null)[]): HTMLElement {
  return el("section", { class: "card study", id }, ...children);
}

function show(root: HTMLElement, page: HTMLElement, focus: HTMLElement | null): void {
  root.replaceChildren(page);
  (focus ?? page).focus();
  window.scrollTo(0, 0);
}

function clicked(b: HTMLElement): Promise<void> {
  return new Promise((resolve) => b.addEventListener("click", () => resolve(), { once: true }));
}

/** What the study is, how long it takes, which controls were found; resolves on Start. */
export function landing(root: HTMLElement, s: PublicStudy, device: Device, preview: boolean): Promise<void> {
  const start = el("button", { type: "button", class: "primary", id: "start" }, "Start");
  const page = card("landing",
    el("h2", {}, s.title),
    renderMarkdown(s.description),
    el("p", {}, `It takes about ${s.expected_minutes} minute${s.expected_minutes === 1 ? "" : "s"}: `,
      s.practice ? "a short practice, then " : "",
      `${s.trials} short game${s.trials === 1 ? "" : "s"} of ${Math.round(s.trial_seconds)} seconds`,
      s.questionnaire ? ", and a few questions at the end." : "."),
    el("p", { id: "device" }, `You will play with ${DEVICE_NAME[device]}.`),
    preview
      ? el("p", { role: "status", id: "preview" }, "This is a preview: accept the task on the platform to take part.")
      : start,
  );
  show(root, page, preview ? null : start);
  return preview ? new Promise(() => undefined) : clicked(start);
}

/** The consent text; resolves true (agree) or false (decline). */
export function consent(root: HTMLElement, s: PublicStudy): Promise<boolean> {
  const yes = el("button", { type: "button", class: "primary", id: "consent-yes" }, "I agree to take part");
  const no = el("button", { type: "button", id: "consent-no" }, "I do not agree");
  show(root, card("consent", el("h2", {}, "Consent"), renderMarkdown(s.consent_md || "Do you agree to take part in this study?"),
    el("div", { class: "row" }, yes, no)), yes);
  return new Promise((resolve) => {
    yes.addEventListener("click", () => resolve(true), { once: true });
    no.addEventListener("click", () => resolve(false), { once: true });
  });
}

/** How to play: the goal, the controls of the device, the colour key; resolves on Begin. */
export function instructions(root: HTMLElement, s: PublicStudy, device: Device, practiceNext: boolean, helper = false): Promise<void> {
  const begin = el("button", { type: "button", class: "primary", id: "begin" }, practiceNext ? "Begin the practice" : "Begin");
  show(root, card("instructions",
    el("h2", {}, "How to play"),
    s.goal ? el("p", { class: "goal", id: "goal" }, el("strong", {}, "Your goal: "), s.goal) : null,
    el("p", {}, "You teach a robot dog by showing it what to do. While you hold a control you move the robot; ",
      "when you let go, the robot tries on its own what it has learned from you."),
    controlsFigure(device),
    el("h3", {}, "Who is in control"),
    colourKey(),
    s.instructions_md ? renderMarkdown(s.instructions_md) : null,
    helper ? el("p", { id: "helper-note" }, device === "touch"
      ? "A helper is offered: the Helper button under the game plays the task for you while it is on."
      : "A helper is offered: press H (or the Helper button under the game) and it plays the task for you while it is on.") : null,
    el("p", {}, "Each game starts after a 3-second countdown and ends when its time is up."),
    begin,
  ), begin);
  return clicked(begin);
}

/** The end questionnaire; resolves with the answers. */
export function questionnaire(root: HTMLElement, q: Questionnaire): Promise<{ likert: number[]; freeText: string | null }> {
  const send = el("button", { type: "submit", class: "primary", id: "send-answers" }, "Send answers");
  const form = el("form", { id: "questionnaire-form" });
  const groups = q.likert.map((item, i) => {
    const fs = el("fieldset", { class: "likert", "data-item": String(i) }, el("legend", {}, item.prompt));
    const row = el("div", { class: "row" }, el("span", { class: "muted" }, item.low));
    for (let v = 1; v <= item.points; v++) {
      const id = `q${i}-${v}`;
      const input = el("input", { type: "radio", name: `q${i}`, id, value: String(v), required: "" });
      row.append(el("label", { for: id, class: "choice" }, input, String(v)));
    }
    row.append(el("span", { class: "muted" }, item.high));
    fs.append(row);
    return fs;
  });
  const text = q.free_text ? el("textarea", { id: "free-text", rows: "4", maxlength: "5000" }) : null;
  form.append(...groups, ...(q.free_text && text ? [el("label", { for: "free-text" }, q.free_text), text] : []), send);
  show(root, card("questionnaire", el("h2", {}, "A few questions"), form), groups[0]?.querySelector("input") ?? text ?? send);
  return new Promise((resolve) => {
    form.addEventListener("submit", (e) => {
      e.preventDefault();
      const likert = q.likert.map((_, i) => Number((form.querySelector(`input[name="q${i}"]:checked`) as HTMLInputElement | null)?.value ?? 0));
      resolve({ likert, freeText: text === null ? null : text.value });
    });
  });
}

/** The completion code, and the platform's page to submit it. */
export function thanks(root: HTMLElement, c: CompletionView): void {
  const code = el("output", { id: "completion-code", class: "code" }, c.code);
  const copy = el("button", { type: "button", id: "copy-code" }, "Copy the code");
  copy.addEventListener("click", () => void navigator.clipboard?.writeText(c.code).then(() => { copy.textContent = "Copied"; }, () => undefined));
  if (c.mturk_submit !== null) {
    // MTurk's ExternalQuestion: the page submits the HIT itself (a form POST).
    const submit = el("button", { type: "submit", class: "primary", id: "mturk-submit" }, "Submit the HIT");
    const form = el("form", { method: "POST", action: c.mturk_submit.action, id: "mturk-form" },
      el("input", { type: "hidden", name: "assignmentId", value: c.mturk_submit.assignment_id }),
      el("input", { type: "hidden", name: "code", value: c.code }),
      submit);
    show(root, card("thanks", el("h2", {}, "Thank you!"), el("p", {}, "You have finished. Your completion code is:"),
      el("p", {}, code, " ", copy), el("p", {}, "Press the button to submit the HIT:"), form), submit);
    return;
  }
  const back = c.redirect_url
    ? el("a", { href: c.redirect_url, id: "redirect", class: "button primary", rel: "noopener" }, "Return to the study platform")
    : null;
  show(root, card("thanks",
    el("h2", {}, "Thank you!"),
    el("p", {}, "You have finished. Your completion code is:"),
    el("p", {}, code, " ", copy),
    back ? el("p", {}, "Press the button to submit it (or paste the code on the platform): ", back) : el("p", {}, "Paste this code on the platform to finish."),
  ), back ?? copy);
}

/** A visit that ended: declined, excluded, lapsed, or nothing left to do. */
export function ended(root: HTMLElement, id: string, title: string, sentence: string, c: CompletionView | null = null): void {
  const extra = c === null ? null : el("p", {}, "Your code: ", el("output", { id: "completion-code", class: "code" }, c.code),
    c.redirect_url ? el("span", {}, " · ", el("a", { href: c.redirect_url, id: "redirect" }, "return to the study platform")) : null);
  show(root, card(id, el("h2", {}, title), el("p", { id: "ended-detail" }, sentence), extra), null);
}

/** When to come back, in words, from the server's ``retry_after`` seconds. */
export function comeBack(retryAfter: number): string {
  if (retryAfter < 90) return "Please come back in a minute.";
  if (retryAfter < 90 * 60) return `Please come back in about ${Math.round(retryAfter / 60)} minutes.`;
  return `Please come back in about ${Math.round(retryAfter / 3600)} hours.`;
}

/** A refusal (closed, paused, full, server busy) with when to come back; resolves on Try again. */
export function refused(root: HTMLElement, sentence: string, retryAfter: number | null): Promise<void> {
  const again = el("button", { type: "button", class: "primary", id: "retry" }, "Try again");
  const when = retryAfter === null ? null : el("p", { id: "come-back" }, comeBack(retryAfter));
  show(root, card("refused", el("h2", {}, "Not right now"), el("p", { id: "refusal" }, sentence), when, again), again);
  return clicked(again);
}
