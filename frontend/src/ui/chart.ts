// Small canvas charts for the dashboard: line series over x, and a stacked share bar.

export interface Series {
  label: string;
  colour: string;
  xs: readonly number[];
  ys: readonly number[];
}

export function lineChart(canvas: HTMLCanvasElement, series: readonly Series[], yMax?: number): void {
  const ctx = canvas.getContext("2d");
  if (ctx === null) return;
  const w = canvas.width;
  const h = canvas.height;
  const pad = 28;
  ctx.fillStyle = "#202124";
  ctx.fillRect(0, 0, w, h);
  const allX = series.flatMap((s) => s.xs);
  const allY = series.flatMap((s) => s.ys);
  if (allX.length === 0) {
    ctx.fillStyle = "#b0bec5";
    ctx.font = "12px system-ui, sans-serif";
    ctx.fillText("no data yet", pad, h / 2);
    return;
  }
  const x0 = Math.min(...allX);
  const x1 = Math.max(...allX, x0 + 1);
  const y1 = yMax ?? Math.max(1, ...allY);
  const px = (x: number): number => pad + ((x - x0) / (x1 - x0)) * (w - pad - 8);
  const py = (y: number): number => h - pad + 8 - (y / y1) * (h - pad - 8);
  ctx.strokeStyle = "#546e7a";
  ctx.beginPath();
  ctx.moveTo(pad, 4);
  ctx.lineTo(pad, h - pad + 8);
  ctx.lineTo(w - 4, h - pad + 8);
  ctx.stroke();
  ctx.fillStyle = "#b0bec5";
  ctx.font = "11px system-ui, sans-serif";
  ctx.fillText(String(Math.round(y1 * 100) / 100), 2, 12);
  ctx.fillText(String(Math.round(x0)), pad, h - 4);
  ctx.fillText(String(Math.round(x1)), w - 40, h - 4);
  series.forEach((s, k) => {
    ctx.strokeStyle = s.colour;
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    s.xs.forEach((x, i) => {
      if (i === 0) ctx.moveTo(px(x), py(s.ys[i]));
      else ctx.lineTo(px(x), py(s.ys[i]));
    });
    ctx.stroke();
    ctx.fillStyle = s.colour;
    ctx.fillText(s.label, pad + 6 + k * 110, 14);
  });
}

export function shareBar(canvas: HTMLCanvasElement, parts: readonly { label: string; colour: string; value: number }[]): void {
  const ctx = canvas.getContext("2d");
  if (ctx === null) return;
  const w = canvas.width;
  const h = canvas.height;
  ctx.fillStyle = "#202124";
  ctx.fillRect(0, 0, w, h);
  const total = parts.reduce((a, p) => a + p.value, 0);
  if (total === 0) return;
  let x = 0;
  ctx.font = "12px system-ui, sans-serif";
  for (const p of parts) {
    const pw = (p.value / total) * w;
    ctx.fillStyle = p.colour;
    ctx.fillRect(x, 0, pw, h);
    if (pw > 60) {
      ctx.fillStyle = "#000";
      ctx.fillText(`${p.label} ${Math.round((100 * p.value) / total)}%`, x + 4, h / 2 + 4);
    }
    x += pw;
  }
}
