import { describe, expect, it } from "vitest";
import { ActionBuilder, isActive, mergeControls, neutralControl } from "../src/input/control.ts";
import { Button, GamepadInput, applyDeadZone, type PadLike } from "../src/input/gamepad.ts";
import {
  DEFAULT_BINDINGS,
  KeyboardInput,
  keyboardControl,
  loadBindings,
  rebind,
  saveBindings,
  type KeyValueStore,
} from "../src/input/keyboard.ts";
import { HoldSender } from "../src/net/hold_sender.ts";
import type { ActionMessage, DimInfo, Frame } from "../src/net/protocol.ts";

const deg = (a: number): number => (a * Math.PI) / 180;
const dim = (name: string, low: number, high: number, kind: "continuous" | "discrete" = "continuous"): DimInfo =>
  ({ name, low, high, kind, unit: "", doc: "" });
// The AIBO actuation space as the welcome sends it (backend/sim/aibo_spaces.py).
const ACTUATION: DimInfo[] = [
  dim("walk_forward", -0.3, 0.3),
  dim("walk_sideways", -0.2, 0.2),
  dim("walk_turn", -1.5, 1.5),
  dim("neck_tilt_target", deg(-75), 0),
  dim("head_pan_target", deg(-90), deg(90)),
  dim("head_tilt_target", deg(-15), deg(45)),
  dim("mouth_target", deg(-55), 0),
  dim("tail_tilt_target", 0, deg(60)),
  dim("tail_pan_target", deg(-60), deg(60)),
  dim("kick", -1, 1, "discrete"),
];

function perceptionWithMotors(m: number[]): number[] {
  return [...Array<number>(18).fill(-2), ...m];
}

class MemoryStore implements KeyValueStore {
  data = new Map<string, string>();
  getItem(k: string): string | null {
    return this.data.get(k) ?? null;
  }
  setItem(k: string, v: string): void {
    this.data.set(k, v);
  }
}

function pad(axes: number[], pressed: number[] = []): PadLike {
  return {
    id: "fake pad",
    index: 0,
    connected: true,
    mapping: "standard",
    axes,
    buttons: Array.from({ length: 17 }, (_, i) => ({ pressed: pressed.includes(i), value: pressed.includes(i) ? 1 : 0 })),
  };
}

describe("keyboard mapping", () => {
  it("maps bound keys to signed axes and buttons", () => {
    const c = keyboardControl(new Set(["KeyW", "KeyA", "KeyE", "Space"]), DEFAULT_BINDINGS);
    expect(c.forward).toBe(1);
    expect(c.turn).toBe(1); // left = counter-clockwise = positive
    expect(c.sideways).toBe(-1); // step right
    expect(c.kick).toBe(true);
    expect(c.block).toBe(false);
    expect(keyboardControl(new Set(["KeyW", "KeyS"]), DEFAULT_BINDINGS).forward).toBe(0);
  });

  it("rebinding swaps so no key drives two actions, and rejects empty codes", () => {
    const b = rebind(DEFAULT_BINDINGS, "forward", "KeyS");
    expect(b.forward).toBe("KeyS");
    expect(b.back).toBe("KeyW");
    expect(new Set(Object.values(b)).size).toBe(Object.values(b).length);
    expect(() => rebind(b, "kick", "")).toThrow();
    expect(DEFAULT_BINDINGS.forward).toBe("KeyW"); // input not mutated
  });

  it("saves bindings per user and ignores malformed entries", () => {
    const store = new MemoryStore();
    saveBindings(store, "ann", rebind(DEFAULT_BINDINGS, "kick", "KeyK"));
    expect(loadBindings(store, "ann").kick).toBe("KeyK");
    expect(loadBindings(store, "bob").kick).toBe("Space");
    store.setItem("rgame.bindings.eve", "{not json");
    expect(loadBindings(store, "eve")).toEqual(DEFAULT_BINDINGS);
    store.setItem("rgame.bindings.eve", JSON.stringify({ kick: 5, block: "KeyK" }));
    expect(loadBindings(store, "eve").kick).toBe("Space");
    expect(loadBindings(store, "eve").block).toBe("KeyK");
  });

  it("reports a key press edge once, not on auto-repeat, and clears on blur", () => {
    const k = new KeyboardInput();
    k.keyDown("KeyH", false);
    k.keyDown("KeyH", true);
    expect(k.takeEdges()).toEqual(["KeyH"]);
    expect(k.takeEdges()).toEqual([]);
    k.clear();
    expect(k.pressed.size).toBe(0);
  });
});

describe("gamepad mapping", () => {
  it("applies a radial dead-zone and rescales outside it", () => {
    expect(applyDeadZone(0.1, 0.05, 0.15)).toEqual([0, 0]);
    const [x, y] = applyDeadZone(1, 0, 0.15);
    expect(x).toBeCloseTo(1);
    expect(y).toBe(0);
    const [hx] = applyDeadZone(0.575, 0, 0.15);
    expect(hx).toBeCloseTo(0.5);
  });

  it("maps the standard layout and detects edges per poll", () => {
    let current = pad([0, -1, 0, 0], [Button.A]);
    const g = new GamepadInput({ getGamepads: () => [null, current] });
    const r1 = g.poll();
    expect(r1.pad).toBe("fake pad");
    expect(r1.control.forward).toBeCloseTo(1); // stick up = forward
    expect(r1.control.kick).toBe(true);
    expect(r1.pressedNow).toEqual([Button.A]);
    expect(g.poll().pressedNow).toEqual([]); // still held: no new edge
    current = pad([0.05, 0.02, 1, 0], [Button.RightBumper]);
    const r3 = g.poll();
    expect(r3.control.forward).toBe(0);
    expect(r3.control.headPan).toBeCloseTo(-1); // stick right = pan right = negative
    expect(r3.control.sideways).toBe(-1);
    expect(r3.pressedNow).toEqual([Button.RightBumper]);
  });

  it("hot-plug: no pad reads neutral, a pad plugged in later is used", () => {
    let pads: (PadLike | null)[] = [];
    const g = new GamepadInput({ getGamepads: () => pads });
    expect(g.poll()).toEqual({ control: neutralControl(), pressedNow: [], pad: null });
    pads = [pad([-1, 0, 0, 0])];
    expect(g.poll().control.turn).toBeCloseTo(1);
    expect(new GamepadInput(null).poll().pad).toBeNull();
    pads = [{ ...pad([0, 0, 0, 0]), mapping: "" }];
    expect(g.poll().pad).toBe("fake pad (non-standard mapping)");
  });
});

describe("actuation", () => {
  it("scales axes to physical units and holds motor targets from the perceived angles", () => {
    const b = new ActionBuilder(ACTUATION);
    const p = perceptionWithMotors([deg(-30), deg(10), 0, 0, deg(20), 0]);
    const c = { ...neutralControl(), forward: 1, turn: -0.5, kick: true };
    const a = b.build(c, 1 / 30, p);
    expect(a).toHaveLength(10);
    expect(a[0]).toBeCloseTo(0.3);
    expect(a[2]).toBeCloseTo(-0.75);
    expect(a.slice(3, 9)).toEqual([deg(-30), deg(10), 0, 0, deg(20), 0]);
    expect(a[9]).toBe(1);
    // panning left moves the target up and stops at the joint limit
    let last = a;
    for (let i = 0; i < 100; i++) last = b.build({ ...neutralControl(), headPan: 1 }, 0.1, p);
    expect(last[4]).toBeCloseTo(deg(90));
    for (let i = 0; i < ACTUATION.length; i++) {
      expect(last[i]).toBeGreaterThanOrEqual(ACTUATION[i].low);
      expect(last[i]).toBeLessThanOrEqual(ACTUATION[i].high);
    }
    expect(b.build({ ...neutralControl(), block: true }, 0, p)[9]).toBe(-1);
    b.release();
    expect(b.build(neutralControl(), 0, p)[4]).toBeCloseTo(deg(10));
  });

  it("merges devices and knows when the user is demonstrating", () => {
    expect(isActive(neutralControl())).toBe(false);
    expect(isActive({ ...neutralControl(), hold: true })).toBe(true);
    const m = mergeControls({ ...neutralControl(), forward: 0.2 }, { ...neutralControl(), forward: -0.9, kick: true });
    expect(m.forward).toBe(-0.9);
    expect(m.kick).toBe(true);
    expect(() => new ActionBuilder(ACTUATION.slice(0, 3))).toThrow();
  });
});

describe("HoldSender", () => {
  const frame = (n: number): Frame => ({
    type: "frame", frame: n, t: n / 30, perception: new Array(24).fill(0), source: "default",
    confidence: 0, learner_confidence: 0, demonstration_requested: false, intervention: false,
    episode: 1, events: [], score: 0,
  });
  const forward = { ...neutralControl(), forward: 1 };

  it("holds once per new frame, releases once on letting go, and sends nothing while closed", () => {
    const sent: ActionMessage[] = [];
    let seq = 0;
    const hold = new HoldSender((m) => sent.push(m), () => ++seq);
    const b = new ActionBuilder(ACTUATION);
    expect(hold.step(frame(1), b, true, forward, 1 / 60, true)).toBe(true);
    expect(hold.step(frame(1), b, true, forward, 1 / 60, true)).toBe(false); // same frame: answered
    expect(hold.step(frame(2), b, true, forward, 1 / 60, true)).toBe(true);
    expect(hold.step(frame(2), b, true, neutralControl(), 1 / 60, false)).toBe(false);
    expect(hold.step(frame(3), b, true, neutralControl(), 1 / 60, false)).toBe(false); // one release
    expect(sent.map((m) => [m.mode, m.frame, m.seq])).toEqual([["hold", 1, 1], ["hold", 2, 2], ["release", 2, 3]]);
    expect(sent[0].action?.[0]).toBeCloseTo(0.3);
    expect(sent[2].action).toBeNull();
    // a closed socket sends nothing but still follows the player; a new welcome answers afresh
    expect(hold.step(frame(4), b, false, forward, 1 / 60, true)).toBe(false);
    expect(hold.active).toBe(true);
    hold.restart();
    expect(hold.step(frame(1), b, true, forward, 1 / 60, true)).toBe(true);
    expect(sent.at(-1)?.frame).toBe(1);
  });
});
