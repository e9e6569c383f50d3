// Which controls a participant has: a gamepad if one is connected, touch on a phone or
// tablet (a coarse pointer and no fine one), otherwise the keyboard. The landing page says
// what it detected and the instructions show that device's controls.

import type { Device } from "./api.ts";

export interface DeviceHints {
  gamepadConnected: boolean;
  coarsePointer: boolean;
  finePointer: boolean;
  maxTouchPoints: number;
}

export function chooseDevice(h: DeviceHints): Device {
  if (h.gamepadConnected) return "gamepad";
  if ((h.coarsePointer || h.maxTouchPoints > 0) && !h.finePointer) return "touch";
  return "keyboard";
}

export function browserHints(): DeviceHints {
  const media = (q: string): boolean => typeof matchMedia === "function" && matchMedia(q).matches;
  let gamepadConnected = false;
  try {
    gamepadConnected =
      typeof navigator.getGamepads === "function" && navigator.getGamepads().some((p) => p !== null && p.connected);
  } catch {
    gamepadConnected = false;
  }
  return {
    gamepadConnected,
    coarsePointer: media("(pointer: coarse)"),
    finePointer: media("(any-pointer: fine)"),
    maxTouchPoints: navigator.maxTouchPoints ?? 0,
  };
}

export function detectDevice(): Device {
  return chooseDevice(browserHints());
}

export const DEVICE_NAME: Record<Device, string> = {
  gamepad: "a gamepad",
  keyboard: "the keyboard",
  touch: "the touch screen",
};
