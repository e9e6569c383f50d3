// On-screen (touch) controls as a device: a virtual stick for walking and turning and
// buttons for kick, block, hold and the head, each driven by its own pointer so a thumb
// on the stick and another on a button work at once. Pure: pointer ids and client
// coordinates in, one ControlState out (the DOM side is touch_controls.ts).

import { neutralControl, type ControlState } from "./control.ts";
import { DEFAULT_DEAD_ZONE, applyDeadZone } from "./gamepad.ts";

export const TOUCH_BUTTONS = {
  kick: "Kick",
  block: "Block",
  hold: "Hold (still)",
  headUp: "Head up",
  headDown: "Head down",
  headLeft: "Head left",
  headRight: "Head right",
} as const;

export type TouchButton = keyof typeof TOUCH_BUTTONS;

/** The stick's centre and travel (the knob's full deflection) in client pixels. */
export interface StickGeometry {
  cx: number;
  cy: number;
  radius: number;
}

/** A finger at (x, y) on a stick: its deflection as screen axes (right, down), clamped to
 * the unit disc, before any dead-zone. */
export function stickDeflection(x: number, y: number, g: StickGeometry): [number, number] {
  if (!(g.radius > 0) || !Number.isFinite(x) || !Number.isFinite(y)) return [0, 0];
  const dx = (x - g.cx) / g.radius;
  const dy = (y - g.cy) / g.radius;
  const mag = Math.hypot(dx, dy);
  return mag > 1 ? [dx / mag, dy / mag] : [dx, dy];
}

/** The stick's reading: deflection with the radial dead-zone of the gamepad (inside it
 * reads 0; outside rescaled so the rim still reads 1). */
export function stickAxes(x: number, y: number, g: StickGeometry, deadZone = DEFAULT_DEAD_ZONE): [number, number] {
  const [dx, dy] = stickDeflection(x, y, g);
  return applyDeadZone(dx, dy, deadZone);
}

interface StickTouch {
  id: number;
  geometry: StickGeometry;
  x: number;
  y: number;
}

/** Pointers on the on-screen controls: at most one drives the stick (the first down),
 * any number hold buttons; each is released by its own up / cancel. */
export class TouchInput {
  private stick: StickTouch | null = null;
  private readonly buttons = new Map<number, TouchButton>();

  constructor(private readonly deadZone = DEFAULT_DEAD_ZONE) {}

  /** A pointer went down on the stick. Returns false (and ignores it) when another
   * pointer already drives the stick. */
  stickDown(id: number, geometry: StickGeometry, x: number, y: number): boolean {
    if (this.stick !== null && this.stick.id !== id) return false;
    this.buttons.delete(id);
    this.stick = { id, geometry, x, y };
    return true;
  }

  buttonDown(id: number, button: TouchButton): void {
    if (this.stick?.id === id) this.stick = null;
    this.buttons.set(id, button);
  }

  /** A pointer moved: only the stick's pointer matters (buttons hold until lifted). */
  move(id: number, x: number, y: number): void {
    if (this.stick !== null && this.stick.id === id) {
      this.stick.x = x;
      this.stick.y = y;
    }
  }

  /** A pointer was lifted or cancelled. */
  up(id: number): void {
    if (this.stick?.id === id) this.stick = null;
    this.buttons.delete(id);
  }

  /** Everything let go (the page lost focus, the controls were hidden). */
  clear(): void {
    this.stick = null;
    this.buttons.clear();
  }

  /** The stick knob's offset in the unit disc, for drawing (0, 0 when untouched). */
  knob(): [number, number] {
    const s = this.stick;
    return s === null ? [0, 0] : stickDeflection(s.x, s.y, s.geometry);
  }

  stickHeld(): boolean {
    return this.stick !== null;
  }

  isPressed(button: TouchButton): boolean {
    for (const b of this.buttons.values()) if (b === button) return true;
    return false;
  }

  /** The control state of every pointer now down. Screen axes point right and down; the
   * actuation's forward, turn (counter-clockwise), head pan (left) and tilt (up) are
   * positive, as for the gamepad's sticks. */
  control(): ControlState {
    const c = neutralControl();
    const s = this.stick;
    if (s !== null) {
      const [x, y] = stickAxes(s.x, s.y, s.geometry, this.deadZone);
      c.forward = y === 0 ? 0 : -y;
      c.turn = x === 0 ? 0 : -x;
    }
    const on = (b: TouchButton): number => (this.isPressed(b) ? 1 : 0);
    c.headPan = on("headLeft") - on("headRight");
    c.headTilt = on("headUp") - on("headDown");
    c.kick = this.isPressed("kick");
    c.block = this.isPressed("block");
    c.hold = this.isPressed("hold");
    return c;
  }
}
