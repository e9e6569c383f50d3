// The instructions' pictures: the controls of the detected device (an SVG drawn from the
// same bindings the trial page uses) and the colour key of who is in control.

import type { Device } from "./api.ts";
import { DEFAULT_BINDINGS, KEY_ACTIONS, type KeyAction } from "../input/keyboard.ts";
import { el } from "../ui/dom.ts";

const SVG = "http://www.w3.org/2000/svg";

function svg<K extends keyof SVGElementTagNameMap>(tag: K, attrs: Record<string, string | number>, text?: string): SVGElementTagNameMap[K] {
  const node = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, String(v));
  if (text !== undefined) node.textContent = text;
  return node;
}

function keyLabel(code: string): string {
  const names: Record<string, string> = { Space: "Space", ShiftLeft: "Shift", ArrowUp: "↑", ArrowDown: "↓", ArrowLeft: "←", ArrowRight: "→" };
  return names[code] ?? code.replace(/^(Key|Digit)/, "");
}

// The keys a participant needs, where they sit on the picture (column, row, width).
const KEY_PLACES: [KeyAction, number, number, number][] = [
  ["sideLeft", 0, 0, 1], ["forward", 1, 0, 1], ["sideRight", 2, 0, 1],
  ["turnLeft", 0, 1, 1], ["back", 1, 1, 1], ["turnRight", 2, 1, 1],
  ["hold", 0, 2, 1.5], ["kick", 1.6, 2, 3], ["block", 4.7, 2, 1],
  ["headUp", 7, 0.5, 1], ["headLeft", 6, 1.5, 1], ["headDown", 7, 1.5, 1], ["headRight", 8, 1.5, 1],
]; // fmt: skip

const SHORT: Partial<Record<KeyAction, string>> = {
  forward: "walk", back: "back", turnLeft: "turn", turnRight: "turn", sideLeft: "step", sideRight: "step",
  kick: "kick", block: "block", hold: "hold still", headUp: "head", headDown: "head", headLeft: "head", headRight: "head",
}; // fmt: skip

function keyboardPicture(): SVGSVGElement {
  const u = 46;
  const pic = svg("svg", { viewBox: `0 0 ${9.2 * u} ${3.2 * u}`, role: "img", "aria-label": "keyboard controls", class: "controls-picture" });
  for (const [action, col, row, w] of KEY_PLACES) {
    const x = col * u + 4;
    const y = row * u + 4;
    const g = svg("g", { "data-action": action });
    g.append(
      svg("rect", { x, y, width: w * u - 6, height: u - 6, rx: 6, class: "keycap" }),
      svg("text", { x: x + (w * u - 6) / 2, y: y + 18, "text-anchor": "middle", class: "keycap-key" }, keyLabel(DEFAULT_BINDINGS[action])),
      svg("text", { x: x + (w * u - 6) / 2, y: y + 33, "text-anchor": "middle", class: "keycap-what" }, SHORT[action] ?? KEY_ACTIONS[action]),
    );
    pic.append(g);
  }
  return pic;
}

function gamepadPicture(): SVGSVGElement {
  const pic = svg("svg", { viewBox: "0 0 420 200", role: "img", "aria-label": "gamepad controls", class: "controls-picture" });
  pic.append(
    svg("path", { d: "M70 40 h280 a60 60 0 0 1 50 90 l-30 50 a30 30 0 0 1 -50 -5 l-25 -40 h-170 l-25 40 a30 30 0 0 1 -50 5 l-30 -50 a60 60 0 0 1 50 -90 z", class: "pad-body" }),
    svg("circle", { cx: 130, cy: 95, r: 24, class: "keycap" }),
    svg("text", { x: 130, y: 99, "text-anchor": "middle", class: "keycap-what" }, "walk/turn"),
    svg("circle", { cx: 260, cy: 130, r: 22, class: "keycap" }),
    svg("text", { x: 260, y: 134, "text-anchor": "middle", class: "keycap-what" }, "head"),
    svg("circle", { cx: 330, cy: 115, r: 14, class: "keycap" }),
    svg("text", { x: 330, y: 119, "text-anchor": "middle", class: "keycap-key" }, "A"),
    svg("text", { x: 330, y: 145, "text-anchor": "middle", class: "keycap-what" }, "kick"),
    svg("circle", { cx: 360, cy: 88, r: 14, class: "keycap" }),
    svg("text", { x: 360, y: 92, "text-anchor": "middle", class: "keycap-key" }, "B"),
    svg("text", { x: 385, y: 70, "text-anchor": "middle", class: "keycap-what" }, "block"),
    svg("text", { x: 120, y: 30, "text-anchor": "middle", class: "keycap-what" }, "LB/RB: step · LT/RT: hold still"),
  );
  return pic;
}

function touchPicture(): SVGSVGElement {
  const pic = svg("svg", { viewBox: "0 0 420 220", role: "img", "aria-label": "touch controls", class: "controls-picture" });
  pic.append(
    svg("rect", { x: 10, y: 10, width: 400, height: 200, rx: 24, class: "pad-body" }),
    svg("rect", { x: 110, y: 30, width: 200, height: 120, rx: 6, class: "screen" }),
    svg("text", { x: 210, y: 95, "text-anchor": "middle", class: "keycap-what" }, "the robot's view"),
    svg("circle", { cx: 60, cy: 150, r: 38, class: "keycap" }),
    svg("circle", { cx: 60, cy: 150, r: 14, class: "stick" }),
    svg("text", { x: 60, y: 205, "text-anchor": "middle", class: "keycap-what" }, "left thumb: walk, turn"),
    svg("circle", { cx: 355, cy: 130, r: 22, class: "keycap" }),
    svg("text", { x: 355, y: 134, "text-anchor": "middle", class: "keycap-key" }, "kick"),
    svg("circle", { cx: 355, cy: 180, r: 18, class: "keycap" }),
    svg("text", { x: 355, y: 184, "text-anchor": "middle", class: "keycap-key" }, "head"),
  );
  return pic;
}

/** A picture of the controls of ``device``, with a sentence. */
export function controlsFigure(device: Device): HTMLElement {
  const pic = device === "gamepad" ? gamepadPicture() : device === "touch" ? touchPicture() : keyboardPicture();
  const caption = {
    keyboard: "Keyboard: W / S walk, A / D turn, Q / E step sideways, Space kicks, B blocks. The arrow keys move the head; "
      + "left Shift keeps the robot still while you hold it.",
    gamepad: "Gamepad: the left stick walks and turns, A kicks, the right stick moves the head.",
    touch: "Touch: the stick under your left thumb walks and turns (Hold keeps the robot still while you hold it); "
      + "under your right thumb the four arrows move the head, Kick kicks and Block blocks.",
  }[device];
  return el("figure", { class: "controls", id: "controls-figure", "data-device": device }, pic, el("figcaption", {}, caption));
}

/** Who moves the robot, by colour: the same colours as the trial page's indicator. */
export function colourKey(): HTMLElement {
  return el("ul", { class: "colour-key", id: "colour-key", "aria-label": "who is in control" },
    el("li", {}, el("span", { class: "swatch", "data-source": "demonstrator" }, "You"), " green: you are moving the robot"),
    el("li", {}, el("span", { class: "swatch", "data-source": "learner" }, "Robot"), " blue: the robot does what it has learned from you"),
    el("li", {}, el("span", { class: "swatch", "data-source": "default" }, "Nobody"), " orange: nobody is moving it; it stands still"),
  );
}
