// The game view: only what the robot perceives (thesis §3.2.1) — the six colour blobs
// where its camera sees them, a model of the robot posed by its perceived head and tail
// motor angles, and the game context. Never the true world state.

export const COLOURS = ["black", "orange", "green", "yellow", "blue", "white"] as const;
const PAINT: Record<(typeof COLOURS)[number], string> = {
  black: "#111111",
  orange: "#ff8a00",
  green: "#2fbf4a",
  yellow: "#ffd800",
  blue: "#2d6cff",
  white: "#f4f4f4",
};
export const ABSENT_XY = -2;

export interface Blob {
  colour: (typeof COLOURS)[number];
  x: number;
  y: number;
  size: number;
}

/** Blobs in view: X, Y in [-1, 1] (left→right, bottom→top), size = share of the image. */
export function visibleBlobs(perception: readonly number[]): Blob[] {
  const out: Blob[] = [];
  COLOURS.forEach((colour, i) => {
    const [x, y, size] = perception.slice(3 * i, 3 * i + 3);
    if (x > ABSENT_XY + 0.5 && y > ABSENT_XY + 0.5 && size > 0) out.push({ colour, x, y, size });
  });
  return out;
}

export interface Motors {
  neckTilt: number;
  headPan: number;
  headTilt: number;
  mouth: number;
  tailTilt: number;
  tailPan: number;
}

export function motorsOf(perception: readonly number[]): Motors {
  const m = perception.slice(18, 24);
  return { neckTilt: m[0], headPan: m[1], headTilt: m[2], mouth: m[3], tailTilt: m[4], tailPan: m[5] };
}

const deg = (r: number): string => `${Math.round((r * 180) / Math.PI)}°`;

/** Camera image: 4:3, blobs drawn as discs of the perceived area. */
export function drawCamera(ctx: CanvasRenderingContext2D, w: number, h: number, perception: readonly number[]): void {
  ctx.fillStyle = "#1d2a22";
  ctx.fillRect(0, 0, w, h);
  ctx.strokeStyle = "rgba(255,255,255,0.12)";
  ctx.lineWidth = 1;
  ctx.beginPath();
  ctx.moveTo(w / 2, 0);
  ctx.lineTo(w / 2, h);
  ctx.moveTo(0, h / 2);
  ctx.lineTo(w, h / 2);
  ctx.stroke();
  // Larger blobs first so a small blob in front of a big one stays visible.
  const blobs = visibleBlobs(perception).sort((a, b) => b.size - a.size);
  for (const b of blobs) {
    const cx = ((b.x + 1) / 2) * w;
    const cy = ((1 - b.y) / 2) * h;
    const r = Math.max(3, Math.sqrt((b.size * w * h) / Math.PI));
    ctx.beginPath();
    ctx.arc(cx, cy, r, 0, 2 * Math.PI);
    ctx.fillStyle = PAINT[b.colour];
    ctx.fill();
    ctx.strokeStyle = b.colour === "black" ? "#aaaaaa" : "#000000";
    ctx.lineWidth = 1.5;
    ctx.stroke();
  }
  if (blobs.length === 0) {
    ctx.fillStyle = "#c9d6cd";
    ctx.font = "16px system-ui, sans-serif";
    ctx.textAlign = "center";
    ctx.fillText("nothing in view", w / 2, h / 2 - 8);
  }
}

/** The robot posed by its perceived motor angles: top view (head pan, tail pan) and side
 * view (neck tilt + head tilt, mouth, tail tilt). */
export function drawRobot(ctx: CanvasRenderingContext2D, w: number, h: number, m: Motors): void {
  ctx.fillStyle = "#202124";
  ctx.fillRect(0, 0, w, h);
  ctx.fillStyle = "#e8eaed";
  ctx.font = "12px system-ui, sans-serif";
  ctx.textAlign = "left";
  ctx.fillText("top", 6, 14);
  ctx.fillText("side", w / 2 + 6, 14);
  const body = "#c8ccd2";
  const accent = "#ffb74d";
  // top view, facing up
  const tx = w / 4;
  const ty = h / 2 + 8;
  ctx.save();
  ctx.translate(tx, ty);
  ctx.fillStyle = body;
  ctx.fillRect(-14, -24, 28, 48);
  ctx.save();
  ctx.translate(0, -24);
  ctx.rotate(-m.headPan);
  ctx.fillStyle = accent;
  ctx.fillRect(-10, -20, 20, 20);
  ctx.beginPath();
  ctx.moveTo(0, -20);
  ctx.lineTo(0, -44);
  ctx.strokeStyle = "rgba(255,183,77,0.6)";
  ctx.stroke();
  ctx.restore();
  ctx.save();
  ctx.translate(0, 24);
  ctx.rotate(-m.tailPan);
  ctx.strokeStyle = accent;
  ctx.lineWidth = 4;
  ctx.beginPath();
  ctx.moveTo(0, 0);
  ctx.lineTo(0, 22);
  ctx.stroke();
  ctx.restore();
  ctx.restore();
  // side view, facing right
  const sx = (3 * w) / 4;
  const sy = h / 2 + 8;
  ctx.save();
  ctx.translate(sx, sy);
  ctx.fillStyle = body;
  ctx.fillRect(-30, -8, 50, 16);
  ctx.strokeStyle = body;
  ctx.lineWidth = 4;
  for (const lx of [-26, 16]) {
    ctx.beginPath();
    ctx.moveTo(lx, 8);
    ctx.lineTo(lx, 26);
    ctx.stroke();
  }
  // neck from the front shoulder; neck tilt negative looks down
  ctx.save();
  ctx.translate(18, -8);
  ctx.rotate(-(Math.PI / 3 + m.neckTilt));
  ctx.beginPath();
  ctx.moveTo(0, 0);
  ctx.lineTo(18, 0);
  ctx.stroke();
  ctx.translate(18, 0);
  ctx.rotate(Math.PI / 3 - m.headTilt);
  ctx.fillStyle = accent;
  ctx.fillRect(-4, -8, 18, 12);
  ctx.rotate(-m.mouth);
  ctx.fillRect(0, 4, 14, 4);
  ctx.restore();
  ctx.save();
  ctx.translate(-30, -6);
  ctx.rotate(Math.PI + m.tailTilt);
  ctx.strokeStyle = accent;
  ctx.beginPath();
  ctx.moveTo(0, 0);
  ctx.lineTo(18, 0);
  ctx.stroke();
  ctx.restore();
  ctx.restore();
  ctx.fillStyle = "#e8eaed";
  ctx.font = "11px system-ui, sans-serif";
  ctx.fillText(`pan ${deg(m.headPan)}  tail ${deg(m.tailPan)}`, 6, h - 8);
  ctx.fillText(`neck ${deg(m.neckTilt)} tilt ${deg(m.headTilt)} tail ${deg(m.tailTilt)}`, w / 2 + 6, h - 8);
}

/** A short history as a sparkline with the τ line. */
export function drawHistory(ctx: CanvasRenderingContext2D, w: number, h: number, values: readonly number[], tau: number): void {
  ctx.fillStyle = "#202124";
  ctx.fillRect(0, 0, w, h);
  ctx.strokeStyle = "#ef5350";
  ctx.setLineDash([4, 3]);
  ctx.beginPath();
  ctx.moveTo(0, h - tau * h);
  ctx.lineTo(w, h - tau * h);
  ctx.stroke();
  ctx.setLineDash([]);
  if (values.length < 2) return;
  ctx.strokeStyle = "#4fc3f7";
  ctx.lineWidth = 2;
  ctx.beginPath();
  values.forEach((v, i) => {
    const x = (i / (values.length - 1)) * w;
    const y = h - Math.max(0, Math.min(1, v)) * h;
    if (i === 0) ctx.moveTo(x, y);
    else ctx.lineTo(x, y);
  });
  ctx.stroke();
}
