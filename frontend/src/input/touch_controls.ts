// The on-screen controls' elements: Pointer Events (touch, pen or mouse) forwarded to a
// TouchInput. Each pointer is captured by the control it went down on, so sliding a thumb
// off a button does not lose its release, and a second thumb works at the same time.

import { el } from "../ui/dom.ts";
import { TOUCH_BUTTONS, type TouchButton, type TouchInput } from "./touch.ts";

/** Whether the device's main pointer is a finger: the controls are shown by default. */
export function prefersTouch(win: Window = window): boolean {
  const coarse = typeof win.matchMedia === "function" && win.matchMedia("(pointer: coarse)").matches;
  return coarse || ((win.navigator.maxTouchPoints ?? 0) > 0 && "ontouchstart" in win);
}

const ARROWS: Partial<Record<TouchButton, string>> = {
  headUp: "▲",
  headDown: "▼",
  headLeft: "◀",
  headRight: "▶",
};

export class TouchControls {
  /** The walking stick (left thumb). */
  readonly stick: HTMLElement;
  /** The buttons (right thumb). */
  readonly pad: HTMLElement;
  private readonly knob: HTMLElement;
  private readonly base: HTMLElement;
  private readonly buttonEls = new Map<TouchButton, HTMLButtonElement>();
  private readonly holdButton: HTMLButtonElement;

  constructor(private readonly input: TouchInput) {
    this.knob = el("div", { class: "knob" });
    this.base = el("div", { class: "base" }, this.knob);
    this.holdButton = this.button("hold");
    this.stick = el("div", { class: "touch-stick", id: "touch-stick", role: "group", "aria-label": "walk and turn: drag the stick" },
      this.base, this.holdButton);
    const head = el("div", { class: "head-pad", role: "group", "aria-label": "head" },
      ...(["headUp", "headLeft", "headRight", "headDown"] as const).map((b) => this.button(b)),
      el("span", { class: "head-label", "aria-hidden": "true" }, "head"));
    this.pad = el("div", { class: "touch-pad", id: "touch-pad", role: "group", "aria-label": "kick, block and head" },
      head, this.button("kick"), this.button("block"));

    const down = (e: PointerEvent): void => {
      e.preventDefault();
      const r = this.base.getBoundingClientRect();
      const geometry = { cx: r.left + r.width / 2, cy: r.top + r.height / 2, radius: r.width / 2 };
      if (this.input.stickDown(e.pointerId, geometry, e.clientX, e.clientY)) this.capture(this.base, e.pointerId);
    };
    const move = (e: PointerEvent): void => this.input.move(e.pointerId, e.clientX, e.clientY);
    const up = (e: PointerEvent): void => this.input.up(e.pointerId);
    this.base.addEventListener("pointerdown", down);
    this.base.addEventListener("pointermove", move);
    for (const t of [this.base, ...this.buttonEls.values()]) {
      t.addEventListener("pointerup", up);
      t.addEventListener("pointercancel", up);
      t.addEventListener("lostpointercapture", up);
    }
    // a long press would open the context menu (Android) or the callout (iOS)
    for (const t of [this.stick, this.pad]) t.addEventListener("contextmenu", (e) => e.preventDefault());
  }

  private button(b: TouchButton): HTMLButtonElement {
    const label = TOUCH_BUTTONS[b];
    const node = el("button", { type: "button", class: `touch-btn ${b}`, "data-touch": b, tabindex: "-1", "aria-label": label },
      ARROWS[b] ?? label);
    node.addEventListener("pointerdown", (e) => {
      e.preventDefault(); // no focus, no emulated mouse click
      this.input.buttonDown(e.pointerId, b);
      this.capture(node, e.pointerId);
    });
    this.buttonEls.set(b, node);
    return node;
  }

  private capture(target: HTMLElement, id: number): void {
    try {
      target.setPointerCapture(id);
    } catch {
      // the pointer is already gone (lifted before the handler ran)
    }
  }

  /** Shown or hidden; hiding lets go of everything. */
  setVisible(on: boolean): void {
    this.stick.hidden = !on;
    this.pad.hidden = !on;
    if (!on) this.input.clear();
  }

  /** Draw the knob and the pressed buttons (once per animation frame). */
  render(): void {
    const [x, y] = this.input.knob();
    const travel = this.base.clientWidth / 2 - this.knob.clientWidth / 2;
    this.knob.style.transform = `translate(${(x * travel).toFixed(1)}px, ${(y * travel).toFixed(1)}px)`;
    this.stick.classList.toggle("active", this.input.stickHeld());
    for (const [b, node] of this.buttonEls) node.classList.toggle("pressed", this.input.isPressed(b));
  }
}
