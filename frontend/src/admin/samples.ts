// Summaries of a session's logged samples (the CSV export) for the dashboard plots.

export interface SampleSummary {
  ticks: number[];
  learnerConfidence: number[];
  share: Record<string, number>;
  n: number;
}

/** Parse the export's CSV (plain numbers and identifiers: no quoted fields). */
export function parseCsv(text: string): Record<string, string>[] {
  const lines = text.split(/\r?\n/).filter((l) => l.length > 0);
  if (lines.length === 0) return [];
  const head = lines[0].split(",");
  return lines.slice(1).map((l) => {
    const cells = l.split(",");
    const row: Record<string, string> = {};
    head.forEach((h, i) => (row[h] = cells[i] ?? ""));
    return row;
  });
}

/** Confidence over time (at most ``maxPoints``, evenly thinned) and share of control. */
export function summarise(rows: readonly Record<string, string>[], maxPoints = 400): SampleSummary {
  const share: Record<string, number> = { demonstrator: 0, learner: 0, default: 0 };
  for (const r of rows) share[r.source] = (share[r.source] ?? 0) + 1;
  const step = Math.max(1, Math.ceil(rows.length / maxPoints));
  const ticks: number[] = [];
  const learnerConfidence: number[] = [];
  for (let i = 0; i < rows.length; i += step) {
    ticks.push(Number(rows[i].tick));
    learnerConfidence.push(Number(rows[i].learner_confidence));
  }
  return { ticks, learnerConfidence, share, n: rows.length };
}
