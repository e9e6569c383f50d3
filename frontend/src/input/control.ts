// The device-independent control state one frame of input produces, and its mapping to the
// AIBO's 10-D actuation (backend/sim/aibo_spaces.py): walk forward / sideways / turn,
// 6 motor targets (neck tilt, head pan, head tilt, mouth, tail tilt, tail pan), kick/block.

import type { DimInfo } from "../net/protocol.ts";

/** Axes in [-1, 1]; motor entries are rates (the target moves while held). */
export interface ControlState {
  forward: number;
  sideways: number;
  turn: number;
  neckTilt: number;
  headPan: number;
  headTilt: number;
  mouth: number;
  tailTilt: number;
  tailPan: number;
  kick: boolean;
  block: boolean;
  /** Take control without moving (hold still while demonstrating). */
  hold: boolean;
}

export const MOTOR_KEYS = ["neckTilt", "headPan", "headTilt", "mouth", "tailTilt", "tailPan"] as const;
/** Perception index of the first motor angle (6 colours × 3). */
export const MOTOR_PERCEPTION_OFFSET = 18;
/** How fast a held motor input moves its target, in half-ranges per second. */
export const MOTOR_RATE = 1.2;

export function neutralControl(): ControlState {
  return {
    forward: 0, sideways: 0, turn: 0,
    neckTilt: 0, headPan: 0, headTilt: 0, mouth: 0, tailTilt: 0, tailPan: 0,
    kick: false, block: false, hold: false,
  };
}

const AXES = ["forward", "sideways", "turn", ...MOTOR_KEYS] as const;

/** Two devices at once: the larger deflection per axis wins, buttons are or-ed. */
export function mergeControls(a: ControlState, b: ControlState): ControlState {
  const out = neutralControl();
  for (const k of AXES) out[k] = Math.abs(a[k]) >= Math.abs(b[k]) ? a[k] : b[k];
  out.kick = a.kick || b.kick;
  out.block = a.block || b.block;
  out.hold = a.hold || b.hold;
  return out;
}

/** Whether the user is demonstrating this frame (mixed initiative: hold vs release). */
export function isActive(c: ControlState): boolean {
  return c.hold || c.kick || c.block || AXES.some((k) => c[k] !== 0);
}

function clamp(v: number, lo: number, hi: number): number {
  return Math.min(hi, Math.max(lo, v));
}

/** Turns control states into actuation vectors in physical units, keeping the motor targets
 * between frames. When control is taken, targets start at the perceived motor angles so the
 * head and tail stay where they are until moved. */
export class ActionBuilder {
  private targets: number[] | null = null;

  constructor(private readonly dims: readonly DimInfo[]) {
    if (dims.length !== 10) throw new Error(`AIBO actuation has 10 dimensions, got ${dims.length}`);
  }

  /** Forget the held targets (control released). */
  release(): void {
    this.targets = null;
  }

  build(c: ControlState, dtSeconds: number, perception: readonly number[]): number[] {
    const d = this.dims;
    const scale = (v: number, dim: DimInfo): number => {
      const half = v >= 0 ? dim.high : -dim.low;
      return clamp(v * half, dim.low, dim.high);
    };
    if (this.targets === null) {
      this.targets = MOTOR_KEYS.map((_, i) => {
        const dim = d[3 + i];
        const seen = perception[MOTOR_PERCEPTION_OFFSET + i];
        return clamp(Number.isFinite(seen) ? seen : (dim.low + dim.high) / 2, dim.low, dim.high);
      });
    }
    const dt = clamp(dtSeconds, 0, 0.25);
    MOTOR_KEYS.forEach((k, i) => {
      const dim = d[3 + i];
      const half = (dim.high - dim.low) / 2;
      const t = this.targets as number[];
      t[i] = clamp(t[i] + c[k] * MOTOR_RATE * half * dt, dim.low, dim.high);
    });
    const kick = c.kick ? d[9].high : c.block ? d[9].low : 0;
    return [
      scale(c.forward, d[0]),
      scale(c.sideways, d[1]),
      scale(c.turn, d[2]),
      ...(this.targets as number[]),
      kick,
    ];
  }
}
