// Gamepad input (W3C Gamepad API, standard mapping): polled every animation frame, never
// keeping Gamepad objects; radial dead-zone; per-frame edge detection; navigator access
// behind an interface so tests can fake a pad.

import { neutralControl, type ControlState } from "./control.ts";

export enum Button {
  A = 0, B = 1, X = 2, Y = 3,
  LeftBumper = 4, RightBumper = 5, LeftTrigger = 6, RightTrigger = 7,
  Back = 8, Start = 9, LeftStick = 10, RightStick = 11,
  DpadUp = 12, DpadDown = 13, DpadLeft = 14, DpadRight = 15,
}

export enum Axis {
  LeftX = 0, LeftY = 1, RightX = 2, RightY = 3,
}

export interface PadButton {
  readonly pressed: boolean;
  readonly value: number;
}

export interface PadLike {
  readonly id: string;
  readonly index: number;
  readonly connected: boolean;
  readonly mapping: string;
  readonly axes: readonly number[];
  readonly buttons: readonly PadButton[];
}

export interface GamepadProvider {
  getGamepads(): readonly (PadLike | null)[];
}

/** The browser's gamepads, or null where the Gamepad API is missing. */
export function browserGamepads(): GamepadProvider | null {
  return typeof navigator !== "undefined" && typeof navigator.getGamepads === "function"
    ? { getGamepads: () => navigator.getGamepads() }
    : null;
}

export const DEFAULT_DEAD_ZONE = 0.15;

/** Radial dead-zone: inside ``dz`` reads 0, outside rescales so the edge is still 1. */
export function applyDeadZone(x: number, y: number, dz: number): [number, number] {
  const mag = Math.hypot(x, y);
  if (mag <= dz || mag === 0) return [0, 0];
  const k = Math.min(1, (mag - dz) / (1 - dz)) / mag;
  return [x * k, y * k];
}

export const GAMEPAD_HELP: readonly [string, string][] = [
  ["Left stick", "walk forward / turn"],
  ["LB / RB", "step left / right"],
  ["Right stick", "head pan / tilt"],
  ["D-pad ↑↓", "neck tilt"],
  ["D-pad ←→", "tail pan"],
  ["A", "kick"],
  ["B", "block"],
  ["LT / RT", "hold control (still)"],
  ["Y", "toggle hand-coded controller"],
  ["Start", "new trial"],
];

export interface PadReading {
  control: ControlState;
  /** Buttons that went down this frame. */
  pressedNow: Button[];
  pad: string | null;
}

export class GamepadInput {
  private previous: boolean[] = [];

  constructor(
    private readonly provider: GamepadProvider | null,
    private readonly deadZone = DEFAULT_DEAD_ZONE,
  ) {}

  /** The first connected pad (hot-plug: looked up every call). */
  private pad(): PadLike | null {
    if (this.provider === null) return null;
    let pads: readonly (PadLike | null)[];
    try {
      pads = this.provider.getGamepads();
    } catch {
      return null;
    }
    for (const p of pads) if (p !== null && p !== undefined && p.connected) return p;
    return null;
  }

  poll(): PadReading {
    const p = this.pad();
    const control = neutralControl();
    if (p === null) {
      this.previous = [];
      return { control, pressedNow: [], pad: null };
    }
    const ax = (i: number): number => {
      const v = p.axes[i];
      return typeof v === "number" && Number.isFinite(v) ? Math.max(-1, Math.min(1, v)) : 0;
    };
    const down = (b: Button): boolean => {
      const btn = p.buttons[b];
      return btn !== undefined && (btn.pressed || btn.value > 0.5);
    };
    const [lx, ly] = applyDeadZone(ax(Axis.LeftX), ax(Axis.LeftY), this.deadZone);
    const [rx, ry] = applyDeadZone(ax(Axis.RightX), ax(Axis.RightY), this.deadZone);
    // Screen axes point right and down; the actuation's turn / pan / tilt are positive
    // counter-clockwise, left and up.
    control.forward = ly === 0 ? 0 : -ly;
    control.turn = lx === 0 ? 0 : -lx;
    control.headPan = rx === 0 ? 0 : -rx;
    control.headTilt = ry === 0 ? 0 : -ry;
    control.sideways = (down(Button.LeftBumper) ? 1 : 0) - (down(Button.RightBumper) ? 1 : 0);
    control.neckTilt = (down(Button.DpadUp) ? 1 : 0) - (down(Button.DpadDown) ? 1 : 0);
    control.tailPan = (down(Button.DpadLeft) ? 1 : 0) - (down(Button.DpadRight) ? 1 : 0);
    control.kick = down(Button.A);
    control.block = down(Button.B);
    control.hold = down(Button.LeftTrigger) || down(Button.RightTrigger);
    const now = p.buttons.map((_, i) => down(i as Button));
    const pressedNow: Button[] = [];
    now.forEach((d, i) => {
      if (d && !this.previous[i]) pressedNow.push(i as Button);
    });
    this.previous = now;
    // Layouts other than "standard" put buttons elsewhere; say so rather than guess.
    return { control, pressedNow, pad: p.mapping === "standard" ? p.id : `${p.id} (non-standard mapping)` };
  }
}
