// Keyboard input: remappable bindings (KeyboardEvent.code), saved per user in localStorage.

import { neutralControl, type ControlState } from "./control.ts";

export const KEY_ACTIONS = {
  forward: "Walk forward",
  back: "Walk back",
  turnLeft: "Turn left",
  turnRight: "Turn right",
  sideLeft: "Step left",
  sideRight: "Step right",
  headLeft: "Head pan left",
  headRight: "Head pan right",
  headUp: "Head tilt up",
  headDown: "Head tilt down",
  neckUp: "Neck up",
  neckDown: "Neck down",
  mouthOpen: "Open mouth",
  mouthClose: "Close mouth",
  tailLeft: "Tail left",
  tailRight: "Tail right",
  tailUp: "Tail up",
  tailDown: "Tail down",
  kick: "Kick",
  block: "Block",
  hold: "Hold control (still)",
  hgc: "Toggle hand-coded controller",
  newTrial: "New trial",
} as const;

export type KeyAction = keyof typeof KEY_ACTIONS;
export type Bindings = Record<KeyAction, string>;

export const DEFAULT_BINDINGS: Readonly<Bindings> = {
  forward: "KeyW",
  back: "KeyS",
  turnLeft: "KeyA",
  turnRight: "KeyD",
  sideLeft: "KeyQ",
  sideRight: "KeyE",
  headLeft: "ArrowLeft",
  headRight: "ArrowRight",
  headUp: "ArrowUp",
  headDown: "ArrowDown",
  neckUp: "KeyR",
  neckDown: "KeyF",
  mouthOpen: "KeyT",
  mouthClose: "KeyG",
  tailLeft: "KeyZ",
  tailRight: "KeyX",
  tailUp: "KeyC",
  tailDown: "KeyV",
  kick: "Space",
  block: "KeyB",
  hold: "ShiftLeft",
  hgc: "KeyH",
  newTrial: "KeyN",
};

/** Bind ``action`` to ``code``; an action already on that key takes this one's old key, so
 * no key ever drives two actions. Returns a new object. */
export function rebind(b: Bindings, action: KeyAction, code: string): Bindings {
  if (code.length === 0 || code.length > 32) throw new Error(`bad key code ${JSON.stringify(code)}`);
  const out = { ...b };
  const old = out[action];
  for (const k of Object.keys(out) as KeyAction[]) if (k !== action && out[k] === code) out[k] = old;
  out[action] = code;
  return out;
}

function axis(pressed: ReadonlySet<string>, plus: string, minus: string): number {
  return (pressed.has(plus) ? 1 : 0) - (pressed.has(minus) ? 1 : 0);
}

/** The control state of a set of pressed key codes. Signs follow the actuation space:
 * left / counter-clockwise / up are positive; the mouth opens negative. */
export function keyboardControl(pressed: ReadonlySet<string>, b: Bindings): ControlState {
  const c = neutralControl();
  c.forward = axis(pressed, b.forward, b.back);
  c.sideways = axis(pressed, b.sideLeft, b.sideRight);
  c.turn = axis(pressed, b.turnLeft, b.turnRight);
  c.headPan = axis(pressed, b.headLeft, b.headRight);
  c.headTilt = axis(pressed, b.headUp, b.headDown);
  c.neckTilt = axis(pressed, b.neckUp, b.neckDown);
  c.mouth = axis(pressed, b.mouthClose, b.mouthOpen);
  c.tailPan = axis(pressed, b.tailLeft, b.tailRight);
  c.tailTilt = axis(pressed, b.tailUp, b.tailDown);
  c.kick = pressed.has(b.kick);
  c.block = pressed.has(b.block);
  c.hold = pressed.has(b.hold);
  return c;
}

export interface KeyValueStore {
  getItem(key: string): string | null;
  setItem(key: string, value: string): void;
}

const storageKey = (user: string): string => `rgame.bindings.${user}`;

/** The user's saved bindings over the defaults; unknown or malformed entries are ignored. */
export function loadBindings(store: KeyValueStore, user: string): Bindings {
  const out: Bindings = { ...DEFAULT_BINDINGS };
  const raw = store.getItem(storageKey(user));
  if (raw === null) return out;
  try {
    const saved = JSON.parse(raw) as Record<string, unknown>;
    let b = out;
    for (const k of Object.keys(KEY_ACTIONS) as KeyAction[]) {
      const v = saved[k];
      if (typeof v === "string" && v.length > 0 && v.length <= 32) b = rebind(b, k, v);
    }
    return b;
  } catch {
    return out;
  }
}

export function saveBindings(store: KeyValueStore, user: string, b: Bindings): void {
  store.setItem(storageKey(user), JSON.stringify(b));
}

/** Tracks pressed keys from DOM events; edge-triggered actions are reported once. */
export class KeyboardInput {
  readonly pressed = new Set<string>();
  private readonly edges: string[] = [];

  keyDown(code: string, repeat: boolean): void {
    if (!repeat && !this.pressed.has(code)) this.edges.push(code);
    this.pressed.add(code);
  }

  keyUp(code: string): void {
    this.pressed.delete(code);
  }

  /** Lost focus: nothing is held any more. */
  clear(): void {
    this.pressed.clear();
  }

  /** Codes pressed since the last call. */
  takeEdges(): string[] {
    return this.edges.splice(0, this.edges.length);
  }
}

/** Feed ``keyboard`` from the window's key events for the codes ``bindings`` uses (their
 * default action suppressed: Space and the arrows would scroll or press a focused button);
 * a lost focus releases every key. The returned function stops listening. */
export function listenForKeys(keyboard: KeyboardInput, bindings: Readonly<Bindings> = DEFAULT_BINDINGS): () => void {
  const bound = new Set(Object.values(bindings));
  const onKeyDown = (e: KeyboardEvent): void => {
    if (!bound.has(e.code)) return;
    e.preventDefault();
    keyboard.keyDown(e.code, e.repeat);
  };
  const onKeyUp = (e: KeyboardEvent): void => keyboard.keyUp(e.code);
  const onBlur = (): void => keyboard.clear();
  window.addEventListener("keydown", onKeyDown);
  window.addEventListener("keyup", onKeyUp);
  window.addEventListener("blur", onBlur);
  return () => {
    window.removeEventListener("keydown", onKeyDown);
    window.removeEventListener("keyup", onKeyUp);
    window.removeEventListener("blur", onBlur);
  };
}
