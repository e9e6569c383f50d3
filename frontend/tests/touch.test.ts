import { describe, expect, it } from "vitest";
import { TouchInput, stickAxes, stickDeflection } from "../src/input/touch.ts";

const G = { cx: 100, cy: 200, radius: 50 };

describe("stick geometry", () => {
  it("reads screen axes in the unit disc, clamped at the rim", () => {
    expect(stickDeflection(100, 200, G)).toEqual([0, 0]);
    expect(stickDeflection(125, 200, G)).toEqual([0.5, 0]);
    const [x, y] = stickDeflection(100, 0, G); // far above the rim
    expect(x).toBeCloseTo(0);
    expect(y).toBeCloseTo(-1);
    const [dx, dy] = stickDeflection(300, 400, G);
    expect(Math.hypot(dx, dy)).toBeCloseTo(1);
    expect(stickDeflection(Number.NaN, 0, G)).toEqual([0, 0]);
    expect(stickDeflection(1, 1, { cx: 0, cy: 0, radius: 0 })).toEqual([0, 0]);
  });

  it("has the gamepad's radial dead-zone", () => {
    expect(stickAxes(105, 200, G)).toEqual([0, 0]); // 0.1 < 0.15
    expect(stickAxes(150, 200, G)[0]).toBeCloseTo(1); // the rim still reads 1
    expect(stickAxes(125, 200, G)[0]).toBeCloseTo((0.5 - 0.15) / 0.85);
  });
});

describe("TouchInput", () => {
  it("maps up to forward and right to a clockwise (negative) turn", () => {
    const t = new TouchInput();
    t.stickDown(1, G, 100, 200);
    expect(t.control().forward).toBe(0); // a thumb resting on the centre is no input
    t.move(1, 100, 150);
    expect(t.control().forward).toBeCloseTo(1);
    expect(t.control().turn).toBe(0);
    t.move(1, 150, 200);
    expect(t.control().turn).toBeCloseTo(-1);
    expect(t.control().forward).toBe(0);
    t.move(1, 100, 250);
    expect(t.control().forward).toBeCloseTo(-1);
  });

  it("takes one thumb on the stick and another on a button at once, each let go by its own", () => {
    const t = new TouchInput();
    t.stickDown(1, G, 100, 150);
    t.buttonDown(2, "kick");
    expect(t.control()).toMatchObject({ kick: true });
    expect(t.control().forward).toBeCloseTo(1);
    expect(t.stickDown(3, G, 100, 250)).toBe(false); // a second finger does not steal the stick
    expect(t.control().forward).toBeCloseTo(1);
    t.move(2, 0, 0); // a button's finger sliding does not move the stick
    expect(t.control().forward).toBeCloseTo(1);
    t.up(2);
    expect(t.control().kick).toBe(false);
    expect(t.stickHeld()).toBe(true);
    t.up(1);
    expect(t.stickHeld()).toBe(false);
    expect(t.control().forward).toBe(0);
  });

  it("drives the head with four buttons, block and hold as buttons, clear() lets go of all", () => {
    const t = new TouchInput();
    t.buttonDown(1, "headUp");
    t.buttonDown(2, "headLeft");
    expect(t.control()).toMatchObject({ headTilt: 1, headPan: 1 });
    t.buttonDown(3, "headRight");
    expect(t.control().headPan).toBe(0); // both sides cancel
    t.buttonDown(4, "block");
    t.buttonDown(5, "hold");
    expect(t.control()).toMatchObject({ block: true, hold: true });
    expect(t.isPressed("headDown")).toBe(false);
    t.stickDown(6, G, 120, 220);
    t.clear();
    expect(t.control()).toMatchObject({ headTilt: 0, headPan: 0, block: false, hold: false, kick: false, forward: 0, turn: 0 });
    expect(t.knob()).toEqual([0, 0]);
  });
});
